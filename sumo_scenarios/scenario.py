"""Scenario files: TOML in, frozen dataclasses out, one clear error for bad input.

A scenario names a map (``town`` or ``net``), a seed, a duration, background
traffic, pedestrians, a weather preset and a list of events. Every problem is
raised as :class:`ScenarioError` naming the file, the field and what was expected.
See ``sumo_scenarios/library/`` for one example of each event kind.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from sumo_scenarios.weather import WEATHERS

VEHICLE_MIX_KEYS = ("car", "truck", "bus", "motorcycle", "bicycle")


class ScenarioError(ValueError):
    """A scenario file is malformed: names the file, the field and what was expected."""

    def __init__(self, source: str, field: str, expected: str, got: object = dataclasses.MISSING):
        self.source, self.field, self.expected = source, field, expected
        tail = "" if got is dataclasses.MISSING else f", got {got!r}"
        super().__init__(f"{source}: field '{field}': expected {expected}{tail}")


# ------------------------------------------------------------------ sections
@dataclass(frozen=True)
class EgoSpec:
    route: tuple[str, ...] = ()  # edge ids; empty: a seeded random route of at least min_route_m
    min_route_m: float = 250.0
    start_speed_mps: float = 0.0

    def check(self) -> dict[str, str]:
        return {"min_route_m": "a positive number"} if self.min_route_m <= 0 else (
            {"start_speed_mps": "a speed >= 0"} if self.start_speed_mps < 0 else {})


@dataclass(frozen=True)
class TrafficSpec:
    vehicles: int = 0  # background vehicles kept in the network
    density_per_km: float = 0.0  # alternative: vehicles per lane-km of driving lanes (used when > 0)
    mix: dict[str, float] = field(default_factory=lambda: {"car": 0.85, "truck": 0.05, "bus": 0.03,
                                                              "motorcycle": 0.03, "bicycle": 0.04})

    def check(self) -> dict[str, str]:
        bad = {}
        if self.vehicles < 0:
            bad["vehicles"] = "a count >= 0"
        if self.density_per_km < 0:
            bad["density_per_km"] = "a density >= 0"
        unknown = [k for k in self.mix if k not in VEHICLE_MIX_KEYS]
        if unknown:
            bad[f"mix.{unknown[0]}"] = f"one of {', '.join(VEHICLE_MIX_KEYS)}"
        elif any(v < 0 for v in self.mix.values()) or sum(self.mix.values()) <= 0:
            bad["mix"] = "shares >= 0 with a positive sum"
        return bad


@dataclass(frozen=True)
class PedestrianSpec:
    count: int = 0  # pedestrians walking between sidewalks, using the crossings
    jaywalkers: int = 0  # pedestrians crossing mid-block at random times during the run

    def check(self) -> dict[str, str]:
        return {k: "a count >= 0" for k in ("count", "jaywalkers") if getattr(self, k) < 0}


# ------------------------------------------------------------------ events
@dataclass(frozen=True)
class SuddenCrossing:
    """A pedestrian or cyclist steps out in front of the ego when it comes within ``trigger_distance_m``."""

    edge: str
    pos_m: float
    actor: str = "pedestrian"  # pedestrian | cyclist
    trigger_distance_m: float = 20.0
    speed_mps: float = 1.6
    kind: typing.ClassVar[str] = "sudden_crossing"

    def check(self) -> dict[str, str]:
        bad = _positive(self, "trigger_distance_m", "speed_mps")
        if self.actor not in ("pedestrian", "cyclist"):
            bad["actor"] = "'pedestrian' or 'cyclist'"
        return bad | _nonneg(self, "pos_m")


@dataclass(frozen=True)
class RedLightRunner:
    """A vehicle on ``edge`` runs its red light across the ego's path when the ego is near the junction."""

    edge: str  # the runner's approach edge, ending at a signalised junction
    trigger_distance_m: float = 40.0
    speed_mps: float = 12.0
    kind: typing.ClassVar[str] = "red_light_runner"

    def check(self) -> dict[str, str]:
        return _positive(self, "trigger_distance_m", "speed_mps")


@dataclass(frozen=True)
class LeaderBrake:
    """A leader placed ``gap_m`` ahead of the ego on its route brakes hard at ``trigger_time_s``."""

    gap_m: float = 25.0
    trigger_time_s: float = 10.0
    decel_mps2: float = 8.0
    kind: typing.ClassVar[str] = "leader_brake"

    def check(self) -> dict[str, str]:
        return _positive(self, "gap_m", "decel_mps2") | _nonneg(self, "trigger_time_s")


@dataclass(frozen=True)
class BlockedLane:
    """A broken-down vehicle stands on ``edge`` lane ``lane`` at ``pos_m`` for the whole run."""

    edge: str
    pos_m: float
    lane: int = 0
    kind: typing.ClassVar[str] = "blocked_lane"

    def check(self) -> dict[str, str]:
        return _nonneg(self, "pos_m", "lane")


@dataclass(frozen=True)
class CutIn:
    """A vehicle in the lane beside the ego, ahead of it, changes into the ego's lane."""

    edge: str  # a multi-lane edge on the ego's route
    pos_m: float = 10.0  # fires when the ego has driven this far along the edge
    ahead_m: float = 8.0  # where the cutting vehicle appears, ahead of the ego
    kind: typing.ClassVar[str] = "cut_in"

    def check(self) -> dict[str, str]:
        return _positive(self, "ahead_m") | _nonneg(self, "pos_m")


EVENT_KINDS = {c.kind: c for c in (SuddenCrossing, RedLightRunner, LeaderBrake, BlockedLane, CutIn)}
Event = SuddenCrossing | RedLightRunner | LeaderBrake | BlockedLane | CutIn


def _positive(obj, *names) -> dict[str, str]:
    return {n: "a positive number" for n in names if getattr(obj, n) <= 0}


def _nonneg(obj, *names) -> dict[str, str]:
    return {n: "a number >= 0" for n in names if getattr(obj, n) < 0}


@dataclass(frozen=True)
class Scenario:
    name: str
    town: str = ""  # a town name, or "" when net is given
    net: str = ""  # path to a .net.xml or .xodr (relative paths: to the scenario file)
    seed: int = 0
    duration_s: float = 60.0
    weather: str = "ClearNoon"
    ego: EgoSpec = EgoSpec()
    traffic: TrafficSpec = TrafficSpec()
    pedestrians: PedestrianSpec = PedestrianSpec()
    events: tuple[Event, ...] = ()
    source: str = "<scenario>"  # where it was loaded from, for error messages

    @property
    def map_ref(self) -> str:
        return self.net or self.town

    def replace(self, **kw) -> "Scenario":
        return dataclasses.replace(self, **kw)


# ------------------------------------------------------------------ loading
def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if origin is tuple:
        return "a list of strings"
    if origin is dict:
        return "a table of numbers"
    return getattr(tp, "__name__", str(tp))


def _convert(value, tp, source: str, where: str):
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ScenarioError(source, where, "a finite number", value)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, where, "an integer", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(source, where, "a string", value)
        return value
    if origin is tuple:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ScenarioError(source, where, "a list of strings", value)
        return tuple(value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(source, where, "a table of numbers", value)
        return {str(k): _convert(v, float, source, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(f"unsupported field type {tp}")  # a bug in this module, not in the file


def _build(cls, table, source: str, where: str):
    if not isinstance(table, dict):
        raise ScenarioError(source, where, f"a table of {cls.__name__} fields", table)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in table:
        if key not in fields:
            key = key or '""'
            raise ScenarioError(source, f"{where}.{key}" if where else key,
                                f"one of the keys {', '.join(sorted(fields))} (unknown key)")
    kwargs = {}
    for name, f in fields.items():
        path = f"{where}.{name}" if where else name
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ScenarioError(source, path, f"{_type_name(hints[name])} (required)")
            continue
        kwargs[name] = _convert(table[name], hints[name], source, path)
    obj = cls(**kwargs)
    for name, expected in obj.check().items():
        raise ScenarioError(source, f"{where}.{name}" if where else name, expected,
                            _dig(obj, name))
    return obj


def _dig(obj, dotted: str):
    for part in dotted.split("."):
        obj = obj.get(part) if isinstance(obj, dict) else getattr(obj, part, None)
    return obj


def _event(table, source: str, where: str) -> Event:
    if not isinstance(table, dict):
        raise ScenarioError(source, where, "a table with a 'kind'", table)
    kind = table.get("kind")
    if not isinstance(kind, str) or kind not in EVENT_KINDS:
        raise ScenarioError(source, f"{where}.kind", f"one of {', '.join(EVENT_KINDS)}", kind)
    return _build(EVENT_KINDS[kind], {k: v for k, v in table.items() if k != "kind"}, source, where)


TOP_KEYS = ("name", "town", "net", "seed", "duration_s", "weather", "ego", "traffic", "pedestrians", "events")


def parse_scenario(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a decoded TOML table (no map lookups: see :func:`check_against_net`)."""
    from towns import TOWN_NAMES

    for key in data:
        if key not in TOP_KEYS:
            raise ScenarioError(source, key or '""', f"one of the keys {', '.join(TOP_KEYS)} (unknown key)")
    scalars = {}
    for key, tp in (("name", str), ("town", str), ("net", str), ("seed", int), ("duration_s", float),
                    ("weather", str)):
        if key in data:
            scalars[key] = _convert(data[key], tp, source, key)
    if not scalars.get("town") and not scalars.get("net"):
        raise ScenarioError(source, "town", f"a town ({', '.join(TOWN_NAMES)}) or a 'net' path (required)")
    if scalars.get("town") and scalars.get("net"):
        raise ScenarioError(source, "net", "either 'town' or 'net', not both", scalars["net"])
    if scalars.get("town") and scalars["town"] not in TOWN_NAMES:
        raise ScenarioError(source, "town", f"one of {', '.join(TOWN_NAMES)}", scalars["town"])
    if "net" in scalars and not scalars["net"].endswith((".net.xml", ".xodr")):
        raise ScenarioError(source, "net", "a path ending in .net.xml or .xodr", scalars["net"])
    if "duration_s" in scalars and not scalars["duration_s"] > 0:
        raise ScenarioError(source, "duration_s", "a positive duration in seconds", scalars["duration_s"])
    if "seed" in scalars and not 0 <= scalars["seed"] < 2**31:
        raise ScenarioError(source, "seed", "an integer in [0, 2**31)", scalars["seed"])
    if "weather" in scalars and scalars["weather"] not in WEATHERS:
        raise ScenarioError(source, "weather", f"one of {', '.join(WEATHERS)}", scalars["weather"])
    events = data.get("events", [])
    if not isinstance(events, list):
        raise ScenarioError(source, "events", "an array of tables ([[events]])", events)
    return Scenario(
        name=scalars.pop("name", Path(source).stem if source.endswith(".toml") else "scenario"),
        ego=_build(EgoSpec, data.get("ego", {}), source, "ego"),
        traffic=_build(TrafficSpec, data.get("traffic", {}), source, "traffic"),
        pedestrians=_build(PedestrianSpec, data.get("pedestrians", {}), source, "pedestrians"),
        events=tuple(_event(e, source, f"events[{i}]") for i, e in enumerate(events)),
        source=source, **scalars)


def check_against_net(sc: Scenario, edges: dict) -> None:
    """Raise if the scenario names what the network does not have.

    ``edges`` maps edge id -> :class:`towns.netfile.EdgeInfo`.
    """
    for i, e in enumerate(sc.ego.route):
        if e not in edges:
            raise ScenarioError(sc.source, f"ego.route[{i}]", "an edge id of the network", e)
    for i, ev in enumerate(sc.events):
        edge = getattr(ev, "edge", None)
        if edge is None:
            continue
        where = f"events[{i}]"
        if edge not in edges:
            raise ScenarioError(sc.source, f"{where}.edge", "an edge id of the network", edge)
        info = edges[edge]
        pos = getattr(ev, "pos_m", None)
        if isinstance(ev, (SuddenCrossing, BlockedLane, CutIn)) and pos > info.length_m:
            raise ScenarioError(sc.source, f"{where}.pos_m", f"a position on {edge} (0 to {info.length_m:.1f} m)", pos)
        if isinstance(ev, BlockedLane) and ev.lane not in info.driving_lane_indices:
            raise ScenarioError(sc.source, f"{where}.lane",
                                f"a driving lane of {edge}: one of {list(info.driving_lane_indices)}", ev.lane)
        if isinstance(ev, RedLightRunner) and not info.ends_at_signal:
            raise ScenarioError(sc.source, f"{where}.edge", "an edge that ends at a traffic light", edge)
        if isinstance(ev, CutIn):
            if len(info.driving_lane_indices) < 2:
                raise ScenarioError(sc.source, f"{where}.edge", "an edge with at least two driving lanes", edge)
            if sc.ego.route and edge not in sc.ego.route:
                raise ScenarioError(sc.source, f"{where}.edge", "an edge of ego.route", edge)


def load_scenario(path: str | Path, check_net: bool = True) -> Scenario:
    """Read, validate and (by default) check a scenario against its network, building the town if needed."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(source, "<file>", "a readable TOML file", str(exc)) from None
    sc = loads_scenario(text, source)
    if sc.net and not Path(sc.net).is_absolute():
        sc = sc.replace(net=str((path.parent / sc.net).resolve()))
    if check_net:
        from towns import BuildError, resolve_net
        from towns.netfile import edge_infos, first_gap

        try:
            files = resolve_net(sc.map_ref)
            infos = {e.id: e for e in edge_infos(files.net)}
        except (BuildError, Exception) as exc:  # a file sumolib cannot read is as bad as a missing one
            raise ScenarioError(source, "net" if sc.net else "town", "a network that loads",
                                f"{type(exc).__name__}: {exc}") from None
        check_against_net(sc, infos)
        gap = first_gap(files.net, sc.ego.route) if sc.ego.route else None
        if gap is not None:
            raise ScenarioError(source, f"ego.route[{gap + 1}]",
                                f"an edge a car can reach from {sc.ego.route[gap]!r}", sc.ego.route[gap + 1])
    return sc


def loads_scenario(text: str, source: str = "<scenario>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<syntax>", "valid TOML", str(exc)) from None
    return parse_scenario(data, source)
