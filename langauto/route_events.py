"""Scenario events along the benchmark's routes: LangAuto's challenging scenarios, placed by a seeded rule.

The CARLA leaderboard triggers its scenarios where a route passes a town's scenario trigger
points; we derive the places from the network instead, per route, from a seed of its own (the
route's edges, start and end are drawn before and do not change):

- ``pedestrian_crossing``: a walker steps out 6-12 m before the end of an edge with a sidewalk (where
  crosswalks are, before a junction), when the ego comes within 18-25 m of the crossing;
- ``cyclist_crossing``: a cyclist darts across an edge that allows bicycles, in its middle third;
- ``leader_brake``: a leader placed 15-25 m ahead of the ego brakes hard after 3-6 s, where the route
  runs on with no junction for as far as the leader can drive by then (a straight);
- ``red_light_runner``: at a signalised junction the route crosses, a car on a crossing approach
  (45-135 degrees from the ego's) runs its red light when the ego comes within 30-45 m;
- ``cut_in``: on an edge with two driving lanes or more, a car from the next lane cuts in 8 m ahead
  of the ego 5-15 m along it;
- ``blocked_lane``: a broken-down car stands in the ego's lane where a lane of the same direction runs
  beside it with room to pass (23.3 m each side of it in that lane, 15 m more to a junction), at
  least 30 m from the start.

Each route carries ``EVENTS_PER_TIER`` events (fewer where it has fewer places), their trigger
points at least ``SPACING_M`` apart and within the route's span (from ``FIRST_M`` past its start to
``LAST_M`` before its end): each draw picks a kind at random among those with a place left, then
one of its places. :func:`check_route_events` refuses events that cannot fire on a route
(route files are edited by hand too).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sumo_scenarios.scenario import BlockedLane, CutIn, Event, LeaderBrake, RedLightRunner, SuddenCrossing
from towns.lanes import crossing_midpoint
from towns.netfile import EdgeInfo, approaches, edge_infos, end_node_xy
from towns.routing import LanePlan, passing_spans, plan_route

EVENTS_PER_TIER = {"tiny": 1, "short": 2, "long": 4}
SPACING_M = 40.0  # trigger points of one route at least this far apart along it
FIRST_M = 5.0  # no trigger within this of the start
LAST_M = 5.0  # ... nor within this of the end
LEADER_MAX_SPEED_MPS = 8.0  # the scripted leader's top speed (sumo_scenarios.sim.events)
EGO_LENGTH_M = 4.9
CUT_IN_AHEAD_M = 8.0
KINDS = ("pedestrian_crossing", "cyclist_crossing", "leader_brake", "red_light_runner", "cut_in", "blocked_lane")
# a blocked lane needs room to pass it in the lane beside, away from junctions (the expert's rule,
# langauto.agents.expert PASS_*): out over 15 m, 6 m clear of its 4.6 m, back over 15 m, 15 m to a junction
BLOCKED_ROOM_M = 15.0 + 6.0 + 2.3
BLOCKED_JUNCTION_M = 15.0
BLOCKED_SEEN_M = 30.0  # the blocker stands at least this far along the route from the start


@dataclass(frozen=True)
class Site:
    kind: str  # one of KINDS
    at_s_m: float  # route metres where it fires (a leader's brake: where the ego is then, at 6.5 m/s)
    event: Event


def event_label(ev: Event) -> str:
    """The kind as counted in results: sudden crossings split by actor."""
    return f"{ev.actor}_crossing" if isinstance(ev, SuddenCrossing) else ev.kind


def _first_within(plan: LanePlan, x: float, y: float, radius_m: float) -> float | None:
    """Route metres where the centreline first comes within ``radius_m`` of (x, y); None if never."""
    xy, s = plan.centreline.xy, plan.centreline.s_m
    inside = np.nonzero(np.hypot(xy[:, 0] - x, xy[:, 1] - y) <= radius_m)[0]
    return float(s[inside[0]]) if len(inside) else None


def _edge_start_s(plan: LanePlan, edge_id: str) -> float | None:
    """Route metres where the route enters ``edge_id`` (its first lane step)."""
    return next((st.start_s_m for st in plan.steps if st.kind == "lane" and st.edge_id == edge_id), None)


def trigger_s_m(net: Path, plan: LanePlan, start_s_m: float, ev: Event) -> float | None:
    """Where along the route ``ev`` fires (route metres), None where it never does on this route."""
    if isinstance(ev, SuddenCrossing):
        return _first_within(plan, *crossing_midpoint(net, ev.edge, ev.pos_m), ev.trigger_distance_m)
    if isinstance(ev, RedLightRunner):
        return _first_within(plan, *end_node_xy(net, ev.edge), ev.trigger_distance_m)
    if isinstance(ev, CutIn):
        s0 = _edge_start_s(plan, ev.edge)
        return None if s0 is None else s0 + ev.pos_m
    if isinstance(ev, LeaderBrake):
        return start_s_m + ev.gap_m + 6.5 * ev.trigger_time_s
    if isinstance(ev, BlockedLane):  # it stands from the start: where it stands
        s0 = _edge_start_s(plan, ev.edge)
        return None if s0 is None else s0 + ev.pos_m
    return None


def _sites(net: Path, plan: LanePlan, start: float, end: float, infos: dict[str, EdgeInfo],
           rng: random.Random) -> list[Site]:
    """Every place of every kind along the route, each with its drawn settings."""
    out: list[Site] = []

    def add(kind: str, ev: Event) -> None:
        at = trigger_s_m(net, plan, start, ev)
        if at is not None and start + FIRST_M <= at <= end - LAST_M:
            out.append(Site(kind, at, ev))

    seen: set[str] = set()
    for st in plan.steps:
        if st.kind != "lane" or st.edge_id in seen:
            continue
        seen.add(st.edge_id)
        info = infos[st.edge_id]
        if info.has_sidewalk and info.length_m >= 25.0:
            add("pedestrian_crossing", SuddenCrossing(
                st.edge_id, round(info.length_m - rng.uniform(6.0, 12.0), 1), "pedestrian",
                round(rng.uniform(18.0, 25.0), 1), round(rng.uniform(1.2, 1.8), 2)))
        if info.allows_bicycle and info.length_m >= 30.0:
            add("cyclist_crossing", SuddenCrossing(
                st.edge_id, round(info.length_m * rng.uniform(1 / 3, 2 / 3), 1), "cyclist",
                round(rng.uniform(20.0, 25.0), 1), round(rng.uniform(4.0, 5.5), 2)))
        if len(info.driving_lane_indices) >= 2:
            pos = round(rng.uniform(5.0, 15.0), 1)
            if pos <= info.length_m - CUT_IN_AHEAD_M - 10.0:
                add("cut_in", CutIn(st.edge_id, pos, CUT_IN_AHEAD_M))
    # a leader on a straight: no junction before where it can have driven when it brakes
    gap, t_brake = round(rng.uniform(15.0, 25.0), 1), round(rng.uniform(3.0, 6.0), 1)
    reach = start + EGO_LENGTH_M + gap + EGO_LENGTH_M + LEADER_MAX_SPEED_MPS * t_brake
    first_junction = next((st.start_s_m for st in plan.steps if st.kind == "junction" and st.end_s_m > start), math.inf)
    if reach < min(first_junction, end):
        add("leader_brake", LeaderBrake(gap, t_brake, 8.0))
    beside = {(a, b) for a, b, _off in passing_spans(net, plan)}
    junctions = [st.start_s_m for st in plan.steps if st.kind == "junction"]
    for st in plan.steps:  # a broken-down car in our lane, where the lane beside lets it be passed
        if st.kind != "lane" or (st.start_s_m, st.end_s_m) not in beside:
            continue
        lo = max(st.start_s_m + BLOCKED_ROOM_M, start + BLOCKED_SEEN_M)
        hi = min(st.end_s_m - BLOCKED_ROOM_M, end - BLOCKED_ROOM_M)
        hi = min([hi] + [j - BLOCKED_ROOM_M - 5.0 for j in junctions if j > lo - BLOCKED_JUNCTION_M])
        edge_s0 = _edge_start_s(plan, st.edge_id)
        if hi > lo:
            at = rng.uniform(lo, hi)
            add("blocked_lane", BlockedLane(st.edge_id, round(at - edge_s0, 1), st.lane_index))
    for st in plan.steps:  # crossing approaches of the signalised junctions the route crosses
        if st.kind != "junction" or st.end_s_m <= start or not infos[st.edge_id].ends_at_signal:
            continue
        legs = dict(approaches(net, st.node_id))
        own = legs.get(st.edge_id)
        crossing = sorted(e for e, h in legs.items() if e != st.edge_id and own is not None
                          and 45.0 <= abs(math.degrees(math.remainder(h - own, 2 * math.pi))) <= 135.0)
        if crossing:
            add("red_light_runner", RedLightRunner(rng.choice(crossing), round(rng.uniform(30.0, 45.0), 1),
                                                   round(rng.uniform(10.0, 12.0), 1)))
    return out


def place_events(net: Path, edges: tuple[str, ...], start_s_m: float, end_s_m: float, tier: str,
                 seed: str) -> tuple[Event, ...]:
    """The events of one route (``seed``: the route's own, e.g. '0:Town01_tiny_00'), in trigger order."""
    rng = random.Random(f"{seed}:events")
    plan = plan_route(net, edges)
    infos = {e.id: e for e in edge_infos(net)}
    sites = _sites(net, plan, start_s_m, end_s_m, infos, rng)
    chosen: list[Site] = []
    for _ in range(EVENTS_PER_TIER.get(tier, 0)):
        free = [s for s in sites if all(abs(s.at_s_m - c.at_s_m) >= SPACING_M for c in chosen)]
        kinds = sorted({s.kind for s in free} - ({"leader_brake"} & {c.kind for c in chosen}))
        if not kinds:
            break
        kind = rng.choice(kinds)
        chosen.append(rng.choice([s for s in free if s.kind == kind]))
    return tuple(s.event for s in sorted(chosen, key=lambda s: s.at_s_m))


def check_route_events(net: Path, edges: tuple[str, ...], start_s_m: float, end_s_m: float,
                       events: tuple[Event, ...]) -> str | None:
    """Why an event of a route cannot fire (its index and reason), None when every one can."""
    from sumo_scenarios.scenario import EgoSpec, Scenario, ScenarioError, check_against_net

    try:
        check_against_net(Scenario("route", ego=EgoSpec(route=edges), events=events), {e.id: e for e in edge_infos(net)})
    except ScenarioError as exc:
        return str(exc).split(": ", 1)[-1]
    plan = plan_route(net, edges)
    for i, ev in enumerate(events):
        at = trigger_s_m(net, plan, start_s_m, ev)
        if at is None:
            return f"events[{i}] ({ev.kind}): never fires on this route (its trigger is never reached)"
        if not start_s_m <= at <= end_s_m:
            return (f"events[{i}] ({ev.kind}): fires {at:.0f} m along the route, outside its span "
                    f"[{start_s_m:.0f}, {end_s_m:.0f}] m")
        if isinstance(ev, LeaderBrake) and start_s_m + 2 * EGO_LENGTH_M + ev.gap_m > plan.length_m:
            return f"events[{i}] (leader_brake): gap_m {ev.gap_m:g} leaves no room for the leader on the route"
    return None
