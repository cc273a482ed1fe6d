"""Background traffic and pedestrians for a scenario: a route file and pools to draw from.

The route file holds the vehicle types, the ego (first, so SUMO inserts it before
any traffic can take its place) and a pool of random routes. The World adds the
scenario's vehicles and pedestrians at the start and tops them up as they arrive
(:class:`sumo_scenarios.sim.Traffic`), so the requested count holds for the whole
run. Everything is drawn from one seeded stream; no SUMO runs here (routes come
from the static network via :mod:`towns.netfile`).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

from sumo_scenarios.scenario import Scenario
from towns import netfile, routing

# vClass, length, width, max speed, accel, decel (m, m/s, m/s^2)
VEHICLE_TYPES = {
    "car": ("passenger", 4.6, 1.9, 40.0, 2.6, 4.5),
    "truck": ("truck", 8.0, 2.5, 25.0, 1.3, 4.0),
    "bus": ("bus", 12.0, 2.5, 20.0, 1.2, 4.0),
    "motorcycle": ("motorcycle", 2.2, 0.9, 40.0, 3.0, 6.0),
    "bicycle": ("bicycle", 1.7, 0.65, 6.0, 1.2, 3.0),
}
EGO_TYPE = "ego"
SCRIPTED_TYPES = {"scripted_car": ("passenger", 4.6, 1.9, 40.0, 3.0, 9.0),
                  "scripted_bike": ("bicycle", 1.7, 0.65, 8.0, 2.0, 4.0)}
MIN_TRIP_M = 80.0
POOL_PER_VEHICLE = 3


@dataclass(frozen=True)
class Demand:
    path: Path  # the route file: vTypes, the ego, the route pool
    vehicle_kinds: tuple[str, ...]  # one entry per background vehicle slot (keys of VEHICLE_TYPES)
    route_pool: dict[str, tuple[str, ...]]  # "motor" / "bicycle" -> route ids in the file
    walk_edges: tuple[str, ...]  # sidewalk edges pedestrians start and end on
    pedestrians: int


def vehicle_count(sc: Scenario, lane_km: float) -> int:
    if sc.traffic.density_per_km > 0:
        return int(round(sc.traffic.density_per_km * lane_km))
    return sc.traffic.vehicles


def write_demand(sc: Scenario, net_path: Path, out: Path, rng: random.Random, ego_params,
                 ego_route: tuple[str, ...], ego_front_m: float = 0.0) -> Demand:
    """Write ``out`` and return the pools the World draws its traffic from."""
    edges = netfile.edge_infos(net_path)
    n_veh = vehicle_count(sc, netfile.net_stats(net_path).lane_km)
    drivable = [e for e in edges if e.driving_lanes > 0 and e.length_m > 15]
    bikeable = [e for e in drivable if e.allows_bicycle and e.kind not in ("highway", "ramp")]
    walkable = tuple(e.id for e in edges if e.has_sidewalk and e.length_m > 10)
    mix = {k: v for k, v in sc.traffic.mix.items() if v > 0}
    kinds = tuple(rng.choices(list(mix), weights=list(mix.values()), k=n_veh)) if drivable else ()
    if not bikeable:
        kinds = tuple("car" if k == "bicycle" else k for k in kinds)
    rows, pool = [], {"motor": [], "bicycle": []}
    for group, candidates, vclass in (("motor", drivable, "passenger"), ("bicycle", bikeable, "bicycle")):
        wanted = sum(1 for k in kinds if (k == "bicycle") == (group == "bicycle")) * POOL_PER_VEHICLE
        for i in range(min(wanted, 400) if candidates else 0):
            route = _route(rng, net_path, candidates, vclass)
            if route is None:
                break
            rid = f"pool_{group}{i}"
            pool[group].append(rid)
            rows.append(f'    <route id="{rid}" edges="{" ".join(route)}"/>')
    kinds = tuple(k for k in kinds if pool["bicycle" if k == "bicycle" else "motor"])
    first_len = next((e.length_m for e in edges if e.id == ego_route[0]), 0.0)
    front = min(max(ego_front_m, 0.0), max(first_len - 0.1, 0.0))  # inserted where it will start: nothing behind
    ego = (f'    <vehicle id="ego" type="{EGO_TYPE}" depart="0" departPos="{front:.2f}" departLane="best" '
           f'departSpeed="0">\n'
           f'        <route edges="{" ".join(ego_route)}"/>\n    </vehicle>\n')
    out.write_text("<routes>\n" + _vtypes(ego_params) + "\n".join(rows) + "\n" + ego + "</routes>\n")
    return Demand(out, kinds, {k: tuple(v) for k, v in pool.items()}, walkable,
                  sc.pedestrians.count if walkable else 0)


def _route(rng: random.Random, net_path: Path, pool, vclass: str) -> tuple[str, ...] | None:
    for _ in range(20):
        a, b = rng.choice(pool), rng.choice(pool)
        if a.id == b.id:
            continue
        found = routing.shortest_path(net_path, a.id, b.id, vclass)
        if found and found[1] >= MIN_TRIP_M:
            return found[0]
    return None


def _vtypes(ego_params) -> str:
    rows = []
    for name, (vclass, length, width, vmax, accel, decel) in {**VEHICLE_TYPES, **SCRIPTED_TYPES}.items():
        rows.append(f'    <vType id="{name}" vClass="{vclass}" length="{length}" width="{width}" maxSpeed="{vmax}" '
                    f'accel="{accel}" decel="{decel}" sigma="0.5" minGap="2.0"/>')
    rows.append(f'    <vType id="{EGO_TYPE}" vClass="passenger" length="{ego_params.length_m}" '
                f'width="{ego_params.width_m}" maxSpeed="{ego_params.max_speed_mps}" accel="{ego_params.max_accel_mps2}" '
                f'decel="{ego_params.max_brake_mps2}" color="1,0,0"/>')
    return "\n".join(rows) + "\n"
