"""Routes as Ray tasks: ``langauto run --backend ray [--address ...]``.

Each task runs one route in a Ray worker process that is not reused (``max_calls=1``: libsumo is
one simulation per process), returns its result row, and the driver writes it the moment it
arrives, as the local pool does. Episode logs go to ``--out/episodes`` from the worker, so on a
cluster ``--out`` must be on a file system the workers share. A task that raises or whose worker dies becomes that route's
failure. Without ``--address`` a local Ray instance with ``workers`` CPUs is started and stopped.
"""

from __future__ import annotations

from collections.abc import Callable


def _task(route_d: dict, rep: int, cfg_d: dict, out_dir: str) -> dict:
    from langauto.runner import route_task

    return route_task(route_d, rep, cfg_d, out_dir)


def run_with_ray(tasks: list, cfg, workers: int, address: str | None, write: Callable[[dict], None],
                 out_dir) -> None:
    import ray

    from langauto.runner import _cfg_to_dict, salvage

    from langauto.runner import single_threaded_children

    single_threaded_children()  # Ray's local workers inherit the driver's environment
    started = not ray.is_initialized()
    if started:
        kwargs = {"address": address} if address else {"num_cpus": max(1, workers)}
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(_task)
        cfg_d = _cfg_to_dict(cfg)
        import time

        refs = {remote.remote(route.as_dict(), rep, cfg_d, str(out_dir)): (route, rep) for route, rep in tasks}
        started: dict = {}  # ref -> when it was first seen running (queued tasks do not count)
        while refs:
            done, waiting = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                route, rep = refs.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as exc:  # the worker died (a libsumo crash, a kill)
                    row = salvage(route, rep, cfg, out_dir, f"ray task failed: {type(exc).__name__}", 0.0)
                write(row)
            now = time.monotonic()
            running = waiting[: max(1, workers)]  # Ray runs at most `workers` at once locally
            for ref in running:
                started.setdefault(ref, now)
                if now - started[ref] > cfg.wall_timeout_s:
                    ray.cancel(ref, force=True)
                    route, rep = refs.pop(ref)
                    write(salvage(route, rep, cfg, out_dir, f"process timeout after {cfg.wall_timeout_s:.0f} s",
                                  cfg.wall_timeout_s))
    finally:
        if started:
            ray.shutdown()
