"""The episode log: everything a run leaves behind for the metrics, as plain JSON-able data.

The runner appends one :class:`StepRecord` per 0.1 s step; metrics (``langauto/metrics.py``) are
pure functions of the finished :class:`EpisodeLog`, so they can be tested on hand-made logs.

On disk a log is JSONL (gzip-compressed once finished): a ``header`` line (the route's scored
waypoints, edges, junctions, stop lines, instruction timeline, and the result row's fields that
are not scores), one line per step, and an ``end`` line (termination, what went wrong, timing).
It is written as the route runs, so a route whose process dies still leaves what it did.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class StepRecord:
    step: int
    x_m: float  # ego box centre, world frame
    y_m: float
    speed_mps: float
    edge_id: str  # '' off the drivable area, ':...' in a junction
    on_road: bool
    collisions: tuple[dict, ...] = ()  # contacts begun here: {"kind": vehicle|pedestrian|cyclist|static, "id", ...}
    red_lights: tuple[str, ...] = ()  # tls ids whose red stop line was crossed here
    instruction_id: int = -1
    misleading_index: int = -1  # the misleading window open at this step (its nav index), -1 none
    lateral_m: float = 0.0  # signed offset from the route centreline (+ left)
    yaw_rad: float = 0.0
    sent: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (steer, throttle, brake) as the agent answered
    applied: tuple[float, float, float] = (0.0, 0.0, 0.0)  # as the harness applied it (clamped)
    instruction: str = ""  # the text shown before this step's control
    notice: str = ""
    nav_index: int = -1  # the navigation instruction in force (index into EpisodeLog.timeline)
    time_s: float = 0.0  # simulated time after this step (step x dt_s)
    notes: dict = field(default_factory=dict)  # the driver's own numbers of this step (its last_notes), if any
    notice_id: int = -1  # the notice shown before this step's control (langauto.language.NOTICES), -1 none
    events: tuple[dict, ...] = ()  # scenario events that fired in this step: {"kind", "actor"}


@dataclass
class EpisodeLog:
    route_id: str
    town: str
    tier: str
    rep: int
    seed: int
    dt_s: float
    waypoints: list[tuple[float, float]]  # the route from start to end at 1 m, world frame
    route_edges: list[str]
    junction_nodes: list[str] = field(default_factory=list)  # nodes the route crosses (':node_...' internal edges)
    stop_lines: list[int] = field(default_factory=list)  # waypoint indices of stop lines on the route
    steps: list[StepRecord] = field(default_factory=list)
    termination: str = ""  # '' while running; completed | timeout | route_deviation | agent_blocked | crash | agent_*
    crash: str = ""  # what went wrong, for a failure
    timeline: list[dict] = field(default_factory=list)  # navigation instructions: id, family, start_s_m, end_s_m
    waypoint_s_m: list[float] = field(default_factory=list)  # the waypoints' positions along the centreline

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeLog":
        steps = [step_from_dict(s) for s in d.get("steps", [])]
        return cls(**{**d, "steps": steps, "waypoints": [tuple(w) for w in d["waypoints"]]})


def step_from_dict(s: dict) -> StepRecord:
    return StepRecord(**{**s, "collisions": tuple(dict(c) for c in s.get("collisions", ())),
                         "red_lights": tuple(s.get("red_lights", ())),
                         "events": tuple(dict(e) for e in s.get("events", ())),
                         "sent": tuple(s.get("sent", (0.0, 0.0, 0.0))),
                         "applied": tuple(s.get("applied", (0.0, 0.0, 0.0)))})


_HEADER_FIELDS = [f.name for f in dataclasses.fields(EpisodeLog) if f.name not in ("steps", "termination", "crash")]


class EpisodeWriter:
    """Writes a log as it grows: header first, a line per step (flushed), the end line last."""

    def __init__(self, path: Path, log: EpisodeLog, meta: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.f = self.path.open("w")
        header = {k: getattr(log, k) for k in _HEADER_FIELDS}
        self._line({"header": header, "meta": meta})

    def step(self, rec: StepRecord) -> None:
        d = dataclasses.asdict(rec)
        for key, none in (("notes", {}), ("events", []), ("notice_id", -1)):  # most steps have none
            if d[key] == none:
                del d[key]
        self._line(d)

    def end(self, termination: str, crash: str, extra: dict) -> None:
        self._line({"end": {"termination": termination, "crash": crash, **extra}})
        self.close()

    def close(self) -> None:
        if not self.f.closed:
            self.f.close()

    def _line(self, d: dict) -> None:
        self.f.write(json.dumps(d) + "\n")
        self.f.flush()


def finish_partial(path: Path, termination: str, crash: str, extra: dict) -> None:
    """End a log whose writer died (its process was killed): drop a torn last line, add the end."""
    text = Path(path).read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    with Path(path).open("w") as f:
        f.writelines(lines)
        f.write(json.dumps({"end": {"termination": termination, "crash": crash, **extra}}) + "\n")


def compress(path: Path, dest: Path) -> Path:
    """Gzip a finished log (deterministically: no name or time in the gzip header)."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_suffix(".tmp")
    with Path(path).open("rb") as src, tmp.open("wb") as raw:
        with gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
            gz.write(src.read())
    tmp.replace(dest)
    return dest


def _checked(d, cls, where: str) -> dict:
    """``d`` if it is an object whose scalar fields of dataclass ``cls`` have their declared types (finite
    numbers, ints, strings, true/false); a ValueError naming ``where`` and the field otherwise."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
    unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ValueError(f"{where}: unknown field {unknown[0]!r}")
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        v, ok = d[f.name], True
        if f.type == "float":
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        elif f.type == "int":
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif f.type in ("str", "bool"):
            ok = isinstance(v, str if f.type == "str" else bool)
        elif f.type.startswith(("tuple", "list")):
            ok = isinstance(v, list)
        elif f.type == "dict":
            ok = isinstance(v, dict) and all(isinstance(x, (int, float)) and not isinstance(x, bool) and
                                             math.isfinite(x) for x in v.values())
        if not ok:
            raise ValueError(f"{where}: field {f.name!r}: expected {f.type}, got {v!r:.40}")
    return d


def read_episode(path: Path) -> tuple[EpisodeLog, dict, dict]:
    """(log, meta, end) from a log file (plain or .gz). A log with no end line reads as not finished.
    A file that is not one (torn, wrong fields, wrong types) raises a ValueError naming it and the line."""
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as f:
            lines = [json.loads(x) for x in f if x.strip()]
        if not lines or not isinstance(lines[0], dict) or "header" not in lines[0]:
            raise ValueError("no header line")
        header = _checked(lines[0]["header"], EpisodeLog, "line 1: header")
        meta = lines[0].get("meta", {})
        if not isinstance(meta, dict) or header.get("dt_s", 0) <= 0:
            raise ValueError("line 1: expected a 'meta' object and a 'dt_s' > 0 in the header")
        for k, x in enumerate(lines[1:], 2):
            if not isinstance(x, dict) or ("end" in x and not isinstance(x["end"], dict)):
                raise ValueError(f"line {k}: expected a step object or an end object")
        end = lines[-1].get("end", {}) if len(lines) > 1 else {}
        steps = [step_from_dict(_checked(x, StepRecord, f"line {k}")) for k, x in enumerate(lines[1:], 2)
                 if "end" not in x]
        log = EpisodeLog(**{**header, "waypoints": [tuple(w) for w in header["waypoints"]]}, steps=steps,
                         termination=str(end.get("termination", "")), crash=str(end.get("crash", "")))
    except FileNotFoundError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError, EOFError, OSError, UnicodeDecodeError) as exc:
        what = f"missing field {exc}" if isinstance(exc, KeyError) else (
            str(exc) if type(exc) is ValueError else f"{type(exc).__name__}: {exc}")
        raise ValueError(f"{path}: not an episode log ({what})") from exc
    return log, meta, end
