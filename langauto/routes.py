"""Routes of the benchmark: seeded generation per town, tiers by length, manoeuvres from the network.

A route is a chain of SUMO edges with a start and an end position along its planned centreline
(``towns.routing.plan_route``), a weather, and the manoeuvres on it: road options as the CARLA
route planner names them (LANEFOLLOW, LEFT, RIGHT, STRAIGHT, CHANGELANELEFT, CHANGELANERIGHT),
each with the kind of junction where it happens (traffic light, T-junction, crossroads,
roundabout with its exit number, highway entry/exit), all derived from the network.
Files are JSON, one route per entry, meant to be read and edited by hand.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import re
from dataclasses import dataclass
from pathlib import Path

from langauto.route_events import check_route_events, place_events
from sumo_scenarios.scenario import event_from_dict, event_to_dict
from sumo_scenarios.weather import HELD_OUT, WEATHERS, training_weathers
from towns import TOWN_NAMES, BuildError, check_map_ref, map_label, resolve_net
from towns.netfile import edge_infos, edge_kind, junction_info
from towns.routing import plan_route, shortest_path

TIERS = {"tiny": (40.0, 150.0), "short": (150.0, 500.0), "long": (500.0, 1200.0)}
DEFAULT_COUNTS = {"tiny": 2, "short": 2, "long": 4}
HOLDOUT_TOWN = "Town05"
ROUTES_DIR = Path(__file__).resolve().parent / "data" / "routes"
_SAFE_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")
TURNS = {"l": "LEFT", "L": "LEFT", "t": "LEFT", "r": "RIGHT", "R": "RIGHT", "s": "STRAIGHT"}


@dataclass(frozen=True)
class Manoeuvre:
    option: str  # LANEFOLLOW | LEFT | RIGHT | STRAIGHT | CHANGELANELEFT | CHANGELANERIGHT
    start_s_m: float  # along the route's planned centreline
    end_s_m: float
    junction: str = ""  # traffic_light | t_junction | crossroads | roundabout | highway_entry | highway_exit
    node_id: str = ""
    exit_number: int = 0  # roundabouts: 1 = the first exit after entering

    @property
    def is_turn(self) -> bool:
        return self.option in ("LEFT", "RIGHT", "STRAIGHT")


@dataclass(frozen=True)
class Route:
    id: str
    town: str
    tier: str
    edges: tuple[str, ...]
    start_s_m: float  # where the ego starts along the planned centreline
    end_s_m: float  # where the route ends
    weather: str
    manoeuvres: tuple[Manoeuvre, ...]
    scenario: str = ""  # a scenario file driven as this route (``langauto run --scenario``): its own ego
    #   route, traffic, walkers and events; ``edges`` and the span then come from the World at the start
    events: tuple = ()  # scenario events along the route (sumo_scenarios.scenario events; langauto.route_events)

    @property
    def length_m(self) -> float:
        return self.end_s_m - self.start_s_m

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["edges"] = list(self.edges)
        d["manoeuvres"] = [{k: v for k, v in m.items() if v not in ("", 0) or k in ("start_s_m",)}
                           for m in d["manoeuvres"]]
        d["length_m"] = round(self.length_m, 1)
        if not self.scenario:
            del d["scenario"]
        d["events"] = [event_to_dict(ev) for ev in self.events]
        if not self.events:
            del d["events"]
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "<routes>") -> "Route":
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected each route to be a JSON object, got {type(d).__name__}")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - fields - {"length_m"}
        rid = d.get("id", "?")
        if unknown:
            raise ValueError(f"{source}: route {rid}: unknown keys {sorted(unknown)}")
        edges, mans, scenario, events = d.get("edges"), d.get("manoeuvres", []), d.get("scenario", ""), d.get("events", [])
        if not isinstance(scenario, str):
            raise ValueError(f"{source}: route {rid}: 'scenario' must be a scenario file's path")
        if not isinstance(edges, list) or not (edges or scenario) or not all(isinstance(e, str) for e in edges):
            raise ValueError(f"{source}: route {rid}: 'edges' must be a non-empty list of edge ids")
        if not isinstance(mans, list) or not all(isinstance(m, dict) for m in mans):
            raise ValueError(f"{source}: route {rid}: 'manoeuvres' must be a list of objects")
        for key in ("id", "town", "tier", "weather"):
            if not isinstance(d.get(key), str) or not d[key]:
                raise ValueError(f"{source}: route {rid}: {key!r} must be a non-empty string")
        if not isinstance(events, list):
            raise ValueError(f"{source}: route {rid}: 'events' must be a list of event objects")
        evs = tuple(event_from_dict(ev, f"{source}: route {rid}", f"events[{i}]") for i, ev in enumerate(events))
        try:
            man = tuple(Manoeuvre(**m) for m in mans)
            start, end = float(d["start_s_m"]), float(d["end_s_m"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{source}: route {rid}: {type(exc).__name__}: {exc}") from None
        if not (math.isfinite(start) and math.isfinite(end) and 0 <= start and (start < end or scenario)):
            raise ValueError(f"{source}: route {rid}: expected 0 <= start_s_m < end_s_m, got {start}, {end}")
        return cls(d["id"], d["town"], d["tier"], tuple(edges), start, end, d["weather"], man, scenario, evs)


def scenario_task(path: Path) -> Route:
    """A scenario file as a benchmark route to run (``langauto run --scenario``): checked now (a bad file is
    one error before anything runs); its ego route is planned by the World when the route starts."""
    from sumo_scenarios.scenario import load_scenario

    sc = load_scenario(path)
    return Route(sc.name, sc.map_ref, "scenario", tuple(sc.ego.route), 0.0, 0.0, sc.weather, (),
                 str(Path(path).resolve()))


def manoeuvres(net_path: Path, edges: tuple[str, ...]) -> tuple[Manoeuvre, ...]:
    """Road options along the planned route, with the kind of each junction."""
    plan = plan_route(net_path, edges)
    out: list[Manoeuvre] = []
    ring_entry: Manoeuvre | None = None
    ring_count = 0
    for st in plan.steps:
        if st.kind == "change":
            out.append(Manoeuvre("CHANGELANELEFT" if st.direction == "left" else "CHANGELANERIGHT", st.start_s_m,
                                 st.end_s_m))
            continue
        if st.kind != "junction":
            continue
        info = junction_info(net_path, st.node_id)
        if info["ring"]:
            if ring_entry is None:
                ring_entry, ring_count = Manoeuvre("RIGHT", st.start_s_m, st.end_s_m, "roundabout", st.node_id), 0
            else:
                ring_count += 1
                if TURNS.get(st.direction) == "RIGHT" or st is plan.steps[-1]:  # leaving the ring
                    out.append(dataclasses.replace(ring_entry, end_s_m=st.end_s_m, exit_number=ring_count,
                                                   option="RIGHT" if ring_count == 1 else (
                                                       "STRAIGHT" if ring_count == 2 else "LEFT")))
                    ring_entry = None
            continue
        nxt = edges[edges.index(st.edge_id) + 1]
        k_from, k_to = edge_kind(net_path, st.edge_id), edge_kind(net_path, nxt)
        option = TURNS.get(st.direction, "STRAIGHT")
        if k_from == "ramp" and k_to == "highway":
            out.append(Manoeuvre(option, st.start_s_m, st.end_s_m, "highway_entry", st.node_id))
        elif k_from == "highway" and k_to == "ramp":
            out.append(Manoeuvre(option, st.start_s_m, st.end_s_m, "highway_exit", st.node_id))
        elif info["legs"] >= 3:
            kind = "traffic_light" if info["type"] == "traffic_light" else (
                "t_junction" if info["legs"] == 3 else "crossroads")
            out.append(Manoeuvre(option, st.start_s_m, st.end_s_m, kind, st.node_id))
    # LANEFOLLOW fills the stretches between manoeuvres
    filled, s = [], 0.0
    for m in out:
        if m.start_s_m > s + 1.0:
            filled.append(Manoeuvre("LANEFOLLOW", s, m.start_s_m))
        filled.append(m)
        s = max(s, m.end_s_m)
    if plan.length_m > s + 1.0:
        filled.append(Manoeuvre("LANEFOLLOW", s, plan.length_m))
    return tuple(filled)


def scenario_route(name: str, map_ref: str, weather: str, edges: tuple[str, ...], start_s_m: float,
                   end_s_m: float) -> Route:
    """A scenario file's ego route as a route of tier ``scenario`` (its manoeuvres from the network)."""
    edges = tuple(edges)
    return Route(name, map_ref, "scenario", edges, start_s_m, end_s_m, weather,
                 manoeuvres(resolve_net(map_ref).net, edges))


def _chain(rng: random.Random, net_path: Path, pool, target_m: float,
           ends: dict[str, tuple[str, str]] | None = None) -> tuple[str, ...] | None:
    """Edges through random waypoints until the route is at least ``target_m`` long (no U-turns).

    A U-turn is the edge ``"{b}_{a}"`` after ``"{a}_{b}"`` (our towns' ids); with ``ends`` (edge id ->
    (from node, to node), for maps of any naming) also any edge back to the node it came from.
    """
    lengths = {e.id: e.length_m for e in pool}
    a = rng.choice(pool)
    edges: list[str] = [a.id]
    length = a.length_m
    for _ in range(12):
        if length >= target_m:
            return tuple(edges)
        b = rng.choice(pool)
        found = shortest_path(net_path, edges[-1], b.id)
        if not found or len(found[0]) < 2:
            continue
        nxt = list(found[0][1:])
        here, there = (ends.get(edges[-1]), ends.get(nxt[0])) if ends else (None, None)
        if set(nxt) & set(edges) or _reverse(edges[-1]) == nxt[0] or (here and there and here == there[::-1]):
            continue  # no loops, no U-turns
        edges += nxt
        length += found[1] - lengths.get(found[0][0], 0.0)  # the path repeats the edge we are on
    return tuple(edges) if length >= target_m else None


def _turns_around(plan) -> bool:
    """Whether the planned route takes a turnaround connection (SUMO direction 't') anywhere."""
    return any(st.kind == "junction" and st.direction == "t" for st in plan.steps)


def _reverse(edge_id: str) -> str:
    a, _, b = edge_id.partition("_")
    return f"{b}_{a}"


def generate(town: str, tier: str, count: int, seed: int, weathers: tuple[str, ...] = WEATHERS,
             prefix: str = "") -> list[Route]:
    """``count`` routes of ``tier`` in ``town``, each with real manoeuvres and no U-turn, drawn from ``seed``."""
    lo, hi = TIERS[tier]
    files = resolve_net(town)
    rng = random.Random(f"{seed}:{map_label(town)}:{tier}")  # a map file: by its name, wherever it lies
    infos = edge_infos(files.net)
    pool = [e for e in infos if e.driving_lanes > 0 and e.length_m > 20 and e.kind != "roundabout"]
    ends = None if town in TOWN_NAMES else {e.id: (e.src, e.dst) for e in infos}  # own maps: any edge naming
    routes: list[Route] = []
    tries = 0
    while len(routes) < count and tries < 400:
        tries += 1
        target = rng.uniform(lo, hi)
        edges = _chain(rng, files.net, pool, target + 40.0, ends)
        if edges is None:
            continue
        try:
            plan = plan_route(files.net, edges)
        except ValueError:
            continue
        start = min(15.0, plan.length_m * 0.1)
        end = min(plan.length_m - 5.0, start + target)
        if not lo <= end - start < hi:
            continue
        last = max(i for i, st in enumerate(plan.steps) if st.kind != "junction" and st.start_s_m < end)
        edges = edges[: edges.index(plan.steps[last].edge_id) + 1]  # drop edges past the end
        plan = plan_route(files.net, edges)
        if _turns_around(plan):
            continue  # LangAuto's routes never turn around (a dead end's U-turn is tighter than a car's circle)
        end = min(end, plan.length_m - 1.0)
        if not lo <= end - start < hi:
            continue
        mans = tuple(m for m in manoeuvres(files.net, edges) if m.start_s_m < end)
        mans = tuple(dataclasses.replace(m, end_s_m=min(m.end_s_m, end)) for m in mans)
        real = [m for m in mans if m.option != "LANEFOLLOW" and m.start_s_m >= start]
        if not real:
            continue  # every route carries at least one junction or lane change
        rid = f"{prefix}{map_label(town)}_{tier}_{len(routes):02d}"  # a map file: its safe name, never its path
        start, end = round(start, 2), round(end, 2)
        events = place_events(files.net, edges, start, end, tier, f"{seed}:{rid}")  # its own rng: routes unchanged
        routes.append(Route(rid, town, tier, edges, start, end, rng.choice(weathers), mans, events=events))
    if len(routes) < count:
        raise RuntimeError(f"could only make {len(routes)} of {count} {tier} routes in {town}")
    return routes


def benchmark_routes(towns: tuple[str, ...], counts: dict[str, int] = DEFAULT_COUNTS, seed: int = 0
                     ) -> list[Route]:
    """The evaluation set: per town and tier the LangAuto counts, weathers from all 21 presets."""
    out = []
    for town in towns:
        for tier, n in counts.items():
            out += generate(town, tier, n, seed, WEATHERS)
    return out


def training_routes(towns: tuple[str, ...], per_tier: int, seed: int, split: str = "train",
                    holdout_town05: bool = True) -> list[Route]:
    """Routes for data collection: training weathers only; validation adds the held-out three.

    With the Town05 holdout, training never touches Town05.
    """
    if split == "train":
        weathers = training_weathers()
        towns = tuple(t for t in towns if not (holdout_town05 and t == HOLDOUT_TOWN))
    else:
        weathers = tuple(sorted(HELD_OUT)) + training_weathers()
    out = []
    for town in towns:
        for tier in TIERS:
            out += generate(town, tier, per_tier, seed + 1000, weathers, prefix=f"{split}_")
    return out


def save_routes(routes: list[Route], path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([r.as_dict() for r in routes], indent=1) + "\n")
    return path


MAX_ROUTE_FILE_BYTES = 64 << 20


def load_routes(path: Path) -> list[Route]:
    """Routes from a JSON file (read as bytes, decoded as UTF-8); ValueError naming the file otherwise."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, expected a route file (JSON)")
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_ROUTE_FILE_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"{path}: not a readable route file ({exc.strerror or exc})") from None
    if len(raw) > MAX_ROUTE_FILE_BYTES:
        raise ValueError(f"{path}: a route file of at most {MAX_ROUTE_FILE_BYTES >> 20} MiB expected")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a route file: expected UTF-8 JSON, got byte 0x{raw[exc.start]:02x} at "
                         f"offset {exc.start}") from None
    if not text.strip():
        raise ValueError(f"{path}: an empty file, expected a JSON list of routes")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a route file: invalid JSON ({exc})") from None
    except RecursionError:
        raise ValueError(f"{path}: not a route file: JSON nested too deep") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ValueError(f"{path}: not a route file: {exc}") from None
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of routes, got {type(data).__name__}")
    routes = [Route.from_dict(d, str(path)) for d in data]
    seen = set()
    for r in routes:
        if r.tier not in TIERS:
            raise ValueError(f"{path}: route {r.id}: tier must be one of {list(TIERS)}")
        if r.weather not in WEATHERS:
            raise ValueError(f"{path}: route {r.id}: unknown weather {r.weather!r}")
        try:
            check_map_ref(r.town)  # a town name or an existing map file: checked here, not failed route by route
        except BuildError as exc:
            raise ValueError(f"{path}: route {r.id}: town: {exc}") from None
        if r.id in seen:
            raise ValueError(f"{path}: route {r.id}: the id appears twice")
        if not _SAFE_ID.fullmatch(r.id):
            raise ValueError(f"{path}: route {r.id!r}: ids may hold letters, digits, '_', '-' and '.' only "
                             "(they name output files)")
        why = check_route_events(resolve_net(r.town).net, r.edges, r.start_s_m, r.end_s_m, r.events) if r.events else None
        if why:
            raise ValueError(f"{path}: route {r.id}: {why}")
        seen.add(r.id)
    return routes


def default_route_file(tier: str) -> Path:
    return ROUTES_DIR / f"langauto_{tier}.json"
