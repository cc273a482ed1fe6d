"""Renderer benchmark: 200 frames of a Town10 scenario with traffic.

1. Drives the scenario once (the baseline, through the rollout) and keeps each step's world state and signal states.
2. Default rig (4 x 160x120 cameras, 32 x 360 LiDAR), one process: frames/s, the full frame (labels,
   birdview, depth and semantic images) and the RGB + LiDAR a ``sensors`` agent reads alone
   (``sensors_frame=``: its time over the full frame's; target <= 0.6), and the same on the ``tiny``
   rig, whose cameras are the tiny model's 128 x 96 (``tiny_sensors_frame=``).
3. LMDrive rig at 224x224 (4 cameras, 64 x 900 LiDAR), one process: frames/s, and the same rays
   cast straight through Embree (the static town and the frame's actors, every ray through
   both, no shading, labels or culling): the ratio of a sensor frame to that raw cast.
4. LMDrive rig at 224x224 with two worker processes (OPENBLAS/OMP threads pinned to 1): frames/s.

Last line: ``ratio=X.XX fps_224=Y.Y`` (targets: ratio <= 1.5, fps_224 >= 20 on 2 cores).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

# one BLAS/OpenMP thread per process, set before numpy loads: two workers then use the two cores
# without the numpy ray maths oversubscribing them
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

SCENARIO = """
town = "Town10"
seed = 3
duration_s = 30
weather = "ClearNoon"
[ego]
min_route_m = 300
[traffic]
vehicles = 80
[pedestrians]
count = 60
"""

_SENSORS = None


def record_states(frames: int):
    from langauto.agents import RouteInfo
    from langauto.agents.process import InProcessAgent
    from langauto.rollout import Rollout, scenario_course
    from sumo_scenarios import loads_scenario
    from sumo_scenarios.sim import World

    sc = loads_scenario(SCENARIO, "bench/render.py")
    out = []
    with World(sc) as world:
        st = world.start()
        course = scenario_course(world)
        ro = Rollout(world, st, course, hooks=[lambda t: out.append((t.after, world.signal_states()))],
                     ends=lambda *_: "", max_steps=frames)
        ro.run(InProcessAgent("baseline"), RouteInfo(sc.map_ref, sc.weather, "bench", course.framed.plan))
        return world.files, out


def _init(files, rig_name: str, size: int) -> None:
    global _SENSORS
    from sumo_scenarios.sensors.render import Sensors
    from sumo_scenarios.sensors.rig import PRESETS, lmdrive

    _SENSORS = Sensors(files, lmdrive(size) if rig_name == "lmdrive" else PRESETS[rig_name])


def _render_chunk(items) -> int:
    points = 0
    for st, sig in items:
        points += len(_SENSORS.render(st, sig).lidar)
    return points


def _sensors_fps(states) -> float:
    """Frames/s of the RGB + LiDAR a ``sensors`` agent reads (no labels), on the rig ``_init`` set."""
    t0 = time.perf_counter()
    for st, sig in states:
        _SENSORS.render(st, sig, labels=False)
    return len(states) / (time.perf_counter() - t0)


def raw_cast(sensors, st) -> None:
    """The same rays through Embree with nothing else: static scene, then every ray through the actors."""
    from sumo_scenarios.sensors.raycast import DynamicScene
    from sumo_scenarios.sensors.render import actor_geometry

    origins, dirs, _ = sensors.rays(st.ego)
    sensors.caster.raw(origins, dirs)
    dyn = DynamicScene(*actor_geometry(st.actors))
    if dyn.n:
        dyn.scene.run(origins, dirs, output=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    files, states = record_states(args.frames)
    actors = sum(len(st.actors) for st, _ in states) / len(states)
    print(f"{len(states)} frames of Town10, {actors:.1f} actors within 50 m per frame")

    _init(files, "default", 0)
    t0 = time.perf_counter()
    _render_chunk(states)
    fps_default = len(states) / (time.perf_counter() - t0)
    print(f"default rig, 1 process:        {fps_default:6.1f} frames/s")
    fps_sensors = _sensors_fps(states)
    print(f"default rig, RGB + LiDAR only (what a sensors agent reads): {fps_sensors:6.1f} frames/s "
          f"(sensors_frame={fps_default / fps_sensors:.2f} x the full frame's time)")
    _init(files, "tiny", 0)
    fps_tiny = _sensors_fps(states)
    print(f"tiny rig (cameras at the tiny model's 128 x 96), RGB + LiDAR only: {fps_tiny:6.1f} frames/s "
          f"(tiny_sensors_frame={fps_default / fps_tiny:.2f} x the default rig's full frame)")

    _init(files, "lmdrive", args.size)
    sensors = _SENSORS
    t0 = time.perf_counter()
    for st, sig in states:
        sensors.render(st, sig)
    frame_s = (time.perf_counter() - t0) / len(states)
    t0 = time.perf_counter()
    for st, _ in states:
        raw_cast(sensors, st)
    raw_s = (time.perf_counter() - t0) / len(states)
    rays = sum(len(c.ray_dirs()) for c in sensors.rig.cameras) + len(sensors.rig.lidar.ray_dirs())
    print(f"lmdrive rig {args.size}, 1 process:  {1 / frame_s:6.1f} frames/s ({1000 * frame_s:.1f} ms/frame; "
          f"raw Embree cast {1000 * raw_s:.1f} ms for {rays} camera+LiDAR rays and the birdview)")

    chunks = [states[i::args.workers] for i in range(args.workers)]
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: nothing inherited from the parent's libsumo
    with ProcessPoolExecutor(args.workers, mp_context=ctx, initializer=_init,
                             initargs=(files, "lmdrive", args.size)) as pool:
        list(pool.map(_render_chunk, [states[:2]] * args.workers))  # warm the workers up
        t0 = time.perf_counter()
        list(pool.map(_render_chunk, chunks))
        fps_224 = len(states) / (time.perf_counter() - t0)
    print(f"lmdrive rig {args.size}, {args.workers} workers:  {fps_224:6.1f} frames/s")
    print(f"ratio={frame_s / raw_s:.2f} fps_224={fps_224:.1f}")


if __name__ == "__main__":
    main()
