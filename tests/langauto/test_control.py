"""BEVDriver's waypoint controller alone, on hand-made waypoints, and driving the bicycle model."""

import dataclasses
import math

import numpy as np
import pytest

from langauto.control import LMDRIVE_PID, PID, PIDConfig, WaypointController
from sumo_scenarios.ego import EgoMotion, bicycle_step


def _straight(speed_mps=5.0):
    return np.array([(speed_mps * 0.5 * k, 0.0) for k in range(1, 6)])


def _arc(radius_m, speed_mps=5.0, left=True):
    """5 waypoints 0.5 s apart on a circle through the ego, heading along x (ego frame, y left)."""
    a = np.array([speed_mps * 0.5 * k / radius_m for k in range(1, 6)])
    y = radius_m * (1 - np.cos(a))
    return np.column_stack([radius_m * np.sin(a), y if left else -y])


def test_defaults_are_lmdrive_gains_with_the_papers_window():
    cfg = PIDConfig()
    assert (cfg.turn_kp, cfg.turn_ki, cfg.turn_kd) == (1.25, 0.75, 0.3)
    assert (cfg.speed_kp, cfg.speed_ki, cfg.speed_kd) == (5.0, 0.5, 1.0)
    assert (cfg.turn_n, cfg.speed_n, LMDRIVE_PID.turn_n, LMDRIVE_PID.speed_n) == (20, 20, 40, 40)
    assert (cfg.brake_speed_mps, cfg.brake_ratio, cfg.clip_delta_mps, cfg.max_throttle) == (0.1, 1.1, 0.35, 0.75)


def test_straight_waypoints_from_standstill_drive_straight_on():
    ctl = WaypointController()
    c = ctl.step(_straight(), 0.0)
    assert c.steer == 0.0 and c.throttle > 0.0 and c.brake == 0.0
    assert ctl.last.desired_speed_mps == pytest.approx(5.0) and ctl.last.delta_mps == pytest.approx(0.35)
    assert c.throttle == 0.75  # 5.0 * 0.35 + ... clipped


def test_a_left_curve_steers_left_negative_as_carla():
    left, right = WaypointController(), WaypointController()
    cl, cr = left.step(_arc(15.0, left=True), 5.0), right.step(_arc(15.0, left=False), 5.0)
    assert cl.steer < 0.0 < cr.steer and cl.steer == pytest.approx(-cr.steer)
    assert left.last.angle < 0 and left.last.aim_xy[1] > 0  # aim to the left (y left), angle + right


def test_no_steering_wind_up_standing_still():
    ctl = WaypointController()
    assert ctl.step(_arc(10.0), 0.0).steer == 0.0
    assert ctl.step(_arc(10.0), 0.5).steer < 0.0


def test_stopped_waypoints_brake():
    ctl = WaypointController()
    c = ctl.step(np.array([(0.02, 0.0), (0.04, 0.0), (0.05, 0.0), (0.05, 0.0), (0.05, 0.0)]), 0.0)  # 0.04 m/s
    assert c.brake == 1.0 and c.throttle == 0.0
    assert ctl.step(np.zeros((5, 2)), 3.0).brake == 1.0  # all at the ego: desired 0


def test_faster_than_desired_brakes():
    ctl = WaypointController()
    assert ctl.step(_straight(5.0), 5.4).brake == 0.0  # 1.08 x desired
    c = ctl.step(_straight(5.0), 5.6)  # 1.12 x desired
    assert c.brake == 1.0 and c.throttle == 0.0


def test_max_speed_caps_the_desired_speed():
    free, capped = WaypointController(), WaypointController(PIDConfig(max_speed_mps=4.0))
    assert PIDConfig().max_speed_mps == 0.0  # no cap by default (LMDrive has none)
    free.step(_straight(10.0), 4.0)
    c = capped.step(_straight(10.0), 4.0)
    assert free.last.desired_speed_mps == pytest.approx(10.0) and capped.last.desired_speed_mps == 4.0
    assert c.throttle == 0.0 and c.brake == 0.0  # at the cap: no more throttle, not braking either
    assert capped.step(_straight(10.0), 4.5).brake == 1.0  # 1.125 x the capped speed
    assert capped.step(_straight(2.0), 1.0).throttle > 0.0  # below the cap nothing changes


def test_a_brake_flag_above_its_threshold_brakes():
    ctl = WaypointController()  # brake_flag_p 0.5
    go = ctl.step(_straight(5.0), 3.0, p_brake=0.4)
    assert go.brake == 0.0 and go.throttle > 0.0  # below the threshold: the waypoints decide
    stop = ctl.step(_straight(5.0), 3.0, p_brake=0.6)
    assert stop.brake == 1.0 and stop.throttle == 0.0 and ctl.last.brake
    assert WaypointController().step(_straight(5.0), 3.0, p_brake=None).brake == 0.0  # no flag: LMDrive's rules
    start = WaypointController().step(_straight(5.0), 0.2, p_brake=0.9)  # below 0.5 m/s: the waypoints decide
    assert start.brake == 0.0 and start.throttle > 0.0
    with pytest.raises(ValueError, match="p_brake"):
        ctl.step(_straight(5.0), 3.0, p_brake=float("nan"))
    with pytest.raises(ValueError, match="brake_flag_p"):
        PIDConfig(brake_flag_p=1.5)


def test_the_integral_is_the_mean_of_the_last_n_errors():
    pid = PID(0.0, 1.0, 0.0, n=20)
    assert [pid.step(1.0) for _ in range(5)][-1] == pytest.approx(5 / 20)
    assert [pid.step(1.0) for _ in range(15)][-1] == pytest.approx(1.0)
    assert pid.step(1.0) == pytest.approx(1.0)  # full window: stays the mean
    outs = [pid.step(0.0) for _ in range(20)]
    assert outs[9] == pytest.approx(10 / 20) and outs[-1] == 0.0  # forgotten after n samples
    wide = PID(0.0, 1.0, 0.0, n=40)
    assert [wide.step(1.0) for _ in range(20)][-1] == pytest.approx(0.5)
    d = PID(0.0, 0.0, 1.0, n=20)
    assert [d.step(e) for e in (1.0, 1.0, 3.0)] == [1.0, 0.0, 2.0]


def test_window_is_a_config_field():
    short, long_ = WaypointController(PIDConfig(turn_n=5)), WaypointController(PIDConfig(turn_n=40))
    for _ in range(5):
        s, lg = short.step(_arc(15.0), 5.0), long_.step(_arc(15.0), 5.0)
    assert abs(s.steer) > abs(lg.steer)  # the short window's integral fills faster


def test_deterministic_and_reset():
    rng = np.random.default_rng(3)
    seq = [(np.cumsum(rng.uniform(0.5, 3.0, (5, 2)) * [1, 0.2], axis=0), float(rng.uniform(0, 8))) for _ in range(30)]
    a, b = WaypointController(), WaypointController()
    run_a = [a.step(w, v) for w, v in seq]
    assert run_a == [b.step(w, v) for w, v in seq]
    a.reset()
    assert a.last is None and [a.step(w, v) for w, v in seq] == run_a


def test_config_rejects_unknown_keys_and_bad_values():
    assert PIDConfig.from_dict({"turn_n": 40}) == dataclasses.replace(PIDConfig(), turn_n=40)
    with pytest.raises(ValueError, match="turn_kpp"):
        PIDConfig.from_dict({"turn_kpp": 1.0})
    for bad in ({"turn_n": 0}, {"speed_n": 2.5}, {"turn_kp": "1"}, {"max_throttle": float("nan")},
                {"waypoint_dt_s": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PIDConfig(**bad)
    with pytest.raises(dataclasses.FrozenInstanceError):
        PIDConfig().turn_kp = 2.0


def test_bad_waypoints_raise():
    ctl = WaypointController()
    for wp in (np.zeros((1, 2)), np.zeros((5, 3)), np.full((5, 2), np.nan)):
        with pytest.raises(ValueError, match="waypoints"):
            ctl.step(wp, 1.0)


@pytest.mark.parametrize("ccw", [True, False])
def test_tracks_a_circle_with_the_bicycle_model(ccw):
    radius, speed, dt = 20.0, 5.0, 0.1
    sign = 1.0 if ccw else -1.0

    def waypoints(m):  # the next 5 points 0.5 s apart on the circle at 5 m/s, ego frame
        phi = math.atan2(m.y_m, m.x_m) + sign * speed * 0.5 * np.arange(1, 6) / radius
        dx, dy = radius * np.cos(phi) - m.x_m, radius * np.sin(phi) - m.y_m
        c, s = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
        return np.column_stack([c * dx + s * dy, -s * dx + c * dy])

    m, ctl = EgoMotion(radius, 0.0, sign * math.pi / 2, 0.0), WaypointController()
    radial, speeds, turned = [], [], 0.0
    for _ in range(100):  # 10 s from standstill
        phi0 = math.atan2(m.y_m, m.x_m)
        m = bicycle_step(m, ctl.step(waypoints(m), m.speed_mps), dt)
        turned += (math.atan2(m.y_m, m.x_m) - phi0 + math.pi) % (2 * math.pi) - math.pi
        radial.append(math.hypot(m.x_m, m.y_m) - radius)
        speeds.append(m.speed_mps)
    assert max(abs(e) for e in radial) < 0.3  # stays on the circle
    assert np.mean(speeds[50:]) == pytest.approx(speed, abs=0.25) and max(speeds) < 1.15 * speed
    assert sign * turned * radius == pytest.approx(speed * 10 - 5, abs=5)  # ~45 m along it (the first ~2 s speeding up)


def _circle_run(radius_m, speed_mps, cfg, seconds=6.0, dt=0.1, speeds=None):
    """Drive the bicycle model from standstill on a left circle with waypoints placed on it; the largest
    radial error after the first 2 s, m (``speeds``: a list that gets the speed of each of those steps)."""

    def waypoints(m):
        phi = math.atan2(m.y_m, m.x_m) + speed_mps * 0.5 * np.arange(1, 6) / radius_m
        dx, dy = radius_m * np.cos(phi) - m.x_m, radius_m * np.sin(phi) - m.y_m
        c, s = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
        return np.column_stack([c * dx + s * dy, -s * dx + c * dy])

    m, ctl, errors = EgoMotion(radius_m, 0.0, math.pi / 2, 0.0), WaypointController(cfg), []
    for k in range(int(seconds / dt)):
        m = bicycle_step(m, ctl.step(waypoints(m), m.speed_mps), dt)
        if k * dt >= 2.0:
            errors.append(abs(math.hypot(m.x_m, m.y_m) - radius_m))
            if speeds is not None:
                speeds.append(m.speed_mps)
    return max(errors)


def test_pursuit_holds_a_tight_bend_closer_than_lmdrives_turn_pid():
    # a 6 m bend at 4 m/s (a town junction's turn), exact waypoints: the ego model's wheel angle onto
    # the aim's circle keeps the car on it; LMDrive's turn PID, its gains set for CARLA's cars, lags
    # into it (both stay within half a metre: with exact waypoints neither leaves the lane)
    pursuit = _circle_run(6.0, 4.0, PIDConfig(turn_mode="pursuit"))
    pid = _circle_run(6.0, 4.0, PIDConfig())
    assert pursuit < 0.5 and pid < 0.5
    assert pid > 2 * pursuit


def test_pursuit_is_a_config_choice_that_rejects_unknown_modes():
    assert PIDConfig().turn_mode == "pid"  # LMDrive's, the default
    assert PIDConfig.from_dict({"turn_mode": "pursuit"}).turn_mode == "pursuit"
    with pytest.raises(ValueError, match="turn_mode"):
        PIDConfig(turn_mode="stanley")


def test_pursuit_aims_at_least_its_minimum_along_the_waypoints():
    # standing-start waypoints 0.3 m apart: the aim is 2.5 m along them, not the midpoint 0.45 m away
    wp = np.array([(0.3 * k, 0.0) for k in range(1, 6)])
    wp[:, 1] = 0.1 * wp[:, 0] ** 2  # bending left
    ctl = WaypointController(PIDConfig(turn_mode="pursuit"))
    ctl.step(wp, 1.0)
    assert ctl.last.aim_xy[0] == pytest.approx(wp[-1, 0], abs=1e-6)  # 1.5 m of polyline < 2.5: its end
    ctl.step(np.array([(1.0 * k, 0.0) for k in range(1, 6)]), 1.0)
    assert ctl.last.aim_xy == pytest.approx((2.5, 0.0))


def test_the_bend_speed_is_the_lateral_acceleration_on_the_waypoints_circle():
    from langauto.control import bend_speed
    from sumo_scenarios.ego import EgoParams

    cfg, params = PIDConfig(bend_lat_mps2=2.2), EgoParams()
    assert bend_speed(_straight(4.0), cfg, params) == math.inf
    assert bend_speed(np.zeros((5, 2)), cfg, params) == math.inf  # standing waypoints: no bend
    behind = np.array([(-1.0 - 0.05 * k, 0.3 * k) for k in range(5)])  # all behind the box centre: ignored
    assert bend_speed(behind, cfg, params) == math.inf
    # v = sqrt(a r) on about the bend's radius (the rear axle's circle to a point of it is not quite
    # the bend's own), and slower the tighter the bend
    speeds = [bend_speed(_arc(r, 4.0), cfg, params) for r in (6.0, 12.0, 30.0)]
    assert math.sqrt(2.2 * 6.0 * 0.5) < speeds[0] < math.sqrt(2.2 * 6.0 * 2.0)
    assert speeds[0] < speeds[1] < speeds[2]
    repeated = np.repeat(_arc(6.0, 4.0)[:3], [2, 2, 1], axis=0)  # repeated waypoints (zero-length segments)
    assert math.isfinite(bend_speed(repeated, cfg, params))


def test_the_bend_speed_slows_the_car_on_a_tight_bend():
    fast, slow = [], []
    _circle_run(6.0, 4.0, PIDConfig(), speeds=fast)
    _circle_run(6.0, 4.0, PIDConfig(bend_lat_mps2=2.2), speeds=slow)
    limit = math.sqrt(2.2 * 6.0)  # about 3.6 m/s on the 6 m circle
    assert np.mean(fast[-20:]) > limit + 0.2 and np.mean(slow[-20:]) < limit + 0.2
