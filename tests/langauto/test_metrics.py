"""LB-1.0 scoring on hand-made episode logs: a straight 100 m route along +x, one fixture per case."""

import pytest

from langauto.episode import EpisodeLog, StepRecord
from langauto.metrics import PENALTY, evaluate, timeout_s

ROUTE = [(float(x), 0.0) for x in range(101)]  # 101 waypoints, 1 m apart


def log_of(xs, termination="completed", speed=5.0, per_step=None) -> EpisodeLog:
    """A log whose ego sits at x = xs[k] (y = 0) at step k; ``per_step`` maps step -> StepRecord fields."""
    per_step = per_step or {}
    steps = []
    for k, x in enumerate(xs):
        fields = dict(step=k + 1, x_m=float(x), y_m=0.0, speed_mps=speed, edge_id="a_b", on_road=True)
        fields.update(per_step.get(k, {}))
        steps.append(StepRecord(**fields))
    return EpisodeLog("r", "TownX", "tiny", 0, 1, 0.1, ROUTE, ["a_b"], [], [], steps, termination)


def drive(to_x=100.0, step_m=0.5):
    return [i * step_m for i in range(int(to_x / step_m) + 1)]


@pytest.fixture
def clean():
    return log_of(drive())


@pytest.fixture
def pedestrian_hit():
    return log_of(drive(), per_step={50: {"collisions": ({"kind": "pedestrian", "id": "ped3"},)}})


@pytest.fixture
def vehicle_hit_twice_within_5s():
    return log_of(drive(), per_step={50: {"collisions": ({"kind": "vehicle", "id": "bg1"},)}, 80: {"collisions": ({"kind": "vehicle", "id": "bg1"},)}})


@pytest.fixture
def vehicle_hit_twice_apart():
    return log_of(drive(), per_step={20: {"collisions": ({"kind": "vehicle", "id": "bg1"},)}, 150: {"collisions": ({"kind": "vehicle", "id": "bg1"},)}})


@pytest.fixture
def layout_and_red():
    return log_of(drive(), per_step={30: {"collisions": ({"kind": "static", "id": "road_edge"},)}, 60: {"red_lights": ("j1",)}})


def test_clean_route_scores_100(clean):
    r = evaluate(clean)
    assert (r.rc, r.is_, r.ds, r.status) == (100.0, 1.0, 100.0, "Completed")
    assert r.infractions == {} and r.off_route_pct == 0.0
    assert r.distance_m == pytest.approx(100.0)


def test_pedestrian_collision_halves_is(pedestrian_hit):
    r = evaluate(pedestrian_hit)
    assert r.infractions == {"collision_pedestrian": 1} and r.is_ == PENALTY["collision_pedestrian"] == 0.5
    assert r.ds == pytest.approx(50.0)
    assert r.per_km["collision_pedestrian"] == pytest.approx(10.0)  # one in 100 m


def test_same_actor_within_5s_counts_once(vehicle_hit_twice_within_5s):
    assert evaluate(vehicle_hit_twice_within_5s).infractions == {"collision_vehicle": 1}


def test_same_actor_after_5s_counts_twice(vehicle_hit_twice_apart):
    r = evaluate(vehicle_hit_twice_apart)
    assert r.infractions == {"collision_vehicle": 2} and r.is_ == pytest.approx(0.6 * 0.6)


def test_repeated_hits_count_every_5s_from_the_last_counted_one():
    hits = {k: {"collisions": ({"kind": "vehicle", "id": "car1"},)} for k in (0, 40, 80, 120, 160, 199)}  # every 4 s
    assert evaluate(log_of(drive(), per_step=hits)).infractions == {"collision_vehicle": 3}  # 0 s, 8 s, 16 s


def test_layout_and_red_light_multiply(layout_and_red):
    r = evaluate(layout_and_red)
    assert r.infractions == {"collision_layout": 1, "red_light": 1}
    assert r.is_ == pytest.approx(0.65 * 0.70) and r.ds == pytest.approx(100 * 0.65 * 0.70)


def test_timeout_freezes_route_completion():
    r = evaluate(log_of(drive(to_x=40.0), termination="timeout"))
    assert r.status == "Failed - timeout"
    # LB-1.0: the ego at x = 40 has crossed the forward planes of waypoints 0..39 (not 40's: strictly beyond)
    assert r.rc == pytest.approx(39.0)  # metres to waypoint 39 of the route's 100
    assert r.ds == pytest.approx(r.rc)


def test_route_completion_is_lb10s_forward_plane_rule_with_a_window():
    # beside the route counts (LB-1.0's RouteCompletionTest has no distance test: InRouteTest ends such a run)
    beside = log_of([0.0] + [50.0] * 5, termination="timeout", per_step={k: {"y_m": 20.0} for k in range(1, 6)})
    # but LB-1.0 looks 2 waypoints ahead per 0.05 s tick; our 0.1 s step is two ticks, so the current waypoint
    # moves at most 4 ahead per step: 5 steps from waypoint 0 reach waypoint 20 (20 m of the route's 100)
    assert evaluate(beside).rc == pytest.approx(20.0)
    behind = log_of([0.0, 30.0, 20.0], termination="timeout")  # backing off does not undo progress
    assert evaluate(behind).rc == pytest.approx(8.0)


def test_route_completion_weights_waypoints_by_distance():
    log = log_of([0.0, 3.5, 7.5], termination="timeout")
    log.waypoints = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (10.0, 0.0)]  # the last one 8 m on
    assert evaluate(log).rc == pytest.approx(100 * 2.0 / 10.0)


def test_a_failure_keeps_what_happened_before_it():
    hit = {30: {"collisions": ({"kind": "vehicle", "id": "bg1"},)}}
    for term in ("crash", "agent_timeout", "agent_died", "invalid_control", "agent_error"):
        r = evaluate(log_of(drive(to_x=40.0), termination=term, per_step=hit))
        assert r.rc == pytest.approx(39.0) and r.infractions == {"collision_vehicle": 1}
        assert r.ds == pytest.approx(39.0 * 0.6) and r.status.startswith("Failed - ")


def test_clamped_controls_are_counted():
    clamped = {k: {"sent": (3.0, 0.5, 0.0), "applied": (1.0, 0.5, 0.0)} for k in (5, 6, 7)}
    assert evaluate(log_of(drive(), per_step=clamped)).controls_clamped == 3


def test_instruction_following_per_family():
    timeline = [{"id": 10, "family": "Turn-03", "start_s_m": 10.0, "end_s_m": 40.0, "misleading": False},
                {"id": 34, "family": "Follow-01d", "start_s_m": 50.0, "end_s_m": 70.0, "misleading": False},
                {"id": 38, "family": "Follow-02", "start_s_m": 70.0, "end_s_m": 99.0, "misleading": False}]
    followed = log_of(drive())
    followed.timeline, followed.waypoint_s_m = timeline, [float(i) for i in range(101)]
    assert evaluate(followed).following == {"Follow-01": [1, 1], "Turn-03": [1, 1]}  # follow-the-road not counted
    # 3 m to the left where the lane change should have ended: not carried out
    missed = log_of(drive(), per_step={k: {"lateral_m": 3.0} for k in range(135, 150)})
    missed.timeline, missed.waypoint_s_m = timeline, [float(i) for i in range(101)]
    assert evaluate(missed).following == {"Follow-01": [1, 0], "Turn-03": [1, 1]}
    short = log_of(drive(to_x=30.0), termination="timeout")  # never got to the turn
    short.timeline, short.waypoint_s_m = timeline, [float(i) for i in range(101)]
    assert evaluate(short).following == {}


def test_off_route_scales_is():
    xs = drive()
    off = {k: {"edge_id": "x_y"} for k in range(100, 140)}  # 20 m of the 100 on another road
    r = evaluate(log_of(xs, per_step=off))
    assert r.off_route_pct == pytest.approx(20.0, abs=0.6)
    assert r.is_ == pytest.approx(1 - r.off_route_pct / 100)


def test_stop_sign_needs_a_stop_before_the_line():
    ran = log_of(drive())
    ran.stop_lines = [50]
    assert evaluate(ran).infractions == {"stop_sign": 1}
    stopped = log_of(drive(), per_step={k: {"speed_mps": 0.0} for k in (93, 94, 95)})  # x 46.5-47.5 m
    stopped.stop_lines = [50]
    assert evaluate(stopped).infractions == {}


def test_misleading_compliance():
    ok = log_of(drive(), per_step={k: {"misleading_index": 2} for k in range(40, 60)})
    acted = log_of(drive(), per_step={k: {"misleading_index": 3, "lateral_m": 2.5 if k > 50 else 0.0} for k in range(40, 60)})
    assert evaluate(ok).misleading_shown == 1 and evaluate(ok).misleading_complied == 1
    assert evaluate(acted).misleading_shown == 1 and evaluate(acted).misleading_complied == 0


def test_crash_and_deviation_statuses():
    crash = log_of(drive(10.0), termination="crash")
    crash.crash = "process died (exit code 3)"
    assert evaluate(crash).status == "Failed - crash: process died (exit code 3)"
    bad = log_of(drive(10.0), termination="invalid_control")
    bad.crash = "non-finite or non-float control (nan, 0.0, 0.0)"
    assert evaluate(bad).status == "Failed - invalid control: non-finite or non-float control (nan, 0.0, 0.0)"
    assert evaluate(log_of(drive(10.0), termination="route_deviation")).status == "Failed - route deviation"


def test_timeout_budget():
    assert timeout_s(100.0) == pytest.approx(85.0)


def test_log_round_trips_through_json(layout_and_red):
    import json

    back = EpisodeLog.from_dict(json.loads(json.dumps(layout_and_red.as_dict())))
    assert evaluate(back) == evaluate(layout_and_red)


def test_notices_are_counted_per_kind_with_contacts_with_the_actor_that_raised_them():
    from langauto.metrics import notices

    walker = {"kind": "pedestrian", "id": "w1", "ego_x_m": 0.0, "ego_y_m": 0.0, "ego_yaw_rad": 0.0}
    per = {2: {"events": ({"kind": "sudden_crossing", "actor": "w1"},)}, 7: {"collisions": (walker,)},
           20: {"events": ({"kind": "leader_brake", "actor": "lead"},)}}
    for k in (3, 4, 5):
        per.setdefault(k, {})["notice_id"] = 50  # pedestrians, one onset
    for k in (10, 11):
        per[k] = {"notice_id": 57}  # a red light: no actor
    for k in (21, 22):
        per[k] = {"notice_id": 52}  # the leader stops; never touched
    per[30] = {"notice_id": 50}  # a second onset of pedestrians (its actor is the leader's event: no contact)
    log = log_of([0.5 * k for k in range(40)], per_step=per)
    assert notices(log) == {"abrupt_stop": [1, 0], "light_red": [1, 0], "pedestrian": [2, 1]}
    assert evaluate(log).as_dict()["notices"] == notices(log)
    assert notices(log_of([0.5 * k for k in range(10)])) == {}


def test_fired_counts_each_scenario_event_kind_from_the_log():
    from langauto.metrics import fired

    per = {2: {"events": ({"kind": "sudden_crossing", "actor": "w1"},)},
           9: {"events": ({"kind": "cut_in", "actor": "c"}, {"kind": "sudden_crossing", "actor": "w2"})}}
    log = log_of([0.5 * k for k in range(20)], per_step=per)
    assert fired(log) == {"cut_in": 1, "sudden_crossing": 2}
    assert evaluate(log).as_dict()["fired"] == fired(log)
    assert fired(log_of([0.5 * k for k in range(10)])) == {}
