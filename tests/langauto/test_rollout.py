"""The one rollout: the route-end rule, hooks, the labeller that rides along, and that nothing else steps a World."""

import ast
from pathlib import Path

import numpy as np
import pytest

from langauto.episode import StepRecord
from langauto.rollout import route_end

ROOT = Path(__file__).resolve().parents[2]
STRAIGHT = np.stack([np.arange(101.0), np.zeros(101)], axis=1)  # a 100 m route along +x, waypoints 1 m apart


def _at(x: float, y: float = 0.0) -> StepRecord:
    return StepRecord(0, x, y, 5.0, "e", True)


def test_a_route_is_completed_past_99_percent_within_10_m_of_its_end():
    # LB-1.0: RC above 99 % and the ego within 10 m of the last waypoint
    assert route_end(STRAIGHT, 99, _at(99.5), 0) == ""  # 99 m of 100: exactly 99 %, not above
    assert route_end(STRAIGHT, 100, _at(100.2), 0) == "completed"
    assert route_end(STRAIGHT, 100, _at(100.5, 9.0), 0) == "completed"  # 9.01 m from the end
    assert route_end(STRAIGHT, 100, _at(100.5, 12.0), 0) == ""  # 12.01 m from the end: drives on


def test_a_route_ends_30_m_off_its_next_waypoints():
    assert route_end(STRAIGHT, 50, _at(50.0, 29.0), 0) == ""
    assert route_end(STRAIGHT, 50, _at(50.0, 31.0), 0) == "route_deviation"
    assert route_end(STRAIGHT, 50, _at(56.0, 31.0), 0) == "route_deviation"  # 31.0 m from waypoint 54, the nearest


def test_an_agent_standing_more_than_180_s_is_blocked():
    assert route_end(STRAIGHT, 10, _at(10.0), 1800) == ""  # 180.0 s: not more than 180
    assert route_end(STRAIGHT, 10, _at(10.0), 1801) == "agent_blocked"


def _steppers() -> list[str]:
    """Calls ``<something world>.step(...)`` in shipped code outside the simulation package and the rollout."""
    found = []
    for pkg in ("towns", "sumo_scenarios", "langauto", "bevdriver", "bench"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel.startswith("sumo_scenarios/sim/") or rel == "langauto/rollout.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "step"
                        and "world" in ast.unparse(node.func.value).lower()):
                    found.append(f"{rel}:{node.lineno}")
    return found


def test_nothing_but_the_rollout_steps_a_world():
    assert _steppers() == []


@pytest.mark.sumo
@pytest.mark.slow
def test_hooks_see_every_step_and_a_labeller_never_drives():
    """The baseline drives a committed tiny route for 12 s, once alone and once with the expert labelling
    beside it: the same episode, step for step; every tick carries the expert's answer; hooks see the steps
    in order, the log's own lines, and are closed at the end."""
    from langauto.agents import RouteInfo
    from langauto.agents.process import InProcessAgent
    from langauto.rollout import Rollout, start_course
    from langauto.routes import default_route_file, load_routes
    from langauto.runner import RunConfig, scenario_for
    from sumo_scenarios.sim import World

    route = next(r for r in load_routes(default_route_file("tiny")) if r.town == "Town02")
    cfg = RunConfig()
    sc = scenario_for(route, 0, cfg)

    class Keep:
        def __init__(self):
            self.ticks, self.closed = [], False

        def __call__(self, t):
            self.ticks.append(t)

        def close(self):
            self.closed = True

    runs = []
    for with_labeller in (False, True):
        keep = Keep()
        with World(sc, route=route.edges, start_s_m=route.start_s_m) as world:
            st = world.start()
            course = start_course(world, route, 0, sc.seed, cfg.instructions)
            plan = course.framed.plan
            info = RouteInfo(route.town, route.weather, "t", plan)
            ro = Rollout(world, st, course, hooks=[keep], max_steps=120)
            trace = ro.run(InProcessAgent("baseline"), info,
                           labeller=InProcessAgent("expert") if with_labeller else None, labeller_info=info)
        assert trace == "" and keep.closed
        assert [t.step for t in keep.ticks] == list(range(len(course.log.steps)))
        assert [t.record for t in keep.ticks] == course.log.steps
        assert keep.ticks[-1].end == course.log.termination
        assert all(a.after is b.state for a, b in zip(keep.ticks, keep.ticks[1:]))  # each step starts where one ended
        runs.append((course.log, keep.ticks))
    (alone, ticks_alone), (labelled, ticks_labelled) = runs
    assert alone.steps == labelled.steps and len(alone.steps) == 120 and alone.termination == "timeout"
    assert all(t.label is None for t in ticks_alone)
    labels = [t.label for t in ticks_labelled]
    assert all(len(lb) == 3 and all(isinstance(v, float) for v in lb) for lb in labels)
    # the expert brakes where the blind baseline, driving, does not: their answers differ somewhere
    assert any(abs(lb[2] - t.sent[2]) > 0.1 or abs(lb[1] - t.sent[1]) > 0.1 for lb, t in zip(labels, ticks_labelled))
