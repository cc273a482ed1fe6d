"""Scenario events driven through libsumo: crossings, red-light runners, brake, blockers, cut-ins.

Each event gets ``setup`` once after the ego is in and ``tick`` every step; it talks to
the World only through ``world.motion``, ``world.route``, ``world.plan``, ``world.ego_start_s_m``, ``world.params``,
``world.spawn_crosser``, ``world.crossing_line``, ``world.on_insert`` and ``world.fire``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import libsumo

from sumo_scenarios.scenario import BlockedLane, CutIn, LeaderBrake, RedLightRunner, SuddenCrossing
from sumo_scenarios.sim.common import EGO_ID
from towns.lanes import point_on

LEADER_LENGTH_M = 4.6  # the scripted car (sumo_scenarios.demand.SCRIPTED_TYPES)

if TYPE_CHECKING:
    from sumo_scenarios.sim.world import World

class _Event:
    def __init__(self, index: int, spec):
        self.index, self.spec, self.done = index, spec, False

    def setup(self, world: World) -> None:
        pass

    def tick(self, world: World, t: float) -> None:
        pass


class _SuddenCrossing(_Event):
    def tick(self, world: World, t: float) -> None:
        if self.done:
            return
        sp: SuddenCrossing = self.spec
        start, end = world.crossing_line(sp.edge, sp.pos_m)
        mid = (start + end) / 2
        m = world.motion
        if math.hypot(mid[0] - m.x_m, mid[1] - m.y_m) <= sp.trigger_distance_m:
            self.done = True
            aid = f"cross_{'p' if sp.actor == 'pedestrian' else 'c'}{self.index}"
            world.spawn_crosser(aid, sp.actor, start, end, sp.speed_mps, sp.edge)
            world.fire(sp.kind, self.index, aid, float(start[0]), float(start[1]))


class _RedLightRunner(_Event):
    def tick(self, world: World, t: float) -> None:
        if self.done:
            return
        sp: RedLightRunner = self.spec
        node = libsumo.edge.getToJunction(sp.edge)
        jx, jy = libsumo.junction.getPosition(node)
        m = world.motion
        if math.hypot(jx - m.x_m, jy - m.y_m) > sp.trigger_distance_m:
            return
        self.done = True
        lane = f"{sp.edge}_{libsumo.edge.getLaneNumber(sp.edge) - 1}"
        links = libsumo.lane.getLinks(lane) or libsumo.lane.getLinks(f"{sp.edge}_0")
        nxt = next((lk[0] for lk in links if lk[6] == "s"), links[0][0] if links else None)
        route = [sp.edge] + ([nxt.rsplit("_", 1)[0]] if nxt else [])
        aid = f"runner{self.index}"
        length = libsumo.lane.getLength(lane)
        libsumo.route.add(f"r_{aid}", route)
        libsumo.vehicle.add(aid, f"r_{aid}", typeID="scripted_car", depart="now",
                            departPos=f"{max(0.0, length - sp.speed_mps * 2.5):.1f}", departSpeed=f"{sp.speed_mps:.1f}",
                            departLane="best")

        def go(vid: str) -> None:
            libsumo.vehicle.setSpeedMode(vid, 0b00110)  # ignore lights and right of way, keep accel limits
            libsumo.vehicle.setSpeed(vid, sp.speed_mps)

        world.on_insert(aid, go)
        world.fire(sp.kind, self.index, aid, jx, jy)


class _LeaderBrake(_Event):
    def setup(self, world: World) -> None:
        sp: LeaderBrake = self.spec
        # the leader's front: gap_m ahead of the ego's front, plus its own length (route metres)
        s_m = world.ego_start_s_m + world.params.length_m / 2 + sp.gap_m + LEADER_LENGTH_M
        starts: dict[str, float] = {}  # route metres where the route enters each edge
        for st in world.plan.steps:
            if st.kind == "lane":
                starts.setdefault(st.edge_id, st.start_s_m)
        edge, pos = world.route[0], s_m
        for e, s0 in starts.items():
            if s0 > s_m:  # s_m lies before this edge: on the last one, or inside the junction before this one
                if pos > libsumo.lane.getLength(f"{edge}_0") - 1.0:
                    edge, pos = e, LEADER_LENGTH_M
                break
            edge, pos = e, s_m - s0
        idx = world.route.index(edge)
        pos = min(pos, libsumo.lane.getLength(f"{edge}_0") - 1.0)
        lane = next((str(st.lane_index) for st in reversed(world.plan.steps) if st.kind == "lane"
                     and st.edge_id == edge and st.start_s_m <= starts[edge] + pos), "best")  # the ego's lane there
        self.aid = f"leader{self.index}"
        libsumo.route.add(f"r_{self.aid}", list(world.route[idx:]))
        libsumo.vehicle.add(self.aid, f"r_{self.aid}", typeID="scripted_car", depart="now",
                            departPos=f"{max(0.0, pos):.1f}", departLane=lane)
        libsumo.vehicle.setMaxSpeed(self.aid, 8.0)
        self.release_t = None

    def tick(self, world: World, t: float) -> None:
        sp: LeaderBrake = self.spec
        if self.aid not in libsumo.vehicle.getIDList():
            return
        if not self.done and t >= sp.trigger_time_s:
            self.done = True
            libsumo.vehicle.setDecel(self.aid, sp.decel_mps2)
            libsumo.vehicle.setEmergencyDecel(self.aid, max(sp.decel_mps2, 9.0))
            libsumo.vehicle.setSpeedMode(self.aid, 0b11110)
            libsumo.vehicle.setSpeed(self.aid, 0.0)
            self.release_t = t + 3.0 + libsumo.vehicle.getSpeed(self.aid) / sp.decel_mps2
            x, y = libsumo.vehicle.getPosition(self.aid)
            world.fire(sp.kind, self.index, self.aid, x, y)
        elif self.release_t is not None and t >= self.release_t:
            self.release_t = None
            libsumo.vehicle.setSpeed(self.aid, -1)


class _BlockedLane(_Event):
    def setup(self, world: World) -> None:
        sp: BlockedLane = self.spec
        aid = f"blocker{self.index}"
        lane = sp.lane
        if lane < 0:  # -1: the rightmost driving lane (a scenario built without load_scenario's resolution)
            lane = next(k for k in range(libsumo.edge.getLaneNumber(sp.edge))
                        if "passenger" in libsumo.lane.getAllowed(f"{sp.edge}_{k}")
                        or not libsumo.lane.getAllowed(f"{sp.edge}_{k}"))
        libsumo.route.add(f"r_{aid}", [sp.edge])
        libsumo.vehicle.add(aid, f"r_{aid}", typeID="scripted_car", depart="now", departPos=f"{sp.pos_m:.1f}",
                            departLane=str(lane), departSpeed="0")
        libsumo.vehicle.setSpeedMode(aid, 0)
        libsumo.vehicle.setLaneChangeMode(aid, 0)
        libsumo.vehicle.setSpeed(aid, 0.0)
        x, y, _ = point_on(libsumo.lane.getShape(f"{sp.edge}_{lane}"), sp.pos_m)
        world.fire(sp.kind, self.index, aid, x, y)


class _CutIn(_Event):
    def tick(self, world: World, t: float) -> None:
        if self.done:
            return
        sp: CutIn = self.spec
        if libsumo.vehicle.getRoadID(EGO_ID) != sp.edge:
            return
        n = libsumo.edge.getLaneNumber(sp.edge)
        ego_lane = libsumo.vehicle.getLaneIndex(EGO_ID)
        if not 0 <= ego_lane < n:  # the ego is off the edge's lanes (an agent drifting): SUMO gives no index
            return
        pos = libsumo.vehicle.getLanePosition(EGO_ID)
        lane_len = libsumo.lane.getLength(f"{sp.edge}_{ego_lane}")
        if pos < sp.pos_m or pos + sp.ahead_m + 10.0 > lane_len:
            return
        others = [k for k in (ego_lane + 1, ego_lane - 1) if 0 <= k < n and (
            not libsumo.lane.getAllowed(f"{sp.edge}_{k}") or "passenger" in libsumo.lane.getAllowed(f"{sp.edge}_{k}"))]
        if not others:
            return
        other = others[0]
        self.done = True
        aid = f"cutin{self.index}"
        speed = max(world.motion.speed_mps, 4.0)
        libsumo.route.add(f"r_{aid}", [sp.edge])
        libsumo.vehicle.add(aid, f"r_{aid}", typeID="scripted_car", depart="now",
                            departPos=f"{pos + sp.ahead_m:.1f}", departLane=str(other), departSpeed=f"{speed:.1f}")

        def cut(vid: str) -> None:
            libsumo.vehicle.setLaneChangeMode(vid, 0)
            libsumo.vehicle.changeLane(vid, ego_lane, 3.0)

        world.on_insert(aid, cut)
        x, y = libsumo.vehicle.getPosition(EGO_ID)
        world.fire(sp.kind, self.index, aid, x, y)


_EVENT_TYPES = {"sudden_crossing": _SuddenCrossing, "red_light_runner": _RedLightRunner,
                "leader_brake": _LeaderBrake, "blocked_lane": _BlockedLane, "cut_in": _CutIn}


def make_event(index: int, spec) -> _Event:
    return _EVENT_TYPES[spec.kind](index, spec)
