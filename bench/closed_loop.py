"""Closed-loop benchmark: where a step's time goes, and what a whole evaluation costs.

``--agent expert`` (the default): the tiny tier with the expert, one repetition, two workers, sensors
off and on (``langauto run``'s own path); the last line estimates the tiny tier x 3.

``--agent bevdriver``: BEVDriver-tiny (in its own process, as ``langauto run`` starts it) drives
``--steps`` steps of each of two tiny routes, the two at once in two processes (as ``--workers 2``
runs them), through the rollout. Per step and route it prints the World, the rendering (with the
instruction), the agent's answer (the boundary included), the boundary alone (one observation out
and a control back, measured apart) and the rest (control check, log, hooks); the whole loop's
step time over (render alone + agent alone), each part measured in the same process (target <=
1.10: the loop adds no more than 10 % to its parts); and the estimated wall time of the full
LangAuto evaluation (tiny + short + long, 3 repetitions) on 2 workers at that rate, from the
expert's simulated seconds per tier (the committed ``results/<tier>/expert`` runs where they exist,
else the figures below).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from langauto.routes import default_route_file, load_routes
from langauto.runner import RunConfig, run_benchmark

# simulated seconds of one repetition of each tier as the expert drives it (its results files, summed)
EXPERT_SIM_S = {"tiny": 870.0, "short": 1740.0, "long": 10900.0}
ROOT = Path(__file__).resolve().parent.parent


def expert_sim_s() -> dict[str, float]:
    """Simulated seconds per repetition of each tier: the committed expert runs where they exist."""
    out = dict(EXPERT_SIM_S)
    for tier in out:
        rows = ROOT / "results" / tier / "expert" / "results.jsonl"
        if rows.exists():
            rs = [json.loads(x) for x in rows.read_text().splitlines() if x.strip()]
            reps = len({r["rep"] for r in rs}) or 1
            out[tier] = sum(r["duration_s"] for r in rs) / reps
    return out


def drive(route_d: dict, steps: int) -> dict:
    """One route for ``steps`` steps with BEVDriver through the rollout: seconds per part, the loop's wall time."""
    from langauto.agents import RouteInfo
    from langauto.agents.process import start_agent
    from langauto.rollout import Rollout, start_course
    from langauto.routes import Route
    from langauto.runner import open_sensors, scenario_for
    from sumo_scenarios.sim import World

    route, cfg = Route.from_dict(route_d), RunConfig(agent="bevdriver")
    sc = scenario_for(route, 0, cfg)
    agent = start_agent("bevdriver")
    try:
        with World(sc, route=route.edges, start_s_m=route.start_s_m) as world:
            st = world.start()
            course = start_course(world, route, 0, sc.seed, cfg.instructions)
            ro = Rollout(world, st, course, sensors=open_sensors(world, sc, agent.rig or "default"),
                         ends=lambda *_: "", max_steps=steps + 1, labels=False)
            agent.reset(RouteInfo(route.town, route.weather, "bench"))
            ro.advance(agent.act(ro.observe("sensors")))  # the first step (the model warming up) is not counted
            ro.timings = dict.fromkeys(ro.timings, 0.0)
            t0 = time.perf_counter()
            for _ in range(steps):
                obs = ro.observe("sensors")
                t1 = time.perf_counter()
                sent = agent.act(obs)
                ro.timings["agent"] += time.perf_counter() - t1
                ro.advance(sent)
            wall = time.perf_counter() - t0
            frames = [(ro.state, world.signal_states())]
            sensors = ro.sensors
            t0 = time.perf_counter()
            for _ in range(20):  # the renderer alone, on the last state
                sensors.render(*frames[0], labels=False)
            render_alone = (time.perf_counter() - t0) / 20
    finally:
        agent.close()
    return {"timings": ro.timings, "wall_s": wall, "steps": steps, "render_alone_s": render_alone}


def agent_alone(steps: int) -> float:
    """Seconds per BEVDriver step in this process (no boundary), on a recorded-like observation."""
    import numpy as np

    from bevdriver.agent import BEVDriverAgent
    from langauto.agents.base import Observation, RouteInfo
    from sumo_scenarios.sensors.rig import PRESETS

    agent = BEVDriverAgent()
    rig = PRESETS[agent.rig]
    rng = np.random.default_rng(0)
    cams = {c.name: rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8) for c in rig.cameras}
    lidar = np.concatenate([rng.uniform(-30, 30, (6000, 2)), rng.uniform(-2, 2, (6000, 1)),
                            rng.uniform(0, 1, (6000, 1))], axis=1).astype(np.float32)
    agent.reset(RouteInfo("Town10", "ClearNoon", "bench"))
    obs = Observation(0, 0.0, 3.0, "Follow this road.", "", cams, lidar)
    for _ in range(20):  # the history fills (the committed window is 16 frames)
        agent.act(obs)
    t0 = time.perf_counter()
    for _ in range(steps):
        agent.act(obs)
    return (time.perf_counter() - t0) / steps


def bevdriver_mode(steps: int) -> None:
    import os

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from agent_boundary import round_trip
    from langauto.pool import Task, run_pool

    routes = [r for r in load_routes(default_route_file("tiny")) if r.town in ("Town10", "Town03")][:2]
    got: list[dict] = []
    run_pool([Task((r.id,), drive, (r.as_dict(), steps)) for r in routes], 2, 1800.0,
             lambda _t, res: got.append(res), lambda t, why, _w: {"lost": why})
    if any("lost" in g for g in got):
        raise SystemExit(f"a route was lost: {got}")
    boundary = round_trip("default", 100)
    alone = agent_alone(50)
    n = sum(g["steps"] for g in got)
    part = {k: 1000 * sum(g["timings"][k] for g in got) / n for k in got[0]["timings"]}
    loop_ms = 1000 * sum(g["wall_s"] for g in got) / n
    render_alone_ms = 1000 * sum(g["render_alone_s"] for g in got) / len(got)
    rest = loop_ms - part["world"] - part["render"] - part["instruction"] - part["agent"]
    print(f"per step, two routes at once ({n} steps): World {part['world']:.1f} ms, render + instruction "
          f"{part['render'] + part['instruction']:.1f} ms, agent {part['agent']:.1f} ms (its boundary alone "
          f"{1000 * boundary:.1f} ms), the rest {rest:.1f} ms; loop {loop_ms:.1f} ms = {1000 / loop_ms:.1f} steps/s "
          "per route")
    ratio = loop_ms / (render_alone_ms + 1000 * alone)
    print(f"render alone {render_alone_ms:.1f} ms, agent alone (in-process, one thread) {1000 * alone:.1f} ms, "
          f"each beside the other route: loop_ratio={ratio:.2f} (target <= 1.10)")
    sim = expert_sim_s()
    total_steps = 3 * sum(sim.values()) * 10
    hours = total_steps / (2 * 1000 / loop_ms) / 3600
    print(f"full LangAuto x3 (tiny {sim['tiny']:.0f} s, short {sim['short']:.0f} s, long {sim['long']:.0f} s "
          f"simulated per repetition): {total_steps:.0f} steps, about {hours:.1f} h on 2 workers at this rate "
          "(target <= 4)")


def expert_mode(towns) -> None:
    routes = [r for r in load_routes(default_route_file("tiny")) if not towns or r.town in towns]
    out = {}
    for label, sensors in (("sensors off", False), ("sensors on", True)):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rows = run_benchmark(routes, RunConfig(render_sensors=sensors), Path(tmp), 2, progress=False)
            wall = time.perf_counter() - t0
        sim = sum(r["duration_s"] for r in rows)
        ds = sum(r["ds"] for r in rows) / len(rows)
        out[label] = wall
        print(f"{label:12s}: {len(rows)} routes in {wall:6.1f} s wall, {sim:7.1f} s simulated, "
              f"{sim / wall:5.1f} sim-s per wall-s, mean DS {ds:.1f}")
    print(f"tiny tier x 3 repetitions with sensors on: about {3 * out['sensors on'] / 60:.1f} min (target <= 10)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agent", choices=["expert", "bevdriver"], default="expert")
    ap.add_argument("--towns", nargs="+", help="expert mode: the tiny routes of these towns")
    ap.add_argument("--steps", type=int, default=300, help="bevdriver mode: steps per route")
    args = ap.parse_args()
    if args.agent == "bevdriver":
        bevdriver_mode(args.steps)
    else:
        expert_mode(args.towns)


if __name__ == "__main__":
    main()
