"""Scenario files: TOML in, frozen dataclasses out, one clear error for bad input.

A scenario names a map (``town`` or ``net``), a seed, a duration, background
traffic, pedestrians, a weather preset and a list of events. Every problem is
raised as :class:`ScenarioError` naming the file, the field and what was expected.
See ``sumo_scenarios/library/`` for one example of each event kind.
"""

from __future__ import annotations

import dataclasses
import math
import re
import reprlib
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from sumo_scenarios.weather import WEATHERS

VEHICLE_MIX_KEYS = ("car", "truck", "bus", "motorcycle", "bicycle")
MAX_FILE_BYTES = 1 << 20  # a scenario file is a few hundred bytes; more than 1 MiB is not one
MAX_NESTING = 32  # arrays / inline tables inside each other (tomllib recurses per level)
EGO_MAX_SPEED_MPS = 35.0  # sumo_scenarios.ego.EgoParams.max_speed_mps
EXPERT_SPEED_MPS = 6.5  # the expert's cruising speed: events it cannot reach in time get a warning
VEHICLE_SPACING_M = 15.0  # at most one background vehicle per 15 m of driving lane (half a jam)
PEDESTRIAN_SPACING_M = 5.0  # at most one pedestrian per 5 m of sidewalk
MAX_DENSITY_PER_KM = 1000.0 / VEHICLE_SPACING_M

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother, _REPR.maxlist, _REPR.maxdict = 2, 80, 80, 6, 6


@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of allowed values, written as in the README: [0, 35], (0, 3600]."""

    lo: float
    hi: float
    lo_open: bool = False
    integer: bool = False

    def __contains__(self, v) -> bool:
        return (v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi

    def text(self, unit: str = "") -> str:
        fmt = lambda x: f"{x:g}" if not float(x).is_integer() else f"{int(x)}"  # noqa: E731
        kind = "an integer" if self.integer else "a number"
        return f"{kind} in {'(' if self.lo_open else '['}{fmt(self.lo)}, {fmt(self.hi)}]" + (f" {unit}" if unit else "")


# Every numeric field's range before any network is known (the README's table is this one); the network
# narrows some of them further (capacity, lengths), see check_network.
LIMITS: dict[str, tuple[Range, str]] = {
    "seed": (Range(0, 2**31 - 1, integer=True), ""),
    "duration_s": (Range(0, 3600, lo_open=True), "s"),
    "ego.min_route_m": (Range(0, 20000, lo_open=True), "m"),
    "ego.start_speed_mps": (Range(0, EGO_MAX_SPEED_MPS), "m/s"),
    "traffic.vehicles": (Range(0, 2000, integer=True), ""),
    "traffic.density_per_km": (Range(0, round(MAX_DENSITY_PER_KM, 1)), "per lane-km"),
    "pedestrians.count": (Range(0, 2000, integer=True), ""),
    "pedestrians.jaywalkers": (Range(0, 200, integer=True), ""),
    "sudden_crossing.pos_m": (Range(0, 20000), "m"),
    "sudden_crossing.trigger_distance_m": (Range(0, 100, lo_open=True), "m"),
    "sudden_crossing.speed_mps": (Range(0, 12, lo_open=True), "m/s"),
    "red_light_runner.trigger_distance_m": (Range(0, 200, lo_open=True), "m"),
    "red_light_runner.speed_mps": (Range(0, 25, lo_open=True), "m/s"),
    "leader_brake.gap_m": (Range(0, 200, lo_open=True), "m"),
    "leader_brake.trigger_time_s": (Range(0, 3600), "s"),
    "leader_brake.decel_mps2": (Range(0, 9, lo_open=True), "m/s^2"),
    "blocked_lane.pos_m": (Range(0, 20000), "m"),
    "blocked_lane.lane": (Range(-1, 15, integer=True), ""),
    "cut_in.pos_m": (Range(0, 20000), "m"),
    "cut_in.ahead_m": (Range(0, 50, lo_open=True), "m"),
}
PEDESTRIAN_MAX_SPEED_MPS = 6.0  # a running pedestrian; cyclists may go up to the range's 12 m/s


def _short(value: object) -> str:
    try:
        return _REPR.repr(value)
    except RecursionError:  # pragma: no cover - reprlib bounds the depth
        return f"<{type(value).__name__}>"


class ScenarioError(ValueError):
    """A scenario file is malformed: names the file, the field and what was expected."""

    def __init__(self, source: str, field: str, expected: str, got: object = dataclasses.MISSING):
        self.source, self.field, self.expected = source, field, expected
        tail = "" if got is dataclasses.MISSING else f", got {_short(got)}"
        super().__init__(f"{source}: field '{field}': expected {expected}{tail}")


def _in_range(obj, section: str, *names) -> dict[str, str]:
    """{field: expectation} for each of ``names`` outside its LIMITS range."""
    bad = {}
    for n in names:
        rng, unit = LIMITS[f"{section}.{n}"]
        if getattr(obj, n) not in rng:
            bad[n] = rng.text(unit)
    return bad


# ------------------------------------------------------------------ sections
@dataclass(frozen=True)
class EgoSpec:
    route: tuple[str, ...] = ()  # edge ids; empty: a seeded random route of at least min_route_m
    min_route_m: float = 250.0
    start_speed_mps: float = 0.0

    def check(self) -> dict[str, str]:
        return _in_range(self, "ego", "min_route_m", "start_speed_mps")


@dataclass(frozen=True)
class TrafficSpec:
    vehicles: int = 0  # background vehicles kept in the network
    density_per_km: float = 0.0  # alternative: vehicles per lane-km of driving lanes (used when > 0)
    mix: dict[str, float] = field(default_factory=lambda: {"car": 0.85, "truck": 0.05, "bus": 0.03,
                                                              "motorcycle": 0.03, "bicycle": 0.04})

    def check(self) -> dict[str, str]:
        bad = _in_range(self, "traffic", "vehicles", "density_per_km")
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
        return _in_range(self, "pedestrians", "count", "jaywalkers")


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
        if self.actor not in ("pedestrian", "cyclist"):
            return {"actor": "'pedestrian' or 'cyclist'"}
        bad = _in_range(self, self.kind, "pos_m", "trigger_distance_m", "speed_mps")
        if "speed_mps" not in bad and self.actor == "pedestrian" and self.speed_mps > PEDESTRIAN_MAX_SPEED_MPS:
            bad["speed_mps"] = f"a pedestrian's speed in (0, {PEDESTRIAN_MAX_SPEED_MPS:g}] m/s"
        return bad


@dataclass(frozen=True)
class RedLightRunner:
    """A vehicle on ``edge`` runs its red light across the ego's path when the ego is near the junction."""

    edge: str  # the runner's approach edge, ending at a signalised junction
    trigger_distance_m: float = 40.0
    speed_mps: float = 12.0
    kind: typing.ClassVar[str] = "red_light_runner"

    def check(self) -> dict[str, str]:
        return _in_range(self, self.kind, "trigger_distance_m", "speed_mps")


@dataclass(frozen=True)
class LeaderBrake:
    """A leader placed ``gap_m`` ahead of the ego on its route brakes hard at ``trigger_time_s``."""

    gap_m: float = 25.0
    trigger_time_s: float = 10.0
    decel_mps2: float = 8.0
    kind: typing.ClassVar[str] = "leader_brake"

    def check(self) -> dict[str, str]:
        return _in_range(self, self.kind, "gap_m", "trigger_time_s", "decel_mps2")


@dataclass(frozen=True)
class BlockedLane:
    """A broken-down vehicle stands on ``edge`` lane ``lane`` at ``pos_m`` for the whole run.

    ``lane`` is a SUMO lane index (0 = rightmost, which may be a sidewalk) of a driving lane;
    -1 (the default) is the rightmost driving lane, resolved against the network on loading.
    """

    edge: str
    pos_m: float
    lane: int = -1
    kind: typing.ClassVar[str] = "blocked_lane"

    def check(self) -> dict[str, str]:
        return _in_range(self, self.kind, "pos_m", "lane")


@dataclass(frozen=True)
class CutIn:
    """A vehicle in the lane beside the ego, ahead of it, changes into the ego's lane."""

    edge: str  # a multi-lane edge on the ego's route
    pos_m: float = 10.0  # fires when the ego has driven this far along the edge
    ahead_m: float = 8.0  # where the cutting vehicle appears, ahead of the ego
    kind: typing.ClassVar[str] = "cut_in"

    def check(self) -> dict[str, str]:
        return _in_range(self, self.kind, "pos_m", "ahead_m")


EVENT_KINDS = {c.kind: c for c in (SuddenCrossing, RedLightRunner, LeaderBrake, BlockedLane, CutIn)}
Event = SuddenCrossing | RedLightRunner | LeaderBrake | BlockedLane | CutIn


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
    warnings: tuple[str, ...] = field(default=(), compare=False)  # from the network check: may not happen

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


def event_from_dict(table, source: str, where: str = "event") -> Event:
    """An event from its table (a scenario file's ``[[events]]`` entry, a route file's ``events`` item):
    ``kind`` and the kind's fields, checked; ScenarioError otherwise."""
    return _event(table, source, where)


def event_to_dict(ev: Event) -> dict:
    """The table :func:`event_from_dict` reads back: ``kind`` first, then every field."""
    return {"kind": ev.kind, **dataclasses.asdict(ev)}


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
    for key in ("duration_s", "seed"):
        rng, unit = LIMITS[key]
        if key in scalars and scalars[key] not in rng:
            raise ScenarioError(source, key, ("a positive duration: " if key == "duration_s" else "") + rng.text(unit),
                                scalars[key])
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
    """Raise if the scenario names what the network does not have (edges, positions, lanes, lights).

    ``edges`` maps edge id -> :class:`towns.netfile.EdgeInfo`. :func:`check_network` does this and more.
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
        if isinstance(ev, (SuddenCrossing, BlockedLane)) and pos > info.length_m:
            raise ScenarioError(sc.source, f"{where}.pos_m", f"a position on {edge} (0 to {info.length_m:.1f} m)", pos)
        if isinstance(ev, SuddenCrossing) and ev.actor == "pedestrian" and not info.has_sidewalk:
            raise ScenarioError(sc.source, f"{where}.edge", "an edge with a sidewalk (the pedestrian starts on it)",
                                edge)
        if isinstance(ev, SuddenCrossing) and ev.actor == "cyclist" and not info.allows_bicycle:
            raise ScenarioError(sc.source, f"{where}.edge", "an edge that allows bicycles (the cyclist starts on it)",
                                edge)
        if isinstance(ev, BlockedLane) and ev.lane != -1 and ev.lane not in info.driving_lane_indices:
            raise ScenarioError(sc.source, f"{where}.lane", f"-1 (the rightmost driving lane) or a driving lane of "
                                f"{edge}: one of {list(info.driving_lane_indices)}", ev.lane)
        if isinstance(ev, BlockedLane) and not info.driving_lane_indices:
            raise ScenarioError(sc.source, f"{where}.edge", "an edge with a driving lane", edge)
        if isinstance(ev, RedLightRunner) and not info.ends_at_signal:
            raise ScenarioError(sc.source, f"{where}.edge", "an edge that ends at a traffic light", edge)
        if isinstance(ev, CutIn):
            if len(info.driving_lane_indices) < 2:
                raise ScenarioError(sc.source, f"{where}.edge", "an edge with at least two driving lanes", edge)
            if sc.ego.route and edge not in sc.ego.route:
                raise ScenarioError(sc.source, f"{where}.edge", "an edge of ego.route", edge)
            room = info.length_m - ev.ahead_m - 10.0  # the cutting car must appear 10 m before the edge ends
            if pos > room:
                raise ScenarioError(sc.source, f"{where}.pos_m", f"a position in [0, {max(room, 0.0):.1f}] m on {edge} "
                                    f"(its length {info.length_m:.1f} m less ahead_m and 10 m)", pos)


LEADER_ROOM_M = 4.45 + 2.45 + 4.6 + 1.0  # a leader's route metres beside its gap: the ego's default start, front, its length


def check_network(sc: Scenario, net_path: Path) -> Scenario:
    """Check ``sc`` against its network; the scenario back with defaults resolved and warnings attached.

    Errors: what :func:`check_against_net` finds; counts beyond what the network holds (one vehicle per
    15 m of driving lane, one pedestrian per 5 m of sidewalk, none without sidewalks); a route shorter
    than ``min_route_m`` or than a leader's gap; events the ego can never trigger (off its route, a
    trigger time after the end, a point it cannot reach at its top speed within the duration).
    Warnings (returned in ``Scenario.warnings``, printed by ``langauto scenario check``): what depends on
    how the ego drives or on traffic (reaching an event later than the expert's 6.5 m/s allows, a leader
    that may leave the route before it brakes, jaywalkers in a run too short for them).
    """
    import numpy as np

    from towns import lanes, netfile, routing

    src = sc.source
    infos = {e.id: e for e in netfile.edge_infos(net_path)}
    check_against_net(sc, infos)
    if sc.ego.route:
        gap = routing.first_gap(net_path, sc.ego.route)
        if gap is not None:
            raise ScenarioError(src, f"ego.route[{gap + 1}]", f"an edge a car can reach from {sc.ego.route[gap]!r}",
                                sc.ego.route[gap + 1])
    warnings: list[str] = []
    lane_m = netfile.net_stats(net_path).lane_km * 1000.0
    capacity = int(lane_m / VEHICLE_SPACING_M)
    wanted = int(round(sc.traffic.density_per_km * lane_m / 1000.0)) if sc.traffic.density_per_km > 0 \
        else sc.traffic.vehicles
    if wanted > capacity:
        key = "traffic.density_per_km" if sc.traffic.density_per_km > 0 else "traffic.vehicles"
        got = sc.traffic.density_per_km if sc.traffic.density_per_km > 0 else sc.traffic.vehicles
        limit = (f"a density in [0, {capacity / max(lane_m / 1000.0, 1e-9):.1f}] per lane-km" if key.endswith("km")
                 else f"an integer in [0, {capacity}]")
        raise ScenarioError(src, key, f"{limit} (one vehicle per {VEHICLE_SPACING_M:g} m of the network's "
                            f"{lane_m / 1000.0:.1f} lane-km)", got)
    sidewalk_m = sum(e.length_m for e in infos.values() if e.has_sidewalk and e.length_m > 10)
    ped_capacity = int(sidewalk_m / PEDESTRIAN_SPACING_M)
    for key, n in (("count", sc.pedestrians.count), ("jaywalkers", sc.pedestrians.jaywalkers)):
        if n > 0 and sidewalk_m == 0:
            raise ScenarioError(src, f"pedestrians.{key}", "0 on a network without sidewalks (pedestrians walk on "
                                "sidewalks; convert OpenDRIVE maps with langauto, which guesses them)", n)
        if n > ped_capacity:
            raise ScenarioError(src, f"pedestrians.{key}", f"an integer in [0, {ped_capacity}] (one pedestrian per "
                                f"{PEDESTRIAN_SPACING_M:g} m of the network's {sidewalk_m / 1000.0:.1f} km of sidewalk)", n)
    if sc.pedestrians.jaywalkers and sc.duration_s < 3.0:
        warnings.append(f"{src}: field 'pedestrians.jaywalkers': jaywalkers start 2-3 s into the run; "
                        f"a {sc.duration_s:g} s run may end before any does")
    if wanted > 0 and not any(e.driving_lanes > 0 and e.length_m > 15 for e in infos.values()):
        warnings.append(f"{src}: field 'traffic': the network has no driving edge longer than 15 m: no traffic")

    # the ego's route: the file's, or the one the World draws from the seed
    route = sc.ego.route
    if not route:
        route, length = routing.seeded_route(net_path, sc.seed, sc.ego.min_route_m)
        if length < sc.ego.min_route_m:
            raise ScenarioError(src, "ego.min_route_m", f"a length in (0, {length:.0f}] m (the longest route "
                                f"found in this network from seed {sc.seed})", sc.ego.min_route_m)
    try:
        plan = routing.plan_route(net_path, route)
    except ValueError as exc:
        raise ScenarioError(src, "ego.route", "a route whose lanes connect", str(exc)) from None
    xy = plan.centreline.xy  # (K, 2) centreline, world frame
    s_m = plan.centreline.s_m  # (K,)
    route_m = float(s_m[-1])

    def reach(i: int, kind: str, px: float, py: float, radius: float) -> float | None:
        """Route metres where the ego first comes within ``radius`` of (px, py); an error if it never does."""
        d = np.hypot(xy[:, 0] - px, xy[:, 1] - py)
        inside = np.nonzero(d <= radius)[0]
        if not len(inside):
            raise ScenarioError(src, f"events[{i}].trigger_distance_m", f"a distance the ego comes within on its "
                                f"route (the {kind} is {d.min():.0f} m from it at the closest)", radius)
        return float(s_m[inside[0]])

    def in_time(i: int, field_: str, at_m: float, got: float) -> None:
        if at_m / EGO_MAX_SPEED_MPS > sc.duration_s:
            raise ScenarioError(src, field_, f"a point the ego can reach within duration_s = {sc.duration_s:g} s "
                                f"(it is {at_m:.0f} m along the route: {at_m / EGO_MAX_SPEED_MPS:.0f} s at the "
                                f"ego's top speed)", got)
        if at_m / EXPERT_SPEED_MPS > sc.duration_s:
            warnings.append(f"{src}: field '{field_}': the ego reaches it {at_m:.0f} m along its route, after "
                            f"{at_m / EXPERT_SPEED_MPS:.0f} s at {EXPERT_SPEED_MPS:g} m/s; the run lasts "
                            f"{sc.duration_s:g} s, so it may not fire")

    events = list(sc.events)
    for i, ev in enumerate(events):
        where = f"events[{i}]"
        if isinstance(ev, BlockedLane) and ev.lane == -1:
            events[i] = dataclasses.replace(ev, lane=min(infos[ev.edge].driving_lane_indices))
        elif isinstance(ev, SuddenCrossing):
            px, py, _ = lanes.point_on_edge(net_path, ev.edge, ev.pos_m)
            in_time(i, f"{where}.pos_m", reach(i, "crossing point", px, py, ev.trigger_distance_m), ev.pos_m)
        elif isinstance(ev, RedLightRunner):
            jx, jy = netfile.end_node_xy(net_path, ev.edge)
            in_time(i, f"{where}.trigger_distance_m", reach(i, "runner's junction", jx, jy, ev.trigger_distance_m),
                    ev.trigger_distance_m)
        elif isinstance(ev, LeaderBrake):
            # the leader's rear gap_m ahead of the ego's front (the ego's start, half its length, the leader's)
            need = ev.gap_m + LEADER_ROOM_M
            if need > route_m:
                raise ScenarioError(src, f"{where}.gap_m", f"a gap in (0, {max(route_m - LEADER_ROOM_M, 0.0):.0f}] m (the "
                                    f"ego's route is {route_m:.0f} m long)", ev.gap_m)
            if ev.trigger_time_s >= sc.duration_s:
                raise ScenarioError(src, f"{where}.trigger_time_s", f"a time in [0, {sc.duration_s:g}) s (before "
                                    f"the run ends: duration_s = {sc.duration_s:g})", ev.trigger_time_s)
            left = route_m - need
            if ev.trigger_time_s * 8.0 > left:  # the leader drives at up to 8 m/s (events.py)
                warnings.append(f"{src}: field '{where}.trigger_time_s': the leader (up to 8 m/s) may reach the end "
                                f"of the route ({left:.0f} m ahead of it) before it brakes at {ev.trigger_time_s:g} s")
        elif isinstance(ev, CutIn):
            if ev.edge not in route:
                raise ScenarioError(src, f"{where}.edge", "an edge of the ego's route (seeded from 'seed' when "
                                    "ego.route is not given)", ev.edge)
            k = route.index(ev.edge)
            start = next(st.start_s_m for st in plan.steps if st.edge_id == ev.edge)
            in_time(i, f"{where}.pos_m", start + ev.pos_m if k else ev.pos_m, ev.pos_m)
    out = sc.replace(events=tuple(events), warnings=tuple(warnings))
    return out


MAX_FILE_TEXT = f"a scenario file of at most {MAX_FILE_BYTES >> 20} MiB"


def read_text_file(path: Path, source: str, limit: int = MAX_FILE_BYTES) -> str:
    """A file's text: read as bytes (at most ``limit``), decoded as UTF-8; ScenarioError otherwise."""
    path = Path(path)
    if path.is_dir():
        raise ScenarioError(source, "<file>", "a TOML file, not a folder")
    try:
        with path.open("rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ScenarioError(source, "<file>", "a readable TOML file", exc.strerror or str(exc)) from None
    if len(data) > limit:
        raise ScenarioError(source, "<file>", MAX_FILE_TEXT, f"{path.stat().st_size} bytes")
    return decode_text(data, source)


def decode_text(data: bytes, source: str) -> str:
    if b"\0" in data:
        raise ScenarioError(source, "<file>", "a TOML text file", "binary data (NUL bytes)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "<file>", "UTF-8 text (TOML files are UTF-8; re-save it as UTF-8)",
                            f"byte 0x{data[exc.start]:02x} at offset {exc.start}") from None


_TOKENS = re.compile("#[^\n]*|\"\"\"|'''|[\"'\\[\\]{}]")


def nesting_depth(text: str) -> int:
    """The deepest nesting of arrays and inline tables in TOML ``text`` (strings and comments skipped)."""
    brackets = text.count("[") + text.count("{")
    if brackets <= MAX_NESTING:
        return brackets  # an upper bound that is already small enough
    depth = best = 0
    i = 0
    while True:
        m = _TOKENS.search(text, i)
        if m is None:
            return best
        tok, i = m.group(), m.end()
        if tok[0] == "#":
            continue
        if tok[0] in "\"'":
            end = _string_end(text, i, tok)
            if end < 0:
                return best  # unterminated: tomllib reports it
            i = end
        elif tok in "[{":
            depth += 1
            best = max(best, depth)
        else:
            depth = max(depth - 1, 0)


def _string_end(text: str, i: int, quote: str) -> int:
    """Index just past the string that opened with ``quote`` before ``i`` (-1 if it does not close)."""
    while True:
        j = text.find(quote, i)
        nl = text.find("\n", i) if len(quote) == 1 else -1
        if j < 0 or 0 <= nl < j:
            return -1
        if quote[0] == '"':  # a basic string: the quote may be escaped by an odd run of backslashes
            k = j
            while k > i and text[k - 1] == "\\":
                k -= 1
            if (j - k) % 2:
                i = j + 1
                continue
        return j + len(quote)


def load_scenario(path: str | Path, check_net: bool = True) -> Scenario:
    """Read, validate and (by default) check a scenario against its network, building the town if needed."""
    path = Path(path)
    source = str(path)
    sc = loads_scenario(read_text_file(path, source), source)
    if sc.net and not Path(sc.net).is_absolute():
        sc = sc.replace(net=str((path.parent / sc.net).resolve()))
    if check_net:
        from towns import BuildError, resolve_net

        try:
            files = resolve_net(sc.map_ref)
            from towns.netfile import read_net

            read_net(files.net)
        except BuildError as exc:  # a file that is not a network, or one netconvert cannot convert
            raise ScenarioError(source, "net" if sc.net else "town", "a network that loads", str(exc)) from None
        sc = check_network(sc, files.net)
    return sc


def loads_scenario(text: str | bytes, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML (``bytes`` are decoded as UTF-8); no network lookups."""
    if isinstance(text, (bytes, bytearray)):
        if len(text) > MAX_FILE_BYTES:
            raise ScenarioError(source, "<file>", MAX_FILE_TEXT, f"{len(text)} bytes")
        text = decode_text(bytes(text), source)
    if len(text) > MAX_FILE_BYTES:
        raise ScenarioError(source, "<file>", MAX_FILE_TEXT, f"{len(text)} characters")
    depth = nesting_depth(text)
    if depth > MAX_NESTING:
        raise ScenarioError(source, "<syntax>", f"arrays and inline tables nested at most {MAX_NESTING} deep", depth)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<syntax>", "valid TOML", str(exc)) from None
    except RecursionError:  # pragma: no cover - nesting_depth bounds it
        raise ScenarioError(source, "<syntax>", f"nesting at most {MAX_NESTING} deep") from None
    return parse_scenario(data, source)
