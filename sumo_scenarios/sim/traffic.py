"""Background traffic: keeps the scenario's vehicles and pedestrians in the network."""

from __future__ import annotations

import math
import random

import libsumo

from sumo_scenarios.demand import Demand

# no walker the traffic inserts appears this close to the ego: SUMO starts a new walker at the very end of its
# first sidewalk, which is a junction's corner (one appeared 3 m from a turning ego and walked into it). Vehicles
# need no such rule: SUMO inserts none where the ego's own SUMO vehicle leaves no safe gap.
SPAWN_CLEAR_M = 30.0


class Traffic:
    """Keeps the scenario's background vehicles and pedestrians in the network.

    Each vehicle slot keeps its type; when a vehicle arrives, the slot's next vehicle
    departs on another route from the pool, and likewise for pedestrians, so the
    counts hold for the whole run. Draws come from ``rng`` in a fixed order. A walker that
    replaces an arrived one never starts within ``SPAWN_CLEAR_M`` of the ego (``ego_xy`` of
    ``top_up``, world frame, m).
    """

    def __init__(self, demand: Demand, rng: random.Random):
        self.demand, self.rng = demand, rng
        self._generation: dict[str, int] = {}

    def populate(self) -> None:
        for slot, kind in enumerate(self.demand.vehicle_kinds):
            self._add_vehicle(f"bg{slot}", kind, first=True)
        for slot in range(self.demand.pedestrians):
            self._add_person(f"ped{slot}", first=True)

    def top_up(self, ego_xy: tuple[float, float] | None = None) -> None:
        for vid in libsumo.simulation.getArrivedIDList():
            if vid.startswith("bg"):
                slot = vid.split(".")[0]
                self._add_vehicle(slot, self.demand.vehicle_kinds[int(slot[2:])], first=False)
        for pid in libsumo.simulation.getArrivedPersonIDList():
            if pid.startswith("ped"):
                self._add_person(pid.split(".")[0], first=False, ego_xy=ego_xy)

    def counts(self) -> dict[str, int]:
        """Background vehicles and pedestrians in the network now, and vehicles waiting to be inserted."""
        return {"vehicles": sum(1 for v in libsumo.vehicle.getIDList() if v.startswith("bg")),
                "pedestrians": sum(1 for p in libsumo.person.getIDList() if p.startswith("ped")),
                "waiting": sum(1 for v in libsumo.simulation.getPendingVehicles() if v.startswith("bg"))}

    def _next_id(self, slot: str) -> str:
        gen = self._generation[slot] = self._generation.get(slot, -1) + 1
        return f"{slot}.{gen}"

    def _add_vehicle(self, slot: str, kind: str, first: bool) -> None:
        pool = self.demand.route_pool["bicycle" if kind == "bicycle" else "motor"]
        libsumo.vehicle.add(self._next_id(slot), self.rng.choice(pool), typeID=kind, depart="now",
                            departLane="best", departPos="random_free" if first else "base",
                            departSpeed="max" if first else "0")  # max: the fastest safe speed behind whatever is ahead

    def _add_person(self, slot: str, first: bool, ego_xy: tuple[float, float] | None = None) -> None:
        edges = self.demand.walk_edges
        for _ in range(10):
            a, b = self.rng.choice(edges), self.rng.choice(edges)
            pos = self.rng.uniform(0.0, libsumo.lane.getLength(f"{a}_0"))
            if a == b or not first and _near(libsumo.simulation.convert2D(a, 0.0), ego_xy):
                continue
            stages = libsumo.simulation.findIntermodalRoute(a, b)
            if stages and any(st.edges for st in stages):
                pid = self._next_id(slot)
                libsumo.person.add(pid, a, pos if first else 0.0)
                for st in stages:
                    libsumo.person.appendStage(pid, st)
                return


def _near(xy: tuple[float, float], ego_xy: tuple[float, float] | None) -> bool:
    return ego_xy is not None and math.hypot(xy[0] - ego_xy[0], xy[1] - ego_xy[1]) < SPAWN_CLEAR_M
