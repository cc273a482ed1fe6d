"""World overhead benchmark: Town05, 100 vehicles, 50 pedestrians, 1000 steps at 10 Hz.

Runs the same demand in one process, first through ``World.step`` (the externally
driven ego, its bicycle model and all its queries: actors, lights, collisions, road
edge), recording where the ego went; then twice through bare libsumo calls with the
same ``Traffic`` top-up: once replaying the recorded ego with one ``moveToXY`` per
step and the same baseline-agent work between steps (same traffic dynamics, same
caches churned: the ratio to this is the World's overhead), once with the ego as an
ordinary SUMO car (for reference). Only stepping is timed, never the agent (the World run goes through ``langauto.rollout``, whose
``timings["world"]`` is the time spent in ``World.step``). The last line is ``ratio=X.XX`` (target <= 1.25).
"""

from __future__ import annotations

import argparse
import math
import random
import tempfile
import time
from pathlib import Path

import libsumo  # the bare baseline talks to libsumo directly, on purpose

from langauto.agents import Observation, RouteInfo
from langauto.agents.process import InProcessAgent
from langauto.rollout import Rollout, scenario_course
from sumo_scenarios import loads_scenario
from sumo_scenarios.sim import EGO_ID, Traffic, World, sumo_angle

SCENARIO = """
town = "Town05"
seed = 1
duration_s = 110
[ego]
min_route_m = 600
[traffic]
vehicles = 100
[pedestrians]
count = 50
"""


def bare_run(world: World, seed: int, steps: int, replay: list | None, states: list | None = None,
             plan=None) -> tuple[float, int, int]:
    libsumo.start(world.sumo_args)
    libsumo.simulationStep()  # inserts the ego, as World.start does
    if replay is not None:  # the ego at its start before any traffic, as World.start does
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)
        libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)
        x, y, angle = replay[0]
        libsumo.vehicle.moveToXY(EGO_ID, "", -1, x, y, angle, keepRoute=2)
        libsumo.simulationStep()
    traffic = Traffic(world.demand, random.Random(f"{seed}:traffic"))
    traffic.populate()
    if replay is not None:
        libsumo.vehicle.moveToXY(EGO_ID, "", -1, x, y, angle, keepRoute=1)
        libsumo.simulationStep()
    driver = InProcessAgent("baseline")
    if states is not None:
        driver.reset(RouteInfo(world.scenario.map_ref, world.scenario.weather, "bench", plan))
    elapsed = 0.0
    for i in range(steps):
        if states is not None:  # the same agent work between steps as in the World run, untimed
            driver.act(Observation(i, states[i].time_s, states[i].ego.speed_mps, "", state=states[i]))
        t0 = time.perf_counter()
        if replay is not None:
            x, y, angle = replay[i + 1]
            libsumo.vehicle.moveToXY(EGO_ID, "", -1, x, y, angle, keepRoute=1)
        libsumo.simulationStep()
        traffic.top_up()
        elapsed += time.perf_counter() - t0
    counts = libsumo.vehicle.getIDCount(), libsumo.person.getIDCount()
    libsumo.close()
    return elapsed, *counts


def world_run(sc, work_dir: Path, steps: int):
    """Time World.step with the baseline driving; returns seconds, the ego's front poses, states, counts."""
    world = World(sc, work_dir=work_dir)  # its route file outlives world.close() for the bare runs
    st = world.start()
    course = scenario_course(world)
    half = world.params.length_m / 2

    def front(s) -> tuple[float, float, float]:
        e = s.ego
        return e.x_m + half * math.cos(e.yaw_rad), e.y_m + half * math.sin(e.yaw_rad), sumo_angle(e.yaw_rad)

    poses, states, actors = [front(st)], [], [0]

    def keep(t) -> None:
        states.append(t.state)
        actors[0] += len(t.after.actors)
        poses.append(front(t.after))

    ro = Rollout(world, st, course, hooks=[keep], ends=lambda *_: "", max_steps=steps)
    ro.run(InProcessAgent("baseline"), RouteInfo(sc.map_ref, sc.weather, "bench", course.framed.plan))
    counts = libsumo.vehicle.getIDCount(), libsumo.person.getIDCount()
    world.close()
    driven = float(course.framed.waypoint_s_m[min(ro.passed, len(course.framed.waypoint_s_m) - 1)])
    return world, ro.timings["world"], poses, states, counts, actors[0] / steps, driven, course.framed.plan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3, help="runs of each kind; the fastest of each counts")
    args = ap.parse_args()
    sc = loads_scenario(SCENARIO, "bench/sim_step.py")
    times = {"world": [], "replay": [], "own": []}
    with tempfile.TemporaryDirectory(prefix="bench-sim-step-") as tmp:
        for _ in range(args.repeat):
            world, world_s, poses, states, counts, actors, driven, plan = world_run(sc, Path(tmp), args.steps)
            replay_s, *replay_counts = bare_run(world, sc.seed, args.steps, poses, states, plan)
            own_s, *own_counts = bare_run(world, sc.seed, args.steps, None)
            times["world"].append(world_s)
            times["replay"].append(replay_s)
            times["own"].append(own_s)
    best = {k: min(v) for k, v in times.items()}
    print(f"{args.steps} steps x {args.repeat} runs each; vehicles/persons at the end: World {counts}, "
          f"replay {tuple(replay_counts)}, SUMO-driven ego {tuple(own_counts)}; {actors:.1f} actors within 50 m "
          f"per step; ego drove {driven:.0f} m")
    for key, label in (("own", "bare libsumo, SUMO-driven ego"), ("replay", "bare libsumo, replayed ego"),
                       ("world", "World.step")):
        runs = " ".join(f"{t:.3f}" for t in times[key])
        print(f"{label + ':':<31}{best[key]:.3f} s best ({1000 * best[key] / args.steps:.2f} ms/step; runs {runs})")
    print(f"ratio={best['world'] / best['replay']:.2f}")


if __name__ == "__main__":
    main()
