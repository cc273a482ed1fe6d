"""Routes of the benchmark: seeded generation per town, tiers by length, manoeuvres from the network.

A route is a chain of SUMO edges with a start and an end position along its planned centreline
(``towns.netfile.plan_route``), a weather, and the manoeuvres on it: road options as the CARLA
route planner names them (LANEFOLLOW, LEFT, RIGHT, STRAIGHT, CHANGELANELEFT, CHANGELANERIGHT),
each with the kind of junction where it happens (traffic light, T-junction, crossroads,
roundabout with its exit number, highway entry/exit), all derived from the network.
Files are JSON, one route per entry, meant to be read and edited by hand.
"""

from __future__ import annotations

import dataclasses
import json
import random
from dataclasses import dataclass
from pathlib import Path

from sumo_scenarios.weather import HELD_OUT, WEATHERS, training_weathers
from towns import resolve_net
from towns.netfile import edge_infos, edge_kind, junction_info, plan_route, shortest_path

TIERS = {"tiny": (40.0, 150.0), "short": (150.0, 500.0), "long": (500.0, 1200.0)}
DEFAULT_COUNTS = {"tiny": 2, "short": 2, "long": 4}
HOLDOUT_TOWN = "Town05"
ROUTES_DIR = Path(__file__).resolve().parent / "data" / "routes"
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

    @property
    def length_m(self) -> float:
        return self.end_s_m - self.start_s_m

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["edges"] = list(self.edges)
        d["manoeuvres"] = [{k: v for k, v in m.items() if v not in ("", 0) or k in ("start_s_m",)}
                           for m in d["manoeuvres"]]
        d["length_m"] = round(self.length_m, 1)
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "<routes>") -> "Route":
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - fields - {"length_m"}
        if unknown:
            raise ValueError(f"{source}: route {d.get('id', '?')}: unknown keys {sorted(unknown)}")
        try:
            mans = tuple(Manoeuvre(**m) for m in d.get("manoeuvres", []))
            return cls(str(d["id"]), str(d["town"]), str(d["tier"]), tuple(d["edges"]), float(d["start_s_m"]),
                       float(d["end_s_m"]), str(d["weather"]), mans)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{source}: route {d.get('id', '?')}: {exc}") from None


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


def _chain(rng: random.Random, net_path: Path, pool, target_m: float) -> tuple[str, ...] | None:
    """Edges through random waypoints until the route is at least ``target_m`` long (no U-turns)."""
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
        if set(nxt) & set(edges) or _reverse(edges[-1]) == nxt[0]:
            continue  # no loops, no U-turns
        edges += nxt
        length += found[1] - lengths.get(found[0][0], 0.0)  # the path repeats the edge we are on
    return tuple(edges) if length >= target_m else None


def _reverse(edge_id: str) -> str:
    a, _, b = edge_id.partition("_")
    return f"{b}_{a}"


def generate(town: str, tier: str, count: int, seed: int, weathers: tuple[str, ...] = WEATHERS,
             prefix: str = "") -> list[Route]:
    """``count`` routes of ``tier`` in ``town``, each with real manoeuvres, drawn from ``seed``."""
    lo, hi = TIERS[tier]
    files = resolve_net(town)
    rng = random.Random(f"{seed}:{town}:{tier}")
    pool = [e for e in edge_infos(files.net) if e.driving_lanes > 0 and e.length_m > 20 and e.kind != "roundabout"]
    routes: list[Route] = []
    tries = 0
    while len(routes) < count and tries < 400:
        tries += 1
        target = rng.uniform(lo, hi)
        edges = _chain(rng, files.net, pool, target + 40.0)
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
        end = min(end, plan.length_m - 1.0)
        if not lo <= end - start < hi:
            continue
        mans = tuple(m for m in manoeuvres(files.net, edges) if m.start_s_m < end)
        mans = tuple(dataclasses.replace(m, end_s_m=min(m.end_s_m, end)) for m in mans)
        real = [m for m in mans if m.option != "LANEFOLLOW" and m.start_s_m >= start]
        if not real:
            continue  # every route carries at least one junction or lane change
        rid = f"{prefix}{town}_{tier}_{len(routes):02d}"
        routes.append(Route(rid, town, tier, edges, round(start, 2), round(end, 2), rng.choice(weathers), mans))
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


def load_routes(path: Path) -> list[Route]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable route file ({exc})") from None
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of routes")
    routes = [Route.from_dict(d, str(path)) for d in data]
    for r in routes:
        if r.tier not in TIERS:
            raise ValueError(f"{path}: route {r.id}: tier must be one of {list(TIERS)}")
        if r.weather not in WEATHERS:
            raise ValueError(f"{path}: route {r.id}: unknown weather {r.weather!r}")
    return routes


def default_route_file(tier: str) -> Path:
    return ROUTES_DIR / f"langauto_{tier}.json"
