"""The closed-loop runner: one visible loop per route, results written as they finish.

``run_route`` builds the world for a route, steps the agent at 10 Hz and records an episode log;
``evaluate`` (metrics.py) scores it. ``run_benchmark`` runs many routes and repetitions, each in
a fresh process (libsumo is one simulation per process, and a crash then costs one route),
appends each result to ``results.jsonl`` the moment it ends, skips what an earlier run of the
same folder finished, and records any crash or stuck process as that route's failure.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import queue
import time
import traceback
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from langauto.agents import Observation, RouteInfo, RoutePlan, make_agent
from langauto.episode import EpisodeLog, StepRecord
from langauto.instructions import InstructionConfig, Instructor
from langauto.metrics import COMPLETE_END_M, COMPLETE_RC, deviated, evaluate, passed_waypoints, timeout_s
from langauto.routes import Route
from sumo_scenarios.scenario import EgoSpec, PedestrianSpec, Scenario, TrafficSpec
from sumo_scenarios.sim import DT_S, World
from towns.netfile import directions_from, edge_infos, net_geometry

LMDRIVE_VEHICLES = {"Town01": 120, "Town02": 100, "Town03": 120, "Town04": 200, "Town05": 120, "Town06": 150,
                    "Town07": 110, "Town10": 120}
TIMING_FIELDS = ("wall_s", "steps_per_s")


@dataclass(frozen=True)
class RunConfig:
    agent: str = "expert"
    reps: int = 1
    seed: int = 0
    instructions: InstructionConfig = InstructionConfig()
    traffic_scale: float = 0.5  # share of LMDrive's background vehicles per town (1.0: the paper's counts)
    pedestrians: int = 40
    rig: str = "default"
    record_dir: str = ""  # write one rerun file per route and repetition here
    render_sensors: bool = False  # render the rig every step even if the agent does not use it (timing)
    wall_timeout_s: float = 900.0  # a route whose process runs longer is killed and recorded as failed

    def __post_init__(self):
        if self.reps < 1 or self.traffic_scale < 0 or self.pedestrians < 0:
            raise ValueError("RunConfig: reps >= 1, traffic_scale >= 0 and pedestrians >= 0")


def route_seed(base: int, route_id: str, rep: int) -> int:
    return zlib.crc32(f"{base}:{route_id}:{rep}".encode()) % (2**31)


def scenario_for(route: Route, rep: int, cfg: RunConfig) -> Scenario:
    seed = route_seed(cfg.seed, route.id, rep)
    vehicles = int(round(LMDRIVE_VEHICLES.get(route.town, 100) * cfg.traffic_scale))
    return Scenario(name=route.id, town=route.town, seed=seed, duration_s=timeout_s(route.length_m) + 1.0,
                    weather=route.weather, ego=EgoSpec(route=route.edges), traffic=TrafficSpec(vehicles=vehicles),
                    pedestrians=PedestrianSpec(count=cfg.pedestrians), source=f"route {route.id}")


def instruction_context(world: World) -> dict:
    """Questions the instruction timeline asks about the network at a route position."""
    plan = world.plan
    infos = {e.id: e for e in edge_infos(world.files.net)}

    def step_at(s):
        return next((st for st in plan.steps if st.start_s_m <= s < st.end_s_m), plan.steps[-1])

    def lane_at(s):
        st = step_at(s)
        lanes = infos[st.edge_id].driving_lane_indices
        return (lanes.index(st.lane_index) if st.lane_index in lanes else 0, len(lanes), 1)

    def on_highway(s):
        return infos[step_at(s).edge_id].kind in ("highway", "ramp")

    def road_word(s):
        return "highway" if on_highway(s) else "road"

    def t_missing(s):
        nxt = next((st for st in plan.steps if st.kind == "junction" and 0 <= st.start_s_m - s < 60.0), None)
        if nxt is None:
            return None
        dirs = directions_from(world.files.net, nxt.edge_id)
        if len({d for d in dirs if d in "slrLR"}) != 2:
            return None  # not a T seen from here
        for option, chars in (("STRAIGHT", "s"), ("LEFT", "lL"), ("RIGHT", "rR")):
            if not any(c in dirs for c in chars):
                return option
        return None

    return {"lane_at": lane_at, "on_highway": on_highway, "road_word": road_word, "t_missing": t_missing}


def stop_lines(world: World, waypoints: np.ndarray) -> list[int]:
    """Waypoint indices of the stop lines the route crosses (stop-controlled approaches)."""
    out = []
    for sign in net_geometry(world.files.net).stop_signs:
        d = np.hypot(waypoints[:, 0] - sign.xy[0], waypoints[:, 1] - sign.xy[1])
        k = int(np.argmin(d))
        if d[k] < 2.0:
            t = waypoints[min(k + 1, len(waypoints) - 1)] - waypoints[max(k - 1, 0)]
            if math.cos(math.atan2(t[1], t[0]) - sign.heading_rad) > 0.8:  # same direction as the route
                out.append(k)
    return sorted(set(out))


@dataclass(frozen=True)
class RouteFrame:
    """The scored stretch of a started World's route and what agents get told about it."""

    waypoints: np.ndarray  # (N, 2) from the route's start to its end, 1 m apart, world frame
    waypoint_s_m: np.ndarray  # (N,) their positions along the planned centreline
    stop_lines: list[int]  # waypoint indices of stop lines
    plan: RoutePlan  # the route as privileged agents are told it


def route_frame(world: World, route: Route) -> RouteFrame:
    path = world.route_path
    keep = (path.s_m >= route.start_s_m) & (path.s_m <= route.end_s_m)
    waypoints, wp_s = path.xy[keep], path.s_m[keep]
    lines = stop_lines(world, waypoints)
    spans = tuple((s.start_s_m, s.end_s_m) for s in world.plan.steps if s.kind == "junction")
    plan = RoutePlan(route.id, route.length_m, path.xy, path.s_m, route.start_s_m, route.end_s_m, spans,
                     tuple(float(wp_s[k]) for k in lines))
    return RouteFrame(waypoints, wp_s, lines, plan)


def run_route(route: Route, rep: int, cfg: RunConfig) -> tuple[dict, EpisodeLog]:
    """Drive one route once: the visible loop. Returns (result row, episode log)."""
    sc = scenario_for(route, rep, cfg)
    agent = make_agent(cfg.agent)
    t0 = time.perf_counter()
    with World(sc, route=route.edges, start_s_m=route.start_s_m) as world:
        st = world.start()
        frame_of_route = route_frame(world, route)
        waypoints, wp_s = frame_of_route.waypoints, frame_of_route.waypoint_s_m
        nodes = sorted({s.node_id for s in world.plan.steps if s.kind == "junction"})
        log = EpisodeLog(route.id, route.town, route.tier, rep, sc.seed, DT_S, [tuple(w) for w in waypoints.tolist()],
                         list(route.edges), nodes, frame_of_route.stop_lines)
        instructor = Instructor(route, cfg.instructions, sc.seed, instruction_context(world))
        privileged = agent.access == "privileged"
        agent.reset(RouteInfo(route.town, route.weather, "", frame_of_route.plan if privileged else None))
        sensors = recorder = None
        if agent.needs_sensors or cfg.record_dir or cfg.render_sensors:
            from sumo_scenarios.sensors.render import Sensors
            from sumo_scenarios.sensors.rig import PRESETS

            sensors = Sensors(world.files, PRESETS[cfg.rig], sc.weather, sc.seed)
        if cfg.record_dir:
            from sumo_scenarios.sensors.record import Recorder

            recorder = Recorder(Path(cfg.record_dir) / f"{route.id}_rep{rep}.rrd", name=route.id)
        passed, slow, n = 0, 0, len(waypoints)
        max_steps = int(math.ceil(timeout_s(route.length_m) / DT_S))
        try:
            for step in range(max_steps):
                shown = instructor.step(step, float(wp_s[min(passed, n - 1)]), st)
                frame = sensors.render(st, world.signal_states()) if sensors is not None else None
                obs = Observation(step, st.time_s, st.ego.speed_mps, shown.text, shown.notice,
                                  state=st if privileged else None)
                control = agent.act(obs)
                if recorder is not None:
                    recorder.log(st, frame, control)
                st = world.step(control)
                xy = np.array([st.ego.x_m, st.ego.y_m])
                passed = passed_waypoints(waypoints, xy, passed)
                log.steps.append(StepRecord(
                    st.step, st.ego.x_m, st.ego.y_m, st.ego.speed_mps, st.ego.edge_id, st.ego.on_road,
                    tuple((c.other_kind, c.other_id) for c in st.collisions),
                    tuple(lp.tls_id for lp in st.red_lights_crossed), shown.id, shown.misleading_index,
                    _lateral(waypoints, passed, xy)))
                slow = slow + 1 if st.ego.speed_mps < 0.1 else 0
                if 100.0 * passed / n > COMPLETE_RC and math.hypot(*(xy - waypoints[-1])) < COMPLETE_END_M:
                    log.termination = "completed"
                    break
                if deviated(waypoints, passed, xy):
                    log.termination = "route_deviation"
                    break
                if slow * DT_S > 180.0:
                    log.termination = "agent_blocked"
                    break
            else:
                log.termination = "timeout"
        finally:
            if recorder is not None:
                recorder.close()
    wall = time.perf_counter() - t0
    result = evaluate(log)
    row = {"route_id": route.id, "town": route.town, "tier": route.tier, "rep": rep, "seed": sc.seed,
           "agent": cfg.agent, "weather": route.weather, "route_length_m": round(route.length_m, 1),
           **result.as_dict(), "wall_s": round(wall, 2),
           "steps_per_s": round(len(log.steps) / max(wall, 1e-6), 1)}
    return row, log


def _lateral(waypoints: np.ndarray, passed: int, xy: np.ndarray) -> float:
    lo, hi = max(passed - 3, 0), min(passed + 8, len(waypoints))
    seg = waypoints[lo:hi]
    k = int(np.argmin(np.hypot(seg[:, 0] - xy[0], seg[:, 1] - xy[1])))
    a = seg[max(k - 1, 0)]
    b = seg[min(k + 1, len(seg) - 1)]
    t = b - a
    norm = float(np.hypot(*t)) or 1.0
    d = xy - seg[k]
    return float((t[0] * d[1] - t[1] * d[0]) / norm)


def failure_row(route: Route, rep: int, cfg: RunConfig, why: str, wall_s: float = 0.0) -> dict:
    return {"route_id": route.id, "town": route.town, "tier": route.tier, "rep": rep,
            "seed": route_seed(cfg.seed, route.id, rep), "agent": cfg.agent, "weather": route.weather,
            "route_length_m": round(route.length_m, 1), "ds": 0.0, "rc": 0.0, "is": 1.0,
            "status": f"Failed - crash: {why}", "infractions": {}, "off_route_pct": 0.0, "distance_m": 0.0,
            "duration_s": 0.0, "per_km": {}, "misleading_shown": 0, "misleading_complied": 0,
            "wall_s": round(wall_s, 2), "steps_per_s": 0.0}


def _child(route_d: dict, rep: int, cfg_d: dict, out: multiprocessing.Queue) -> None:
    """Runs in a fresh process: one route, one result (or the traceback) on the queue."""
    route = Route.from_dict(route_d)
    cfg = _cfg_from_dict(cfg_d)
    try:
        row, _log = run_route(route, rep, cfg)
    except Exception as exc:  # an agent or SUMO error: that route fails, the run goes on
        row = failure_row(route, rep, cfg, f"{type(exc).__name__}: {exc}".splitlines()[0][:300])
        row["traceback"] = traceback.format_exc()[-2000:]
    out.put((route.id, rep, row))


def _cfg_to_dict(cfg: RunConfig) -> dict:
    return dataclasses.asdict(cfg)


def _cfg_from_dict(d: dict) -> RunConfig:
    return RunConfig(**{**d, "instructions": InstructionConfig(**d["instructions"])})


def read_results(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut short by a kill: that route runs again
    return rows


def run_benchmark(routes: list[Route], cfg: RunConfig, out_dir: Path, workers: int = 1, progress: bool = True,
                  backend: str = "local", address: str | None = None) -> list[dict]:
    """Run every (route, repetition) not already in ``out_dir/results.jsonl``; returns all rows, sorted."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / "results.jsonl"
    config = out_dir / "config.json"
    scored = {k: v for k, v in _cfg_to_dict(cfg).items() if k not in ("reps", "record_dir", "wall_timeout_s")}
    if config.exists() and results.exists():
        before = json.loads(config.read_text()).get("run", {})
        before = {k: v for k, v in before.items() if k not in ("reps", "record_dir", "wall_timeout_s")}
        if before != scored:
            changed = sorted(k for k in set(before) | set(scored) if before.get(k) != scored.get(k))
            raise ValueError(f"{out_dir} holds results of another configuration (differs in {', '.join(changed)}): "
                             "use a new --out folder")
    done = {(r["route_id"], r["rep"]) for r in read_results(results)}
    tasks = [(r, rep) for r in routes for rep in range(cfg.reps) if (r.id, rep) not in done]
    config.write_text(json.dumps({"run": _cfg_to_dict(cfg), "routes": [r.id for r in routes]}, indent=1))
    bar = None
    if progress and tasks:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc=f"{cfg.agent}", unit="route")

    def write(row: dict) -> None:
        torn = results.exists() and results.stat().st_size > 0 and not results.read_bytes().endswith(b"\n")
        with results.open("a") as f:  # one line per finished route, flushed at once
            f.write(("\n" if torn else "") + json.dumps(row, sort_keys=True) + "\n")  # after a line cut by a kill
            f.flush()
            os.fsync(f.fileno())
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{row['route_id']} DS {row['ds']:.0f}")

    if backend == "ray":
        from langauto.ray_backend import run_with_ray

        run_with_ray(tasks, cfg, workers, address, write)
    else:
        _run_local(tasks, cfg, workers, write)
    if bar is not None:
        bar.close()
    rows = sorted(read_results(results), key=lambda r: (r["route_id"], r["rep"]))
    tmp = results.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    tmp.replace(results)  # the final file is in route order, whatever order routes finished in
    return rows


def single_threaded_children() -> None:
    """Children get one BLAS/OpenMP thread: set before they start, since they load numpy on import."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _run_local(tasks, cfg: RunConfig, workers: int, write) -> None:
    single_threaded_children()
    ctx = multiprocessing.get_context("spawn")
    out: multiprocessing.Queue = ctx.Queue()
    pending = list(tasks)
    running: dict[tuple[str, int], tuple] = {}  # key -> (process, route, started)
    cfg_d = _cfg_to_dict(cfg)
    while pending or running:
        while pending and len(running) < max(1, workers):
            route, rep = pending.pop(0)
            p = ctx.Process(target=_child, args=(route.as_dict(), rep, cfg_d, out), daemon=True)
            p.start()
            running[(route.id, rep)] = (p, route, time.monotonic())
        try:
            rid, rep, row = out.get(timeout=0.5)
            entry = running.pop((rid, rep), None)
            if entry is not None:  # else it was already recorded as timed out: keep that
                entry[0].join(timeout=10)
                write(row)
        except queue.Empty:
            pass
        for key, (proc, route, started) in list(running.items()):
            if not proc.is_alive() and out.empty():
                proc.join(timeout=1)
                time.sleep(0.2)
                if not out.empty():
                    continue  # its result is arriving
                running.pop(key)
                write(failure_row(route, key[1], cfg, f"process died (exit code {proc.exitcode})",
                                  time.monotonic() - started))
            elif time.monotonic() - started > cfg.wall_timeout_s:
                proc.kill()
                proc.join(timeout=5)
                running.pop(key)
                write(failure_row(route, key[1], cfg, f"process timeout after {cfg.wall_timeout_s:.0f} s",
                                  time.monotonic() - started))
