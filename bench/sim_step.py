"""World overhead benchmark: Town05, 100 vehicles, 50 pedestrians, 1000 steps at 10 Hz.

Runs the same demand in one process, first through ``World.step`` (the externally
driven ego, its bicycle model and all its queries: actors, lights, collisions, road
edge), recording where the ego went; then twice through bare libsumo calls with the
same ``Traffic`` top-up: once replaying the recorded ego with one ``moveToXY`` per
step and the same lane-follower work between steps (same traffic dynamics, same
caches churned: the ratio to this is the World's overhead), once with the ego as an
ordinary SUMO car (for reference). Only stepping is timed, never the lane follower. The last line is ``ratio=X.XX`` (target <= 1.25).
"""

from __future__ import annotations

import argparse
import math
import random
import tempfile
import time
from pathlib import Path

import libsumo  # the bare baseline talks to libsumo directly, on purpose

from langauto.demo import LaneFollower
from sumo_scenarios import loads_scenario
from sumo_scenarios.sim import EGO_ID, Traffic, World, _sumo_angle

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


def bare_run(world: World, seed: int, steps: int, replay: list | None, states: list | None = None
             ) -> tuple[float, int, int]:
    libsumo.start(world.sumo_args)
    libsumo.simulationStep()  # inserts the ego, as World.start does
    traffic = Traffic(world.demand, random.Random(f"{seed}:traffic"))
    traffic.populate()
    if replay is not None:
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)
        libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)
        x, y, angle = replay[0]
        libsumo.vehicle.moveToXY(EGO_ID, "", -1, x, y, angle, keepRoute=2)
        libsumo.simulationStep()
    driver = LaneFollower(world.route_path)
    elapsed = 0.0
    for i in range(steps):
        if states is not None:
            driver.act(states[i])  # the same agent work between steps as in the World run, untimed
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args()
    sc = loads_scenario(SCENARIO, "bench/sim_step.py")
    tmp = tempfile.TemporaryDirectory(prefix="bench-sim-step-")
    world = World(sc, work_dir=Path(tmp.name))  # its route file outlives world.close() for the bare runs
    st = world.start()
    driver = LaneFollower(world.route_path)
    half = world.params.length_m / 2
    poses = []

    def front(s) -> tuple[float, float, float]:
        e = s.ego
        return e.x_m + half * math.cos(e.yaw_rad), e.y_m + half * math.sin(e.yaw_rad), _sumo_angle(e.yaw_rad)

    poses.append(front(st))
    states = []
    world_s, actors = 0.0, 0
    for _ in range(args.steps):
        states.append(st)
        control = driver.act(st)
        t0 = time.perf_counter()
        st = world.step(control)
        world_s += time.perf_counter() - t0
        actors += len(st.actors)
        poses.append(front(st))
    counts = libsumo.vehicle.getIDCount(), libsumo.person.getIDCount()
    world.close()
    replay_s, *replay_counts = bare_run(world, sc.seed, args.steps, poses, states)
    own_s, *own_counts = bare_run(world, sc.seed, args.steps, None)
    print(f"{args.steps} steps; vehicles/persons at the end: World {counts}, replay {tuple(replay_counts)}, "
          f"SUMO-driven ego {tuple(own_counts)}; {actors / args.steps:.1f} actors within 50 m per step; "
          f"ego drove {driver.s_m:.0f} m")
    print(f"bare libsumo, SUMO-driven ego: {own_s:.3f} s ({1000 * own_s / args.steps:.2f} ms/step)")
    print(f"bare libsumo, replayed ego:    {replay_s:.3f} s ({1000 * replay_s / args.steps:.2f} ms/step)")
    print(f"World.step:                    {world_s:.3f} s ({1000 * world_s / args.steps:.2f} ms/step)")
    print(f"ratio={world_s / replay_s:.2f}")


if __name__ == "__main__":
    main()
