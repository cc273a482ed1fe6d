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
import secrets
import sys
import tempfile
import time
import traceback
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from langauto.agents import IN_PROCESS, GroundTruth, InvalidControl, Observation, RouteInfo, RoutePlan, check_control
from langauto.episode import EpisodeLog, EpisodeWriter, StepRecord, compress, finish_partial, read_episode
from langauto.instructions import InstructionConfig, Instructor
from langauto.metrics import (BLOCKED_S, COMPLETE_END_M, COMPLETE_RC, PENALTY, Infraction, completion_pct,
                              deviated, evaluate, infractions, off_route_pct, passed_waypoints, timeout_s)
from langauto.routes import Route
from sumo_scenarios.scenario import EgoSpec, PedestrianSpec, Scenario, TrafficSpec
from sumo_scenarios.sim import DT_S, World
from towns.netfile import directions_from, edge_infos, net_geometry

LMDRIVE_VEHICLES = {"Town01": 120, "Town02": 100, "Town03": 120, "Town04": 200, "Town05": 120, "Town06": 150,
                    "Town07": 110, "Town10": 120}
TIMING_FIELDS = ("wall_s", "steps_per_s")
# settings that do not change a score: a folder may be resumed with other values
UNSCORED = ("reps", "record_dir", "wall_timeout_s", "episode_logs", "agent_step_timeout_s",
            "agent_first_step_timeout_s", "video_dir")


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
    agent_options: dict = dataclasses.field(default_factory=dict)  # keyword arguments for the agent's class
    agent_step_timeout_s: float = 5.0  # an agent that does not answer a step within this fails the route
    agent_first_step_timeout_s: float = 120.0  # for starting, reset and the first step (a model loads)
    episode_logs: bool = False  # keep each route's per-step log (OUT/episodes/*.jsonl.gz)
    route_seed: int | None = None  # routes generated with this seed instead of the committed files
    video_dir: str = ""  # write one MP4 per route and repetition here (langauto/video.py)

    def __post_init__(self):
        if self.reps < 1 or self.traffic_scale < 0 or self.pedestrians < 0:
            raise ValueError("RunConfig: reps >= 1, traffic_scale >= 0 and pedestrians >= 0")
        if not (self.agent_step_timeout_s > 0 and self.agent_first_step_timeout_s > 0 and self.wall_timeout_s > 0):
            raise ValueError("RunConfig: timeouts must be positive")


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
    changes = tuple((s.start_s_m, s.end_s_m) for s in world.plan.steps if s.kind == "change")
    plan = RoutePlan(route.id, route.length_m, path.xy, path.s_m, route.start_s_m, route.end_s_m, spans,
                     tuple(float(wp_s[k]) for k in lines), changes)
    return RouteFrame(waypoints, wp_s, lines, plan)


def observation(access: str, step: int, st, shown, frame) -> Observation:
    """What an agent of ``access`` level is told this step: exactly that level's fields."""
    cameras = lidar = labels = None
    if frame is not None:
        cameras = {name: cam.rgb for name, cam in frame.cameras.items()}
        lidar = frame.lidar
        if access != "sensors":
            lb = frame.labels
            labels = GroundTruth(lb.detection, lb.light_state, lb.stop_sign, lb.junction, lb.bev,
                                 {n: c.depth_m for n, c in frame.cameras.items() if c.depth_m is not None},
                                 {n: c.semantic for n, c in frame.cameras.items() if c.semantic is not None},
                                 frame.lidar_semantic)
    return Observation(step, st.time_s, st.ego.speed_mps, shown.text, shown.notice, cameras, lidar, labels,
                       shown.id if access != "sensors" else -1, st if access == "privileged" else None)


def row_meta(route: Route, rep: int, cfg: RunConfig, access: str, isolation: str) -> dict:
    """The result row's fields that are not scores (written into the episode log's header)."""
    return {"route_id": route.id, "town": route.town, "tier": route.tier, "rep": rep,
            "seed": route_seed(cfg.seed, route.id, rep), "agent": cfg.agent, "access": access,
            "isolation": isolation, "weather": route.weather, "route_length_m": round(route.length_m, 1),
            "route_seed": cfg.route_seed}


def row_of(log: EpisodeLog, meta: dict, end: dict) -> dict:
    """A result row from an episode log alone: what ``langauto rescore`` recomputes."""
    return {**meta, **evaluate(log).as_dict(), **{k: end[k] for k in (*TIMING_FIELDS, "traceback") if k in end}}


@dataclass
class RouteStart:
    """A started route's fixed parts: what the loop reads each step (shared with ``langauto.gym``)."""

    framed: RouteFrame
    instructor: Instructor
    log: EpisodeLog  # empty steps; the loop appends to it
    max_steps: int  # the route's timeout in steps


def start_route(world: World, route: Route, rep: int, sc: Scenario, cfg: RunConfig) -> RouteStart:
    """After ``world.start()``: the scored waypoints, the instruction timeline and the empty episode log."""
    framed = route_frame(world, route)
    nodes = sorted({s.node_id for s in world.plan.steps if s.kind == "junction"})
    instructor = Instructor(route, cfg.instructions, sc.seed, instruction_context(world))
    timeline = [{"id": t.id, "family": t.family, "start_s_m": t.start_s_m, "end_s_m": t.end_s_m,
                 "misleading": t.misleading} for t in instructor.timeline]
    log = EpisodeLog(route.id, route.town, route.tier, rep, sc.seed, DT_S,
                     [tuple(w) for w in framed.waypoints.tolist()], list(route.edges), nodes, framed.stop_lines,
                     timeline=timeline, waypoint_s_m=[float(v) for v in framed.waypoint_s_m])
    return RouteStart(framed, instructor, log, int(math.ceil(timeout_s(route.length_m) / DT_S)))


def open_sensors(world: World, sc: Scenario, rig: str):
    from sumo_scenarios.sensors.render import Sensors
    from sumo_scenarios.sensors.rig import PRESETS

    return Sensors(world.files, PRESETS[rig], sc.weather, sc.seed)


def checked_control(sent):
    """The harness's Control from what the agent sent; AgentFailure('invalid_control') if it cannot be one."""
    from langauto.agents.process import AgentFailure

    try:
        control, _clamped = check_control(*sent)
    except InvalidControl as exc:
        raise AgentFailure("invalid_control", str(exc)) from None
    return control


def step_record(st, shown, sent, control, waypoints: np.ndarray, passed: int) -> StepRecord:
    """The episode log's line for a step: ``st`` the state after it, ``passed`` the progress there."""
    xy = np.array([st.ego.x_m, st.ego.y_m])
    return StepRecord(
        st.step, st.ego.x_m, st.ego.y_m, st.ego.speed_mps, st.ego.edge_id, st.ego.on_road,
        tuple({"kind": c.other_kind, "id": c.other_id, **_collision_facts(c, st)} for c in st.collisions),
        tuple(lp.tls_id for lp in st.red_lights_crossed), shown.id, shown.misleading_index,
        _lateral(waypoints, passed, xy), st.ego.yaw_rad, tuple(sent), (control.steer, control.throttle, control.brake),
        shown.text, shown.notice, shown.nav_index, st.time_s)


def route_end(waypoints: np.ndarray, passed: int, rec: StepRecord, slow_steps: int) -> str:
    """Why the route ends after this step ('' if it goes on): completed, route_deviation, agent_blocked."""
    xy = np.array([rec.x_m, rec.y_m])
    if completion_pct(waypoints, passed) > COMPLETE_RC and math.hypot(*(xy - waypoints[-1])) < COMPLETE_END_M:
        return "completed"
    if deviated(waypoints, passed, xy):
        return "route_deviation"
    if slow_steps * DT_S > BLOCKED_S:
        return "agent_blocked"
    return ""


def finish_log(writer: EpisodeWriter, log: EpisodeLog, log_path: Path, wall_s: float, trace: str = ""
               ) -> tuple[dict, EpisodeLog]:
    """Write the end line and read the log back: the row comes from the log as written (rescore gives the same)."""
    end = {"wall_s": round(wall_s, 2), "steps_per_s": round(len(log.steps) / max(wall_s, 1e-6), 1)}
    if trace:
        end["traceback"] = trace
    writer.end(log.termination, log.crash, end)
    log, meta, end = read_episode(log_path)
    return row_of(log, meta, end), log


class RunningScore:
    """RC, IS and DS of the episode so far, after each step: evaluate()'s formula on the log up to now.

    Built from the metrics' own functions; infractions and off-route driving are recomputed only on
    steps that can change them (a contact, a red light, near a stop line, off the route's edges), so
    the update after a finished log's last step gives evaluate()'s rc, is and ds (tested).
    """

    def __init__(self, log: EpisodeLog, waypoints: np.ndarray):
        self.log, self.waypoints = log, waypoints
        self.own = set(log.route_edges)
        self.found: list[Infraction] = []
        self.off_pct = 0.0
        self.rc, self.is_, self.ds = 0.0, 1.0, 0.0

    def update(self, passed: int, completed: bool) -> list[Infraction]:
        """After ``log.steps`` grew by a step at progress ``passed``: the infractions counted at it."""
        rec = self.log.steps[-1]
        new: list[Infraction] = []
        if rec.collisions or rec.red_lights or any(line - 5 <= passed <= line + 5 for line in self.log.stop_lines):
            before = {(i.kind, i.step, i.other) for i in self.found}
            self.found = infractions(self.log)
            new = [i for i in self.found if (i.kind, i.step, i.other) not in before]
        if rec.edge_id not in self.own:
            self.off_pct = off_route_pct(self.log)
        is_ = 1.0
        for inf in self.found:
            is_ *= PENALTY[inf.kind]
        self.is_ = is_ * (1.0 - self.off_pct / 100.0)
        self.rc = 100.0 if completed else (completion_pct(self.waypoints, passed) if len(self.waypoints) > 1 else 0.0)
        self.ds = self.rc * self.is_
        return new


def _video_step(video, score: RunningScore, frame, rec: StepRecord, passed: int, end: str, waypoints, rig: str,
                title: str) -> None:
    """One frame of ``langauto run --video``: the sensor frame the agent saw, the step's log line, scores.
    Returns the video, or None once drawing failed (the route drives on without it)."""
    from langauto.video import Hud
    from sumo_scenarios.sensors.rig import PRESETS

    try:
        new = score.update(passed, end == "completed")
        hud = Hud(rec.time_s, rec.speed_mps, *rec.applied, rec.instruction, rec.notice, rec.misleading_index >= 0,
                  score.rc, score.is_, score.ds, tuple(i.kind for i in new), title)
        video.add(video.compose_sensors(frame, hud, waypoints, PRESETS[rig]))
        return video
    except Exception as exc:  # a video is never worth a route's score: stop drawing, drive on
        print(f"warning: {video.path}: video stopped at step {rec.step}: {type(exc).__name__}: {exc}", file=sys.stderr)
        video.close()
        return None


def run_route(route: Route, rep: int, cfg: RunConfig, log_path: Path | None = None) -> tuple[dict, EpisodeLog]:
    """Drive one route once: the visible loop. Returns (result row, episode log).

    The log is written to ``log_path`` as the route runs (plain JSONL; a temporary file if none is
    given). The agent runs behind the process boundary unless it is one of ours (expert, baseline).
    """
    from langauto.agents.process import AgentFailure, start_agent

    sc = scenario_for(route, rep, cfg)
    t0 = time.perf_counter()
    tmp = None
    if log_path is None:
        tmp = tempfile.TemporaryDirectory(prefix="langauto-episode-")
        log_path = Path(tmp.name) / "episode.jsonl"
    agent = start_agent(cfg.agent, cfg.agent_options, cfg.agent_step_timeout_s, cfg.agent_first_step_timeout_s)
    writer = recorder = video = None
    try:
        meta = row_meta(route, rep, cfg, agent.access, agent.isolation)
        with World(sc, route=route.edges, start_s_m=route.start_s_m) as world:
            st = world.start()
            started = start_route(world, route, rep, sc, cfg)
            framed, instructor, log = started.framed, started.instructor, started.log
            waypoints, wp_s = framed.waypoints, framed.waypoint_s_m
            writer = EpisodeWriter(log_path, log, meta)
            privileged = agent.access == "privileged"
            sensors = None
            if agent.needs_sensors or cfg.record_dir or cfg.render_sensors or cfg.video_dir:
                sensors = open_sensors(world, sc, cfg.rig)
            if cfg.record_dir:
                from sumo_scenarios.sensors.record import Recorder

                recorder = Recorder(Path(cfg.record_dir) / f"{route.id}_rep{rep}.rrd", name=route.id)
            if cfg.video_dir:
                from langauto.video import RouteVideo

                video = RouteVideo(Path(cfg.video_dir) / f"{route.id}_rep{rep}.mp4")
                score, title = RunningScore(log, waypoints), f"{route.id} rep {rep}  {agent.name}"
            passed, slow, n, trace = 0, 0, len(waypoints), ""
            try:
                agent.reset(RouteInfo(route.town, route.weather, secrets.token_hex(8),
                                      framed.plan if privileged else None))
                for step in range(started.max_steps):
                    shown = instructor.step(step, float(wp_s[min(passed, n - 1)]), st)
                    frame = sensors.render(st, world.signal_states()) if sensors is not None else None
                    sent = agent.act(observation(agent.access, step, st, shown, frame if agent.needs_sensors
                                                 else None))
                    control = checked_control(sent)
                    if recorder is not None:
                        recorder.log(st, frame, control)
                    st = world.step(control)
                    passed = passed_waypoints(waypoints, np.array([st.ego.x_m, st.ego.y_m]), passed)
                    rec = step_record(st, shown, sent, control, waypoints, passed)
                    log.steps.append(rec)
                    writer.step(rec)
                    slow = slow + 1 if st.ego.speed_mps < 0.1 else 0
                    end = route_end(waypoints, passed, rec, slow)
                    if video is not None:
                        video = _video_step(video, score, frame, rec, passed, end, agent.last_waypoints, cfg.rig,
                                            title)
                    if end:
                        log.termination = end
                        break
                else:
                    log.termination = "timeout"
            except AgentFailure as exc:  # the agent failed: the route ends here, keeping what it did
                log.termination, log.crash = exc.kind, exc.detail.splitlines()[0][:300] if exc.detail else ""
                trace = "\n".join(exc.detail.splitlines()[1:])[-2000:]
            except Exception as exc:  # the simulator or the harness failed: the same, as a crash
                log.termination, log.crash = "crash", f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
                trace = traceback.format_exc()[-2000:]
            finally:
                if recorder is not None:
                    recorder.close()
                if video is not None:
                    video.close()
        return finish_log(writer, log, log_path, time.perf_counter() - t0, trace)
    finally:
        agent.close()
        if writer is not None:
            writer.close()
        if tmp is not None:
            tmp.cleanup()


def _collision_facts(c, st) -> dict:
    """A collision as logged: the World's own fields (JSON-able) and the ego's pose at that step."""
    facts = {k: v for k, v in dataclasses.asdict(c).items() if k not in ("other_id", "other_kind")}
    e = st.ego
    facts["ego"] = {"x_m": e.x_m, "y_m": e.y_m, "yaw_rad": e.yaw_rad, "speed_mps": e.speed_mps, "edge_id": e.edge_id}
    return facts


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
    """The row of a route that failed before it drove (nothing to keep): RC 0."""
    meta = row_meta(route, rep, cfg, "unknown", "in-process" if cfg.agent in IN_PROCESS else "process")
    return {**meta, "ds": 0.0, "rc": 0.0, "is": 1.0, "status": f"Failed - crash: {why}", "infractions": {},
            "off_route_pct": 0.0, "distance_m": 0.0, "duration_s": 0.0, "per_km": {}, "misleading_shown": 0,
            "misleading_complied": 0, "controls_clamped": 0, "collision_classes": {}, "following": {}, "wall_s": round(wall_s, 2),
            "steps_per_s": 0.0}


def episode_paths(out_dir: Path, route_id: str, rep: int) -> tuple[Path, Path]:
    """(the log while the route runs, the kept compressed log)."""
    name = f"{route_id}_rep{rep}"
    return Path(out_dir) / "episodes" / f".{name}.partial.jsonl", Path(out_dir) / "episodes" / f"{name}.jsonl.gz"


def route_task(route_d: dict, rep: int, cfg_d: dict, out_dir: str) -> dict:
    """One route in the calling process (a fresh one per route): its result row, never an exception.

    Its episode log is written under ``out_dir/episodes`` as it runs and kept, compressed, when the
    run asks for episode logs; if this process dies, :func:`salvage` scores what the log holds.
    """
    route = Route.from_dict(route_d)
    cfg = _cfg_from_dict(cfg_d)
    partial, kept = episode_paths(Path(out_dir), route.id, rep)
    try:
        row, _log = run_route(route, rep, cfg, partial)
    except Exception as exc:  # before the route could drive (the agent did not start, SUMO did not)
        row = failure_row(route, rep, cfg, f"{type(exc).__name__}: {exc}".splitlines()[0][:300])
        row["traceback"] = traceback.format_exc()[-2000:]
        partial.unlink(missing_ok=True)
        return row
    if cfg.episode_logs:
        compress(partial, kept)
    partial.unlink(missing_ok=True)
    return row


def salvage(route: Route, rep: int, cfg: RunConfig, out_dir: Path, why: str, wall_s: float) -> dict:
    """The row of a route whose process died or was killed: what its log holds, scored, as a crash."""
    partial, kept = episode_paths(out_dir, route.id, rep)
    if not partial.exists():
        return failure_row(route, rep, cfg, why, wall_s)
    try:
        finish_partial(partial, "crash", why, {"wall_s": round(wall_s, 2), "steps_per_s": 0.0})
        log, meta, end = read_episode(partial)
    except (ValueError, OSError, KeyError, TypeError):  # died before its header was complete
        partial.unlink(missing_ok=True)
        return failure_row(route, rep, cfg, why, wall_s)
    if cfg.episode_logs:
        compress(partial, kept)
    partial.unlink(missing_ok=True)
    return row_of(log, meta, end)


def _child(route_d: dict, rep: int, cfg_d: dict, out_dir: str, out: multiprocessing.Queue) -> None:
    """Runs in a fresh process: one route, one result on the queue."""
    row = route_task(route_d, rep, cfg_d, out_dir)
    out.put((row["route_id"], rep, row))


def _cfg_to_dict(cfg: RunConfig) -> dict:
    return dataclasses.asdict(cfg)


def _cfg_from_dict(d: dict) -> RunConfig:
    return RunConfig(**{**d, "instructions": InstructionConfig(**d["instructions"])})


def read_results(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if line:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a kill: that route runs again
            if not (isinstance(row, dict) and isinstance(row.get("route_id"), str) and isinstance(row.get("rep"), int)
                    and all(isinstance(row.get(m), (int, float)) and not isinstance(row.get(m), bool)
                            for m in ("ds", "rc", "is"))):
                raise ValueError(f"{path}: line {k}: expected a result row (route_id, rep, ds, rc, is, ...), "
                                 f"got {line[:60]}")
            rows.append(row)
    return rows


def pending_runs(routes: list[Route], reps: int, out_dir: Path) -> list[tuple[Route, int]]:
    """The (route, repetition) pairs without a row in ``out_dir/results.jsonl`` yet (what a run resumes)."""
    done = {(r["route_id"], r["rep"]) for r in read_results(Path(out_dir) / "results.jsonl")}
    return [(r, rep) for r in routes for rep in range(reps) if (r.id, rep) not in done]


def run_benchmark(routes: list[Route], cfg: RunConfig, out_dir: Path, workers: int = 1, progress: bool = True,
                  backend: str = "local", address: str | None = None) -> list[dict]:
    """Run every (route, repetition) not already in ``out_dir/results.jsonl``; returns all rows, sorted."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / "results.jsonl"
    config = out_dir / "config.json"
    scored = {k: v for k, v in _cfg_to_dict(cfg).items() if k not in UNSCORED}
    if config.exists() and results.exists():
        from langauto.dataset import read_json

        before = read_json(config).get("run")
        if not isinstance(before, dict):
            raise ValueError(f"{config}: expected an object with a 'run' object (a run's config.json)")
        before = {k: v for k, v in before.items() if k not in UNSCORED}
        if before != scored:
            changed = sorted(k for k in set(before) | set(scored) if before.get(k) != scored.get(k))
            raise ValueError(f"{out_dir} holds results of another configuration (differs in {', '.join(changed)}): "
                             "use a new --out folder")
    tasks = pending_runs(routes, cfg.reps, out_dir)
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

        run_with_ray(tasks, cfg, workers, address, write, out_dir)
    else:
        _run_local(tasks, cfg, workers, write, out_dir)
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


def _run_local(tasks, cfg: RunConfig, workers: int, write, out_dir: Path) -> None:
    single_threaded_children()
    ctx = multiprocessing.get_context("spawn")
    out: multiprocessing.Queue = ctx.Queue()
    pending = list(tasks)
    running: dict[tuple[str, int], tuple] = {}  # key -> (process, route, started)
    cfg_d = _cfg_to_dict(cfg)
    while pending or running:
        while pending and len(running) < max(1, workers):
            route, rep = pending.pop(0)
            p = ctx.Process(target=_child, args=(route.as_dict(), rep, cfg_d, str(out_dir), out), daemon=True)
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
                write(salvage(route, key[1], cfg, out_dir, f"process died (exit code {proc.exitcode})",
                              time.monotonic() - started))
            elif time.monotonic() - started > cfg.wall_timeout_s:
                proc.kill()
                proc.join(timeout=5)
                running.pop(key)
                write(salvage(route, key[1], cfg, out_dir, f"process timeout after {cfg.wall_timeout_s:.0f} s",
                              time.monotonic() - started))


@dataclass(frozen=True)
class Rescore:
    rows: list  # every row recomputed from its episode log, in results.jsonl's order
    missing: list  # (route_id, rep) of rows with no episode log (they failed before driving)
    differing: list  # (route_id, rep) whose recomputed row differs from results.jsonl
    identical: bool  # the recomputed file equals results.jsonl byte for byte

    def summary(self) -> str:
        lines = [f"rescored {len(self.rows)} rows from their episode logs"]
        if self.missing:
            lines.append(f"{len(self.missing)} rows have no log: " + ", ".join(f"{r}#{k}" for r, k in self.missing))
        if self.differing:
            lines.append(f"{len(self.differing)} rows differ: " + ", ".join(f"{r}#{k}" for r, k in self.differing))
        lines.append("identical to results.jsonl" if self.identical else "NOT identical to results.jsonl")
        return "\n".join(lines)


def rescore(out_dir: Path) -> Rescore:
    """Recompute every row of ``out_dir/results.jsonl`` from ``out_dir/episodes`` with the pure metrics."""
    out_dir = Path(out_dir)
    results = out_dir / "results.jsonl"
    if not results.exists():
        raise ValueError(f"{out_dir}: no results.jsonl")
    before = read_results(results)
    rows, missing, differing = [], [], []
    for old in before:
        log_file = episode_paths(out_dir, old["route_id"], old["rep"])[1]
        if not log_file.exists():
            missing.append((old["route_id"], old["rep"]))
            rows.append(old)
            continue
        log, meta, end = read_episode(log_file)
        new = row_of(log, meta, end)
        if json.dumps(new, sort_keys=True) != json.dumps(old, sort_keys=True):
            differing.append((old["route_id"], old["rep"]))
        rows.append(new)
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows)
    (out_dir / "rescored.jsonl").write_text(text)
    return Rescore(rows, missing, differing, text == results.read_text())
