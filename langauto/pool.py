"""The pool that runs routes: each task in a fresh process, locally or as Ray tasks, with a wall timeout.

libsumo is one simulation per process, so every task (a benchmark route, a collected episode) gets
a process of its own that is never reused, and a crash costs that task only. A task is a
module-level function and its arguments (plain data: they cross a process boundary); it returns a
JSON-able dict and should not raise. ``run_pool`` hands each result to ``on_result`` the moment it
arrives; a task whose process died, raised or ran past ``wall_timeout_s`` is handed to ``on_lost``
(``why``, seconds it ran), whose dict is passed on as its result. ``backend="ray"`` runs the same
tasks on a Ray cluster (``address``) or on a local Ray instance of ``workers`` CPUs, started and
stopped here.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Task:
    key: tuple  # names the task in results and failures, e.g. (route_id, rep)
    fn: Callable[..., dict]  # module-level (picklable by reference)
    args: tuple  # plain data


def single_threaded_children() -> None:
    """Children get one BLAS/OpenMP thread: set before they start, since they load numpy on import."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_pool(tasks: list[Task], workers: int, wall_timeout_s: float, on_result: Callable[[Task, dict], None],
             on_lost: Callable[[Task, str, float], dict], backend: str = "local", address: str | None = None) -> None:
    """Run every task, at most ``workers`` at once; see the module's docstring."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend {backend!r}: expected local or ray")
    if not wall_timeout_s > 0:
        raise ValueError("run_pool: wall_timeout_s must be > 0")
    single_threaded_children()  # local children and Ray's local workers inherit this environment
    if backend == "ray":
        _run_ray(tasks, workers, wall_timeout_s, on_result, on_lost, address)
    else:
        _run_local(tasks, workers, wall_timeout_s, on_result, on_lost)


def _child(task: Task, out: multiprocessing.Queue) -> None:
    """Runs in a fresh process: one task, one result on the queue."""
    out.put((task.key, task.fn(*task.args)))


def _run_local(tasks, workers, wall_timeout_s, on_result, on_lost) -> None:
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: nothing inherited of a parent's libsumo
    out: multiprocessing.Queue = ctx.Queue()
    pending = list(tasks)
    running: dict[tuple, tuple] = {}  # key -> (process, task, started)
    while pending or running:
        while pending and len(running) < max(1, workers):
            task = pending.pop(0)
            p = ctx.Process(target=_child, args=(task, out), daemon=True)
            p.start()
            running[task.key] = (p, task, time.monotonic())
        try:
            key, result = out.get(timeout=0.5)
            entry = running.pop(key, None)
            if entry is not None:  # else it was already recorded as lost: keep that
                entry[0].join(timeout=10)
                on_result(entry[1], result)
        except queue.Empty:
            pass
        for key, (proc, task, started) in list(running.items()):
            if not proc.is_alive() and out.empty():
                proc.join(timeout=1)
                time.sleep(0.2)
                if not out.empty():
                    continue  # its result is arriving
                running.pop(key)
                on_result(task, on_lost(task, f"process died (exit code {proc.exitcode})", time.monotonic() - started))
            elif time.monotonic() - started > wall_timeout_s:
                proc.kill()
                proc.join(timeout=5)
                running.pop(key)
                on_result(task, on_lost(task, f"process timeout after {wall_timeout_s:.0f} s", time.monotonic() - started))


def _call(task: Task) -> dict:
    return task.fn(*task.args)


def _run_ray(tasks, workers, wall_timeout_s, on_result, on_lost, address) -> None:
    import ray

    we_started = not ray.is_initialized()
    if we_started:
        kwargs = {"address": address} if address else {"num_cpus": max(1, workers)}
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(_call)  # a fresh worker per task
        refs = {remote.remote(task): task for task in tasks}
        seen_running: dict = {}  # ref -> when it was first seen running (queued tasks do not count)
        while refs:
            done, waiting = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                task = refs.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # the worker died (a libsumo crash, a kill) or the task raised
                    result = on_lost(task, f"ray task failed: {type(exc).__name__}", time.monotonic() -
                                     seen_running.get(ref, time.monotonic()))
                on_result(task, result)
            now = time.monotonic()
            for ref in waiting[: max(1, workers)]:  # Ray runs at most `workers` at once locally
                seen_running.setdefault(ref, now)
                if now - seen_running[ref] > wall_timeout_s:
                    ray.cancel(ref, force=True)
                    task = refs.pop(ref)
                    on_result(task, on_lost(task, f"process timeout after {wall_timeout_s:.0f} s", wall_timeout_s))
    finally:
        if we_started:
            ray.shutdown()
