"""The pool: a fresh process per task, results as they arrive, a dead or stuck task handed to on_lost."""

import os
import time

import pytest

from langauto.pool import Task, run_pool


def answer(x: int) -> dict:
    return {"x": x, "pid": os.getpid()}


def die() -> dict:
    os._exit(7)


def hang() -> dict:
    time.sleep(60)
    return {}


def _run(tasks, workers=2, timeout_s=20.0, backend="local"):
    got, lost = {}, []

    def on_lost(task, why, wall_s):
        lost.append((task.key, why))
        return {"lost": why}

    run_pool(tasks, workers, timeout_s, lambda task, result: got.__setitem__(task.key, result), on_lost, backend)
    return got, lost


def test_each_task_runs_in_a_process_of_its_own():
    got, lost = _run([Task(("a", k), answer, (k,)) for k in range(3)])
    assert lost == [] and {k: v["x"] for k, v in got.items()} == {("a", 0): 0, ("a", 1): 1, ("a", 2): 2}
    pids = {v["pid"] for v in got.values()}
    assert len(pids) == 3 and os.getpid() not in pids  # never reused, never this one


def test_a_task_that_dies_or_hangs_is_lost_and_the_others_finish():
    got, lost = _run([Task(("dies",), die, ()), Task(("hangs",), hang, ()), Task(("ok",), answer, (5,))],
                     workers=3, timeout_s=3.0)
    assert got[("ok",)]["x"] == 5
    assert dict(lost) == {("dies",): "process died (exit code 7)", ("hangs",): "process timeout after 3 s"}
    assert got[("dies",)] == {"lost": "process died (exit code 7)"}  # on_lost's row is the task's result


def test_a_bad_backend_or_timeout_is_refused():
    with pytest.raises(ValueError, match="backend"):
        run_pool([], 1, 10.0, print, print, backend="threads")
    with pytest.raises(ValueError, match="wall_timeout_s"):
        run_pool([], 1, 0.0, print, print)
