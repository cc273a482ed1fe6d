"""The bicycle model alone: no SUMO, a bare vehicle stepped for a few seconds."""

import math

from sumo_scenarios.ego import Control, EgoMotion, EgoParams, bicycle_step


def drive(control: Control, seconds: float, start: EgoMotion = EgoMotion(0.0, 0.0, 0.0, 0.0)) -> EgoMotion:
    m = start
    for _ in range(int(round(seconds / 0.1))):
        m = bicycle_step(m, control, 0.1)
    return m


def test_straight_throttle_accelerates_along_heading():
    m = drive(Control(throttle=1.0), 2.0)
    assert 5.0 < m.speed_mps < 7.1  # at most 3.5 m/s^2
    assert m.x_m > 5.0 and abs(m.y_m) < 1e-9 and m.yaw_rad == 0.0


def test_brake_stops_and_never_reverses():
    m = drive(Control(brake=1.0), 3.0, EgoMotion(0.0, 0.0, 0.0, 10.0))
    assert m.speed_mps == 0.0
    x = m.x_m
    m = drive(Control(brake=1.0), 1.0, m)
    assert m.x_m == x


def test_steer_sign_follows_carla_positive_is_right():
    right = drive(Control(steer=0.5, throttle=0.5), 3.0, EgoMotion(0.0, 0.0, 0.0, 5.0))
    left = drive(Control(steer=-0.5, throttle=0.5), 3.0, EgoMotion(0.0, 0.0, 0.0, 5.0))
    assert right.y_m < -1.0 and right.yaw_rad < 0
    assert left.y_m > 1.0 and left.yaw_rad > 0
    assert math.isclose(right.y_m, -left.y_m, rel_tol=1e-9)


def test_full_lock_circle_radius_matches_geometry():
    p = EgoParams()
    m = drive(Control(steer=-1.0), 1.0, EgoMotion(0.0, 0.0, 0.0, 3.0))  # let the wheels reach full lock
    assert math.isclose(m.steer_rad, p.max_steer_rad, rel_tol=1e-6)
    yaw0 = m.yaw_rad
    m2 = bicycle_step(m, Control(steer=-1.0, throttle=0.0), 0.1)
    # yaw rate of the centre-referenced model: v / (L/2) * sin(atan(tan(delta) / 2))
    expected = 0.5 * (m.speed_mps + m2.speed_mps) / (p.wheelbase_m / 2) * math.sin(
        math.atan(0.5 * math.tan(p.max_steer_rad)))
    assert math.isclose((m2.yaw_rad - yaw0) / 0.1, expected, rel_tol=1e-6)


def test_controls_are_clipped():
    c = Control(steer=3.0, throttle=-1.0, brake=2.0).clipped()
    assert c == Control(1.0, 0.0, 1.0)
