"""The expert's junction and gap rules on hand-made world states (no SUMO): a straight route east
along y = 0 with a junction from 40 m to 55 m."""

import math

import numpy as np
import pytest

from langauto.agents import Observation, RouteInfo, RoutePlan
from langauto.agents.expert import ExpertAgent
from sumo_scenarios.state import Actor, EgoState, WorldState
from towns.routing import Centreline

XY = np.stack([np.arange(0.0, 201.0), np.zeros(201)], axis=1)  # (201, 2)
PLAN = RoutePlan("r", 190.0, Centreline(XY, XY[:, 0].copy()), 5.0, 195.0, ((40.0, 55.0),))


def ego_at(x: float, speed: float) -> EgoState:
    return EgoState(x, 0.0, 0.0, speed, 0.0, 0.0, 4.9, 2.1, "a_b", 0, x, True)


def act(agent: ExpertAgent, ego: EgoState, *actors: Actor):
    st = WorldState(0, 0.0, ego, tuple(actors), (), (), (), (), ())
    return agent.act(Observation(0, 0.0, ego.speed_mps, "", state=st))


def fresh(x: float) -> ExpertAgent:
    agent = ExpertAgent()
    agent.reset(RouteInfo("Town01", "ClearNoon", "", PLAN))
    agent.progress.s_m = x
    return agent


def car(x, y, yaw, speed) -> Actor:
    return Actor("bg1.0", "vehicle", x, y, yaw, speed, 4.5, 1.8)


def test_waits_at_the_junction_for_crossing_traffic_and_goes_when_it_has_passed():
    coming = car(47.0, -20.0, math.pi / 2, 8.0)  # from the right, 20 m away: in the box within 3 s
    assert act(fresh(36.0), ego_at(36.0, 4.0), coming).brake > 0.3
    gone = car(47.0, 20.0, math.pi / 2, 8.0)  # the same car, past the junction
    c = act(fresh(33.0), ego_at(33.0, 4.0), gone)
    assert c.brake == 0.0 and c.throttle > 0.0


def test_does_not_enter_a_junction_whose_exit_is_blocked():
    queue = car(60.0, 0.0, 0.0, 0.0)  # standing just past the junction's end
    assert act(fresh(36.0), ego_at(36.0, 4.0), queue).brake > 0.3


def test_inside_the_junction_it_clears_the_box_instead_of_stopping_for_predicted_crossers():
    coming = car(52.0, -12.0, math.pi / 2, 8.0)
    c = act(fresh(46.0), ego_at(46.0, 4.0), coming)
    assert c.brake == 0.0


def test_a_follower_in_the_next_lane_does_not_stop_it():
    beside_behind = car(16.0, 2.5, 0.0, 9.0)  # overtaking on the left, its centre behind ours
    c = act(fresh(20.0), ego_at(20.0, 6.0), beside_behind)
    assert c.brake == 0.0


def test_a_standing_car_ahead_in_the_lane_stops_it():
    assert act(fresh(20.0), ego_at(20.0, 6.0), car(28.0, 0.0, 0.0, 0.0)).brake > 0.3


# a route that moves one lane left (3.5 m) between 40 m and 55 m, no junction
_Y = 1.75 * (1.0 - np.cos(np.pi * np.clip((np.arange(0.0, 201.0) - 40.0) / 15.0, 0.0, 1.0)))  # smooth
CHANGE = RoutePlan("c", 190.0, Centreline(np.stack([np.arange(0.0, 201.0), _Y], axis=1), np.arange(0.0, 201.0)), 5.0, 195.0,
                   lane_change_spans_m=((40.0, 55.0),))


def changer(x: float) -> ExpertAgent:
    agent = ExpertAgent()
    agent.reset(RouteInfo("Town06", "ClearNoon", "", CHANGE))
    agent.progress.s_m = x
    return agent


def test_it_starts_a_lane_change_only_into_a_free_lane():
    assert act(changer(37.0), ego_at(37.0, 4.0)).brake == 0.0  # nobody there: on it goes
    standing = car(58.0, 3.5, 0.0, 0.0)  # stopped in the target lane just past the change
    assert act(changer(37.0), ego_at(37.0, 4.0), standing).brake > 0.3  # waits in its own lane
    closing = car(33.0, 3.5, 0.0, 12.0)  # beside it in the target lane, faster: there within 3 s
    assert act(changer(37.0), ego_at(37.0, 4.0), closing).brake > 0.3
    gone = car(90.0, 3.5, 0.0, 12.0)  # far ahead and faster: not in the way
    assert act(changer(37.0), ego_at(37.0, 4.0), gone).brake == 0.0


def test_half_way_across_it_does_not_stop_for_a_predicted_car():
    coming = car(30.0, 3.5, 0.0, 12.0)  # would reach our path, but is not in it now
    c = act(changer(48.0), EgoState(48.0, 2.0, 0.2, 4.0, 0.0, 0.0, 4.9, 2.1, "a_b", 0, 48.0, True), coming)
    assert c.brake == 0.0


def test_inside_the_junction_it_stops_only_for_a_walker_on_its_path_now():
    def walker(x, y, speed):
        return Actor("p1", "pedestrian", x, y, math.pi / 2, speed, 0.5, 0.5)

    coming = walker(52.0, -3.0, 1.3)  # about to step onto the exit crossing: it clears the box first
    assert act(fresh(46.0), ego_at(46.0, 4.0), coming).brake == 0.0
    on_it = walker(52.0, 0.3, 1.3)  # on the path right ahead
    assert act(fresh(46.0), ego_at(46.0, 4.0), on_it).brake > 0.3


def test_a_walker_already_inside_its_footprint_does_not_hold_it_forever():
    stuck = Actor("p1", "pedestrian", 46.8, 0.3, math.pi / 2, 0.0, 0.5, 0.5)  # SUMO walked it into our box
    assert act(fresh(46.0), ego_at(46.0, 0.0), stuck).brake == 0.0  # it drives off: standing deadlocks both
    ahead = Actor("p1", "pedestrian", 50.0, 0.3, math.pi / 2, 0.0, 0.5, 0.5)  # in front of the bumper
    assert act(fresh(46.0), ego_at(46.0, 0.0), ahead).brake > 0.3


def test_it_passes_a_walker_beside_its_path_at_walking_pace():
    from langauto.agents.expert import WALKER_PASS_MPS

    beside = Actor("p1", "pedestrian", 18.0, 1.8, math.pi / 2, 0.0, 0.5, 0.5)  # at the lane's edge, 8 m ahead
    assert act(fresh(10.0), ego_at(10.0, 6.0), beside).brake > 0.0  # SUMO's walkers step out without looking
    assert act(fresh(10.0), ego_at(10.0, WALKER_PASS_MPS - 0.5), beside).throttle > 0.0  # it does not stop
    kerb = Actor("p1", "pedestrian", 18.0, 3.0, math.pi / 2, 0.0, 0.5, 0.5)  # on the sidewalk
    assert act(fresh(10.0), ego_at(10.0, 6.0), kerb).throttle > 0.0


def _turn_plan(radius_m: float, step_deg: float) -> RoutePlan:
    """East 30 m, a left quarter circle of ``radius_m`` drawn as chords of ``step_deg``, north 30 m; points
    1 m apart."""
    a = np.radians(np.arange(-90.0, 0.0 + 1e-9, step_deg))
    arc = np.stack([30.0 + radius_m * np.cos(a), radius_m + radius_m * np.sin(a)], axis=1)
    xy = np.concatenate([np.stack([np.arange(0.0, 30.0), np.zeros(30)], axis=1), arc,
                         np.stack([np.full(30, 30.0 + radius_m), radius_m + np.arange(1.0, 31.0)], axis=1)])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    s1 = np.arange(0.0, s[-1], 1.0)  # points 1 m apart along the chords, as the route planner gives them
    xy1 = np.stack([np.interp(s1, s, xy[:, 0]), np.interp(s1, s, xy[:, 1])], axis=1)
    return RoutePlan("r", float(s1[-1]), Centreline(xy1, s1), 0.0, float(s1[-1]) - 1.0, ())


def test_curve_speed_follows_the_bend_not_the_kinks_of_its_chords():
    """A junction's centreline is a few chords: a 10 m radius drawn in 30-degree kinks is taken at the
    radius's speed (sqrt(2.2 * 10) = 4.7 m/s; the kinks alone read as a 1.0 m radius, 1.5 m/s)."""
    for radius, step, want in ((10.0, 30.0, math.sqrt(22.0)), (10.0, 3.0, math.sqrt(22.0)), (4.0, 3.0, math.sqrt(8.8))):
        agent = ExpertAgent()
        agent.reset(RouteInfo("Town01", "ClearNoon", "", _turn_plan(radius, step)))
        got = agent._curve_limit(20.0)
        assert abs(got - want) / want < 0.2, (radius, step, got, want)


def test_the_bend_speed_holds_until_the_box_is_out_of_the_bend():
    """With its centre just past a tight bend's end the car is still turning (its heading lags the path):
    looking only ahead, the limit rose mid-turn and the front swung into the oncoming lane at the exit."""
    agent = ExpertAgent()
    agent.reset(RouteInfo("Town01", "ClearNoon", "", _turn_plan(4.0, 3.0)))  # the arc: s 30 to 36.3
    assert agent._curve_limit(37.5) < 1.2 * math.sqrt(8.8)
    assert agent._curve_limit(45.0) == math.inf  # out of it


def test_in_a_bend_it_aims_into_the_bend():
    """The car runs wide of pure pursuit's arc in bends: the aim point moves toward the inside."""
    import langauto.agents.expert as ex

    plan = _turn_plan(10.0, 3.0)  # a left bend from 30 m on
    steers = []
    for gain in (0.0, ex.LEAD_GAIN):
        old, ex.LEAD_GAIN = ex.LEAD_GAIN, gain
        try:
            agent = ExpertAgent()
            agent.reset(RouteInfo("Town01", "ClearNoon", "", plan))
            agent.progress.s_m = 29.0
            steers.append(act(agent, EgoState(29.0, 0.0, 0.0, 4.0, 0.0, 0.0, 4.9, 2.1, "a_b", 0, 29.0, True)).steer)
        finally:
            ex.LEAD_GAIN = old
    assert agent._signed_curvature(35.0) == pytest.approx(0.1, rel=0.1)  # + left, 1 / 10 m
    assert steers[1] < steers[0] < 0.0  # CARLA's sign: left is negative, and more of it


def test_a_car_on_the_road_above_or_below_does_not_stop_it():
    ego = EgoState(10.0, 0.0, 0.0, 6.0, 0.0, 0.0, 4.9, 2.1, "tun_s_tun_n", 0, 10.0, True, -6.0)  # in a tunnel
    above = Actor("bg1.0", "vehicle", 18.0, 0.0, math.pi / 2, 0.0, 4.5, 1.8, 0.0)  # standing on the avenue
    same = Actor("bg1.0", "vehicle", 18.0, 0.0, math.pi / 2, 0.0, 4.5, 1.8, -6.0)
    assert act(fresh(10.0), ego, above).brake == 0.0
    assert act(fresh(10.0), ego, same).brake > 0.3


def _kinked_corner() -> RoutePlan:
    """East 30 m, then a left corner drawn as chords whose heading jumps 28, 65, 10 and 30 degrees (Town04's
    north terminal), then straight on; points 1 m apart, the corner a junction."""
    heads = [0.0] * 30 + [28.0] * 3 + [93.0] * 3 + [103.0] * 3 + [133.0] * 33
    xy = [(0.0, 0.0)]
    for h in heads:
        x, y = xy[-1]
        xy.append((x + math.cos(math.radians(h)), y + math.sin(math.radians(h))))
    xy = np.array(xy)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return RoutePlan("k", float(s[-1]), Centreline(xy, s), 5.0, float(s[-1]) - 3.0, ((28.0, 44.0),))


def _outside_overshoot_m(plan: RoutePlan) -> float:
    """Drive the expert through ``plan`` on the bicycle model; the most it strays right of the centreline."""
    from sumo_scenarios.ego import EgoMotion, EgoParams, bicycle_step

    agent, p = ExpertAgent(), EgoParams()
    agent.reset(RouteInfo("Town01", "ClearNoon", "", plan))
    m, pts, worst = EgoMotion(5.0, 0.0, 0.0, 4.0), plan.centreline.xy, 0.0
    for k in range(150):
        ego = EgoState(m.x_m, m.y_m, m.yaw_rad, m.speed_mps, 0.0, m.steer_rad, p.length_m, p.width_m, "a_b", 0, 0.0, True)
        st = WorldState(k, k * 0.1, ego, (), (), (), (), (), ())
        m = bicycle_step(m, agent.act(Observation(k, k * 0.1, m.speed_mps, "", state=st)), 0.1, p)
        i = min(int(np.argmin(np.hypot(pts[:, 0] - m.x_m, pts[:, 1] - m.y_m))), len(pts) - 2)
        (tx, ty), (dx, dy) = pts[i + 1] - pts[i], (m.x_m - pts[i][0], m.y_m - pts[i][1])
        worst = max(worst, -(tx * dy - ty * dx) / math.hypot(tx, ty))
    return worst


def test_it_steers_a_smoothed_path_through_a_junctions_kinked_centreline(monkeypatch):
    """The car cannot follow a 65-degree kink within its turning circle: on the raw chords it overshot
    onto the outside kerb; steering along the averaged path it turns in earlier."""
    import langauto.agents.expert as ex

    smoothed = _outside_overshoot_m(_kinked_corner())
    monkeypatch.setattr(ex, "SMOOTH_HALF_WINDOW", 0)
    monkeypatch.setattr(ex, "SMOOTH_HALF_WINDOW_TIGHT", 0)
    raw = _outside_overshoot_m(_kinked_corner())
    assert smoothed < 0.35 < raw, (smoothed, raw)


def test_a_free_plan_speeds_up_to_its_limit_along_the_centreline():
    from langauto.agents.expert import ExpertPlan, plan_positions

    pos = plan_positions(ExpertPlan(10.0, 5.0, 6.5, 6.5, math.inf), PLAN.centreline, 2.5)
    assert pos.shape == (50, 2) and np.allclose(pos[:, 1], 0.0)
    # 1 s from 5 to 6.5 m/s at 1.5 m/s^2: 0.1 x (5.15 + 5.30 + ... + 6.50) = 5.825 m; then 4 s at 6.5: 26 m
    assert pos[9, 0] == pytest.approx(10.0 + 5.825) and pos[-1, 0] == pytest.approx(10.0 + 5.825 + 26.0)


def test_the_plan_stops_where_the_expert_stops():
    from langauto.agents.expert import ExpertPlan, plan_positions

    short = plan_positions(ExpertPlan(10.0, 5.0, 5.0, 6.5, 6.0), PLAN.centreline, 2.5)  # to stop 6 m ahead
    assert np.all(np.diff(short[:, 0]) >= 0.0) and short[:, 0].max() <= 16.0 + 1e-9
    assert short[-1, 0] == pytest.approx(16.0, abs=0.05)  # it gets there, and stays


@pytest.mark.parametrize("why", ["red light", "standing leader"])
def test_standing_for_a_red_light_or_a_leader_its_plan_collapses_onto_the_car(why):
    from sumo_scenarios.state import TrafficLight

    from langauto.agents.expert import plan_positions

    agent = fresh(20.0)
    ego = ego_at(20.0, 0.0)
    if why == "red light":  # its front 1.2 m short of the stop line
        st = WorldState(0, 0.0, ego, (), (TrafficLight("j1", "red", 1.2),), (), (), (), ())
    else:  # a car standing 6 m ahead, bumper to bumper 1.3 m
        st = WorldState(0, 0.0, ego, (car(26.0, 0.0, 0.0, 0.0),), (), (), (), (), ())
    c = agent.act(Observation(0, 0.0, 0.0, "", state=st))
    plan = agent.last_plan
    assert c.brake > 0.3 and plan.target_mps == 0.0 and plan.stop_ahead_m == 0.0
    pos = plan_positions(plan, PLAN.centreline, agent.decel_mps2)
    assert np.abs(pos[:, 0] - 20.0).max() < 1e-9  # every position is where the car stands
    moving = fresh(20.0)
    moving.act(Observation(0, 0.0, 6.0, "", state=WorldState(0, 0.0, ego_at(20.0, 6.0), (), (), (), (), (), ())))
    assert plan_positions(moving.last_plan, PLAN.centreline, 2.5)[-1, 0] > 45.0  # on a free road it drives on


# a straight two-lane road east, no junction: the lane beside ours is 3.5 m to the left all along
PASSABLE = RoutePlan("p", 190.0, Centreline(XY, XY[:, 0].copy()), 5.0, 195.0, passing_spans_m=((0.0, 200.0, 3.5),))


def _wait_behind(plan: RoutePlan, blocker: Actor, *others: Actor, seconds: float = 6.0):
    """The expert standing at x = 40 m behind ``blocker`` for ``seconds``: its (control, target speed) per step
    and the agent."""
    agent = ExpertAgent()
    agent.reset(RouteInfo("Town03", "ClearNoon", "", plan))
    agent.progress.s_m = 40.0
    controls = []
    for _ in range(int(seconds / 0.1)):
        c = act(agent, ego_at(40.0, 0.0), blocker, *others)
        controls.append((c, agent.last_plan.target_mps))
    return controls, agent


def test_a_car_standing_in_its_lane_is_passed_in_the_lane_beside_once_it_has_stood_5_s():
    from langauto.agents.expert import PASS_AFTER_S

    broken = car(48.0, 0.0, 0.0, 0.0)  # 3.3 m ahead of our bumper: it stands behind it
    controls, agent = _wait_behind(PASSABLE, broken)
    waited = int(PASS_AFTER_S / 0.1)
    assert all(target == 0.0 for _c, target in controls[:waited - 1])  # it waits behind it first
    c, target = controls[-1]
    assert agent.passing is not None and target > 3.0 and c.throttle > 0.0 and c.brake == 0.0
    beside = agent.path.xy[np.searchsorted(agent.path.s_m, 48.0)]  # the pass runs in the next lane's centre
    assert beside[1] == pytest.approx(3.5, abs=0.01)
    back = agent.path.xy[np.searchsorted(agent.path.s_m, 100.0)]  # and comes back to its own lane after it
    assert back[1] == pytest.approx(0.0, abs=0.01)


def test_no_pass_without_a_lane_beside_nor_into_a_lane_with_a_car_coming():
    broken = car(48.0, 0.0, 0.0, 0.0)
    controls, agent = _wait_behind(PLAN.__class__(**{**PASSABLE.__dict__, "passing_spans_m": ()}), broken)
    assert agent.passing is None and controls[-1][1] == 0.0
    coming = Actor("bg2.0", "vehicle", 20.0, 3.5, 0.0, 10.0, 4.5, 1.8)  # in the lane beside, from behind
    controls, agent = _wait_behind(PASSABLE, broken, coming)
    assert agent.passing is None and controls[-1][1] == 0.0
    queue = car(48.0, 0.0, 0.0, 0.0)  # standing just before a junction: a queue, not a blocker
    controls, agent = _wait_behind(PLAN.__class__(**{**PASSABLE.__dict__, "junction_spans_m": ((55.0, 70.0),)}), queue)
    assert agent.passing is None
