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
import os
import secrets
import sys
import tempfile
import time
import traceback
import zlib
from dataclasses import dataclass
from pathlib import Path

from langauto.agents import IN_PROCESS, RouteInfo
from langauto.agents.process import start_agent
from langauto.episode import EpisodeLog, EpisodeWriter, compress, finish_partial, read_episode
from langauto.instructions import InstructionConfig
from langauto.metrics import RunningScore, evaluate, timeout_s
from langauto.pool import Task, run_pool
from langauto.report import sandbox_of
from langauto.rollout import Course, Rollout, Tick, scenario_course, start_course
from langauto.routes import Route
from sumo_scenarios.scenario import EgoSpec, PedestrianSpec, Scenario, TrafficSpec
from sumo_scenarios.sim import World

LMDRIVE_VEHICLES = {"Town01": 120, "Town02": 100, "Town03": 120, "Town04": 200, "Town05": 120, "Town06": 150,
                    "Town07": 110, "Town10": 120}
TIMING_FIELDS = ("wall_s", "steps_per_s")
# settings that do not change a score: a folder may be resumed with other values (the sandbox too: each
# row says what held its agent, config.json's "sandboxes" lists them; `langauto run --sandbox bwrap`
# refuses a folder with rows made without it)
UNSCORED = ("reps", "record_dir", "wall_timeout_s", "episode_logs", "agent_step_timeout_s",
            "agent_first_step_timeout_s", "video_dir", "sandbox")
# fields added since runs were first recorded whose value in those runs was not today's default
BEFORE_FIELDS = {"scenarios": False}  # no route had events then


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
    route_seed: int | str | None = None  # routes generated with this seed instead of the committed files;
    #   "random": a seed drawn by `langauto run` that no route process or agent is given (config.json's
    #   route_seed_drawn holds it once the run has ended)
    video_dir: str = ""  # write one MP4 per route and repetition here (langauto/video.py)
    sandbox: str = "none"  # bwrap: every agent behind the process boundary runs in bubblewrap (langauto.agents.sandbox)
    scenarios: bool = True  # the routes' scenario events (langauto.route_events) fire; False: traffic and walkers only

    def __post_init__(self):
        if self.reps < 1 or self.traffic_scale < 0 or self.pedestrians < 0:
            raise ValueError("RunConfig: reps >= 1, traffic_scale >= 0 and pedestrians >= 0")
        if not (self.agent_step_timeout_s > 0 and self.agent_first_step_timeout_s > 0 and self.wall_timeout_s > 0):
            raise ValueError("RunConfig: timeouts must be positive")
        if self.sandbox not in ("bwrap", "none"):
            raise ValueError(f"RunConfig: sandbox: bwrap or none (langauto run resolves auto), got {self.sandbox!r}")
        if isinstance(self.route_seed, str) and self.route_seed != "random":
            raise ValueError(f"RunConfig: route_seed: an integer, 'random' or none, got {self.route_seed!r}")

    def to_dict(self) -> dict:
        """Plain data (config.json, a pool task's arguments); ``from_dict`` gives the same config back."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RunConfig":
        return cls(**{**d, "instructions": InstructionConfig(**d["instructions"])})


def route_seed(base: int, route_id: str, rep: int) -> int:
    return zlib.crc32(f"{base}:{route_id}:{rep}".encode()) % (2**31)


def scenario_for(route: Route, rep: int, cfg: RunConfig) -> Scenario:
    seed = route_seed(cfg.seed, route.id, rep)
    vehicles = int(round(LMDRIVE_VEHICLES.get(route.town, 100) * cfg.traffic_scale))
    return Scenario(name=route.id, town=route.town, seed=seed, duration_s=timeout_s(route.length_m) + 1.0,
                    weather=route.weather, ego=EgoSpec(route=route.edges), traffic=TrafficSpec(vehicles=vehicles),
                    pedestrians=PedestrianSpec(count=cfg.pedestrians), events=route.events if cfg.scenarios else (),
                    source=f"route {route.id}")


def row_meta(route: Route, rep: int, cfg: RunConfig, access: str, isolation: str,
             provenance: dict | None = None, sandbox: str = "none") -> dict:
    """The result row's fields that are not scores (written into the episode log's header): with the
    harness's commit and what the agent says made it (``provenance``: a checkpoint's hash, its recipe)."""
    from langauto.provenance import code_commit

    return {"route_id": route.id, "town": route.town, "tier": route.tier, "rep": rep,
            "seed": route_seed(cfg.seed, route.id, rep), "agent": cfg.agent, "access": access,
            "isolation": isolation, "sandbox": sandbox, "weather": route.weather, "route_length_m": round(route.length_m, 1),
            "route_seed": cfg.route_seed, "commit": code_commit(), "agent_provenance": dict(provenance or {}),
            "scenarios": "on" if cfg.scenarios else "off"}


def row_of(log: EpisodeLog, meta: dict, end: dict) -> dict:
    """A result row from an episode log alone: what ``langauto rescore`` recomputes."""
    return {**meta, **evaluate(log).as_dict(), **{k: end[k] for k in (*TIMING_FIELDS, "traceback") if k in end}}


def finish_log(writer: EpisodeWriter, log: EpisodeLog, log_path: Path, wall_s: float, trace: str = ""
               ) -> tuple[dict, EpisodeLog]:
    """Write the end line and read the log back: the row comes from the log as written (rescore gives the same)."""
    end = {"wall_s": round(wall_s, 2), "steps_per_s": round(len(log.steps) / max(wall_s, 1e-6), 1)}
    if trace:
        end["traceback"] = trace
    writer.end(log.termination, log.crash, end)
    log, meta, end = read_episode(log_path)
    return row_of(log, meta, end), log


class VideoHook:
    """``langauto run --video``: each step's sensor frame, its log line and the running scores, one MP4.
    A drawing failure stops the video, never the route."""

    def __init__(self, path: Path, course: Course, rig: str, title: str):
        from langauto.video import RouteVideo

        self.video, self.rig, self.title = RouteVideo(path), rig, title
        self.score = RunningScore(course.log, course.framed.waypoints)

    def __call__(self, t: Tick) -> None:
        if self.video is None:
            return
        from langauto.video import Hud
        from sumo_scenarios.sensors.rig import PRESETS

        rec = t.record
        try:
            new = self.score.update(t.passed, t.end == "completed")
            hud = Hud(rec.time_s, rec.speed_mps, *rec.applied, rec.instruction, rec.notice, rec.misleading_index >= 0,
                      self.score.rc, self.score.is_, self.score.ds, tuple(i.kind for i in new), self.title)
            self.video.add(self.video.compose_sensors(t.frame, hud, t.driver_waypoints, PRESETS[self.rig]))
        except Exception as exc:  # a video is never worth a route's score: stop drawing, drive on
            print(f"warning: {self.video.path}: video stopped at step {rec.step}: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            self.close()

    def close(self) -> None:
        if self.video is not None:
            self.video.close()
            self.video = None


class RecorderHook:
    """``langauto run --record``: each step's state, sensor frame and control into a rerun file."""

    def __init__(self, path: Path, name: str):
        from sumo_scenarios.sensors.record import Recorder

        self.recorder = Recorder(path, name=name)

    def __call__(self, t: Tick) -> None:
        self.recorder.log(t.state, t.frame, t.control)

    def close(self) -> None:
        self.recorder.close()


def scenario_of_file(route: Route, rep: int, scenarios: bool = True) -> Scenario:
    """A scenario-file route's Scenario for repetition ``rep``: the file as written for rep 0, another
    seed (traffic, walkers, jaywalkers) for each later one; without its events where ``scenarios`` is off."""
    from sumo_scenarios.scenario import load_scenario

    sc = load_scenario(route.scenario)
    sc = sc if scenarios else dataclasses.replace(sc, events=())
    return sc if rep == 0 else dataclasses.replace(sc, seed=route_seed(sc.seed, route.id, rep))


def open_sensors(world: World, sc: Scenario, rig: str):
    from sumo_scenarios.sensors.render import Sensors
    from sumo_scenarios.sensors.rig import PRESETS

    return Sensors(world.files, PRESETS[rig], sc.weather, sc.seed)


def run_route(route: Route, rep: int, cfg: RunConfig, log_path: Path | None = None) -> tuple[dict, EpisodeLog]:
    """Drive one route once through the rollout. Returns (result row, episode log).

    The log is written to ``log_path`` as the route runs (plain JSONL; a temporary file if none is
    given). The agent runs behind the process boundary unless it is one of ours (expert, baseline).
    """
    sc = scenario_of_file(route, rep, cfg.scenarios) if route.scenario else scenario_for(route, rep, cfg)
    t0 = time.perf_counter()
    tmp = None
    if log_path is None:
        tmp = tempfile.TemporaryDirectory(prefix="langauto-episode-")
        log_path = Path(tmp.name) / "episode.jsonl"
    agent = start_agent(cfg.agent, cfg.agent_options, cfg.agent_step_timeout_s, cfg.agent_first_step_timeout_s,
                        cfg.sandbox)
    writer = None
    try:
        placed = {} if route.scenario else {"route": route.edges, "start_s_m": route.start_s_m}
        with World(sc, **placed) as world:
            st = world.start()
            if route.scenario:  # the file's own ego route, from where the ego stands, scored as any route
                course = scenario_course(world, cfg.instructions, route_timeout=True)
                route = dataclasses.replace(course.route, scenario=route.scenario)
            else:
                course = start_course(world, route, rep, sc.seed, cfg.instructions)
            meta = row_meta(route, rep, cfg, agent.access, agent.isolation, agent.provenance, agent.sandbox)
            writer = EpisodeWriter(log_path, course.log, meta)
            hooks = [lambda t: writer.step(t.record)]
            sensors = None
            if agent.needs_sensors or cfg.record_dir or cfg.render_sensors or cfg.video_dir:
                sensors = open_sensors(world, sc, cfg.rig)
            if cfg.record_dir:
                hooks.append(RecorderHook(Path(cfg.record_dir) / f"{route.id}_rep{rep}.rrd", route.id))
            if cfg.video_dir:
                hooks.append(VideoHook(Path(cfg.video_dir) / f"{route.id}_rep{rep}.mp4", course, cfg.rig,
                                       f"{route.id} rep {rep}  {agent.name}"))
            # what is read: a sensors agent reads RGB and LiDAR; labels for the other levels, videos, recordings
            labels = agent.access != "sensors" or bool(cfg.record_dir or cfg.video_dir or cfg.render_sensors)
            ro = Rollout(world, st, course, sensors=sensors, hooks=hooks, labels=labels)
            trace = ro.run(agent, RouteInfo.for_level(agent.access, route.town, route.weather, secrets.token_hex(8),
                                                      course.framed.plan))
        return finish_log(writer, course.log, log_path, time.perf_counter() - t0, trace)
    finally:
        agent.close()
        if writer is not None:
            writer.close()
        if tmp is not None:
            tmp.cleanup()


def failure_row(route: Route, rep: int, cfg: RunConfig, why: str, wall_s: float = 0.0) -> dict:
    """The row of a route that failed before it drove (nothing to keep): RC 0."""
    meta = row_meta(route, rep, cfg, "unknown", "in-process" if cfg.agent in IN_PROCESS else "process",
                    sandbox=cfg.sandbox)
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
    cfg = RunConfig.from_dict(cfg_d)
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
                  backend: str = "local", address: str | None = None, drawn_seed: int | None = None) -> list[dict]:
    """Run every (route, repetition) not already in ``out_dir/results.jsonl``; returns all rows, sorted.
    ``drawn_seed``: with ``route_seed="random"``, the seed the routes were made with, written to
    config.json (``route_seed_drawn``) only once every route has its row."""
    if (cfg.route_seed == "random") != (drawn_seed is not None):
        raise ValueError("run_benchmark: drawn_seed goes with route_seed='random', and only with it")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / "results.jsonl"
    config = out_dir / "config.json"
    scored = {k: v for k, v in cfg.to_dict().items() if k not in UNSCORED}
    if config.exists() and results.exists():
        from langauto.dataset import read_json

        before = read_json(config).get("run")
        if not isinstance(before, dict):
            raise ValueError(f"{config}: expected an object with a 'run' object (a run's config.json)")
        # a field added since the folder's run began counts as its default there
        before = {k: v for k, v in {**RunConfig().to_dict(), **BEFORE_FIELDS, **before}.items() if k not in UNSCORED}
        if before != scored:
            changed = sorted(k for k in set(before) | set(scored) if before.get(k) != scored.get(k))
            raise ValueError(f"{out_dir} holds results of another configuration (differs in {', '.join(changed)}): "
                             "use a new --out folder")
    tasks = pending_runs(routes, cfg.reps, out_dir)
    config.write_text(json.dumps({"run": cfg.to_dict(), "routes": [r.id for r in routes]}, indent=1))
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

    cfg_d = cfg.to_dict()
    run_pool([Task((route.id, rep), route_task, (route.as_dict(), rep, cfg_d, str(out_dir))) for route, rep in tasks],
             workers, cfg.wall_timeout_s, lambda _task, row: write(row),
             lambda task, why, wall_s: salvage(Route.from_dict(task.args[0]), task.args[1], cfg, out_dir, why, wall_s),
             backend, address)
    if bar is not None:
        bar.close()
    rows = sorted(read_results(results), key=lambda r: (r["route_id"], r["rep"]))
    tmp = results.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    tmp.replace(results)  # the final file is in route order, whatever order routes finished in
    made_by = sorted({json.dumps({"commit": r.get("commit", "unknown"), "agent": r.get("agent_provenance", {})},
                                 sort_keys=True) for r in rows})
    ended = {"route_seed_drawn": drawn_seed} if drawn_seed is not None and not pending_runs(routes, cfg.reps, out_dir) else {}
    config.write_text(json.dumps({"run": cfg.to_dict(), "routes": [r.id for r in routes],
                                  "provenance": [json.loads(m) for m in made_by],
                                  "sandboxes": sorted({sandbox_of(r) for r in rows}), **ended}, indent=1))
    return rows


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
