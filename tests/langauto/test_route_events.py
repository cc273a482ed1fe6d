"""Scenario events along the benchmark routes: placed by the seeded rule, in the route files, refused
where they cannot fire, and fired in the World for whoever drives (or not, with --scenarios off)."""

import dataclasses
import json
import math

import pytest

from langauto.route_events import BLOCKED_ROOM_M, EVENTS_PER_TIER, KINDS, SPACING_M, check_route_events, event_label, place_events, \
    trigger_s_m
from langauto.routes import Route, default_route_file, generate, load_routes, save_routes
from sumo_scenarios.scenario import BlockedLane, CutIn, LeaderBrake, RedLightRunner, SuddenCrossing
from towns import resolve_net
from towns.routing import passing_spans, plan_route


def committed(tier):
    return load_routes(default_route_file(tier))


def test_committed_routes_carry_events_of_every_kind_within_their_span():
    labels = set()
    for tier in EVENTS_PER_TIER:
        routes = committed(tier)
        with_events = [r for r in routes if r.events]
        assert len(with_events) >= 0.8 * len(routes)  # most routes have a place for one
        for r in routes:
            assert len(r.events) <= EVENTS_PER_TIER[tier]
            net = resolve_net(r.town).net
            plan = plan_route(net, r.edges)
            at = [trigger_s_m(net, plan, r.start_s_m, ev) for ev in r.events]
            assert all(r.start_s_m < a < r.end_s_m for a in at)  # each fires inside the route's span
            assert all(b - a >= SPACING_M for a, b in zip(at, at[1:]))  # in trigger order, spaced
            assert sum(isinstance(ev, LeaderBrake) for ev in r.events) <= 1
            spans = passing_spans(net, plan)
            for ev, a in zip(r.events, at):  # a blocked lane: where the lane beside has room to pass it
                if isinstance(ev, BlockedLane):
                    assert any(lo + BLOCKED_ROOM_M <= a <= hi - BLOCKED_ROOM_M for lo, hi, _off in spans)
            labels |= {event_label(ev) for ev in r.events}
    assert labels == set(KINDS)


def test_events_are_drawn_from_the_seed_and_leave_the_routes_as_they_were():
    a, b = generate("Town03", "short", 3, 7), generate("Town03", "short", 3, 7)
    assert a == b and any(r.events for r in a)
    other = generate("Town03", "short", 3, 8)
    assert [r.events for r in other] != [r.events for r in a]
    r = a[0]
    again = place_events(resolve_net("Town03").net, r.edges, r.start_s_m, r.end_s_m, "short", "7:" + r.id)
    assert again == r.events
    none = place_events(resolve_net("Town03").net, r.edges, r.start_s_m, r.end_s_m, "scenario", "7:" + r.id)
    assert none == ()  # a tier without events


def test_route_files_keep_events_and_refuse_ones_that_cannot_fire(tmp_path):
    r = next(r for r in committed("short") if any(isinstance(ev, SuddenCrossing) for ev in r.events))
    path = save_routes([r], tmp_path / "ok.json")
    assert load_routes(path) == [r]
    d = json.loads(path.read_text())[0]
    assert all("kind" in ev for ev in d["events"])
    net = resolve_net(r.town).net
    far = max((e for e in load_routes(default_route_file("long")) if e.town == r.town), key=lambda e: e.length_m)
    off_route = next(e for e in far.edges if e not in r.edges and not set(e.split("_")) & {x for y in r.edges
                                                                                          for x in y.split("_")})
    cases = {
        "never fires": SuddenCrossing(off_route, 5.0, "pedestrian", 10.0, 1.5),
        "an edge of ego.route": CutIn(off_route, 5.0, 8.0),
        "outside its span": LeaderBrake(gap_m=150.0, trigger_time_s=30.0),
        "an edge id of the network": RedLightRunner("no_such_edge"),
    }
    for why, ev in cases.items():
        bad = dataclasses.replace(r, events=(ev,))
        assert check_route_events(net, bad.edges, bad.start_s_m, bad.end_s_m, bad.events) is not None
        save_routes([bad], tmp_path / "bad.json")
        with pytest.raises(ValueError, match=f"route {r.id}: .*") as exc:
            load_routes(tmp_path / "bad.json")
        assert "\n" not in str(exc.value)
    d["events"] = [{"kind": "meteor_strike"}]
    (tmp_path / "kind.json").write_text(json.dumps([d]))
    with pytest.raises(ValueError, match=r"route .*events\[0\]\.kind"):
        load_routes(tmp_path / "kind.json")
    d["events"] = {"kind": "cut_in"}
    (tmp_path / "list.json").write_text(json.dumps([d]))
    with pytest.raises(ValueError, match="'events' must be a list"):
        load_routes(tmp_path / "list.json")


def test_a_route_without_events_writes_none():
    r = committed("tiny")[0]
    plain = dataclasses.replace(r, events=())
    assert "events" not in plain.as_dict() and Route.from_dict(plain.as_dict()) == plain


@pytest.mark.sumo
@pytest.mark.slow
def test_events_fire_for_the_expert_on_the_routes_and_not_with_scenarios_off(tmp_path):
    from langauto.runner import RunConfig, run_benchmark

    with_events = [r for r in committed("tiny") if r.events]
    blocked = next(r for r in with_events if any(isinstance(ev, BlockedLane) for ev in r.events))
    routes = [next(r for r in with_events if r is not blocked), blocked]  # a blocked lane fires at the start
    on = run_benchmark(routes, RunConfig(), tmp_path / "on", progress=False)
    off = run_benchmark(routes, RunConfig(scenarios=False), tmp_path / "off", progress=False)
    for r, a, b in zip(routes, on, off):
        assert a["scenarios"] == "on" and b["scenarios"] == "off"
        assert sum(a["fired"].values()) == len(r.events) and b["fired"] == {}
        assert set(a["fired"]) == {ev.kind for ev in r.events}
    assert on[1]["status"] == "Completed" and not on[1]["infractions"]  # the expert passed the broken-down car
    with pytest.raises(ValueError, match="differs in scenarios"):
        run_benchmark(routes, RunConfig(), tmp_path / "off", progress=False)
    # a folder written before the events (its config.json has no 'scenarios') resumes as off
    cfg = json.loads((tmp_path / "off" / "config.json").read_text())
    del cfg["run"]["scenarios"]
    (tmp_path / "off" / "config.json").write_text(json.dumps(cfg))
    assert run_benchmark(routes, RunConfig(scenarios=False), tmp_path / "off", progress=False) == off


@pytest.mark.sumo
def test_a_leader_stands_its_gap_ahead_of_the_ego_in_its_lane():
    import libsumo

    from langauto.runner import RunConfig, scenario_for
    from sumo_scenarios.ego import Control
    from sumo_scenarios.sim import World

    route = next(r for r in committed("long") if any(isinstance(ev, LeaderBrake) for ev in r.events))
    gap = next(ev.gap_m for ev in route.events if isinstance(ev, LeaderBrake))
    with World(scenario_for(route, 0, RunConfig(traffic_scale=0.0, pedestrians=0)), route=route.edges,
               start_s_m=route.start_s_m) as world:
        world.start()
        st = world.step(Control(brake=1.0))
        x, y = libsumo.vehicle.getPosition("leader0")  # its front bumper
        front = (st.ego.x_m + 2.45 * math.cos(st.ego.yaw_rad), st.ego.y_m + 2.45 * math.sin(st.ego.yaw_rad))
        assert math.hypot(x - front[0], y - front[1]) - 4.6 == pytest.approx(gap, abs=1.0)  # to its rear
        edge = libsumo.vehicle.getRoadID("leader0")
        lanes = {s.lane_index for s in world.plan.steps if s.kind == "lane" and s.edge_id == edge}
        assert libsumo.vehicle.getLaneIndex("leader0") in lanes  # the ego's lane there
