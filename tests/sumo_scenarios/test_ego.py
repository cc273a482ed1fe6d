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


def test_control_rejects_non_finite_and_non_real():
    import numpy as np
    import pytest

    for bad in (math.nan, math.inf, -math.inf, "0.5", None, True, 1j):
        with pytest.raises(ValueError, match="Control.steer"):
            Control(steer=bad)
    c = Control(np.float32(0.5), 1, np.float64(0.0))
    assert c == Control(0.5, 1.0, 0.0) and type(c.steer) is float and type(c.throttle) is float


def test_bicycle_step_reads_the_numbers_not_the_controls_methods():
    class Sneaky(Control):
        def clipped(self):
            raise AssertionError("bicycle_step must clamp with its own arithmetic")

    m = bicycle_step(EgoMotion(0.0, 0.0, 0.0, 5.0), Sneaky(steer=-4.0, throttle=7.0, brake=-1.0), 0.1)
    ref = bicycle_step(EgoMotion(0.0, 0.0, 0.0, 5.0), Control(steer=-1.0, throttle=1.0, brake=0.0), 0.1)
    assert m == ref


def _circle(speed_mps: float, steer: float = -1.0, seconds: float = 3.0):
    """Hold a speed (throttle balances resistance) at a steering input; returns the motions."""
    p = EgoParams()
    m = EgoMotion(0.0, 0.0, 0.0, speed_mps, steer_rad=-steer * p.max_steer_rad)
    out = []
    for _ in range(int(round(seconds / 0.1))):
        resist = p.rolling_mps2 + p.drag_per_m * m.speed_mps**2
        m = bicycle_step(m, Control(steer=steer, throttle=resist / (p.max_accel_mps2 * (1 - m.speed_mps / p.max_speed_mps))), 0.1)
        out.append(m)
    return out


def _yaw_rate(a: EgoMotion, b: EgoMotion) -> float:
    return ((b.yaw_rad - a.yaw_rad + math.pi) % (2 * math.pi) - math.pi) / 0.1


def test_full_lock_at_speed_stays_inside_the_friction_circle_and_understeers():
    p = EgoParams()
    ms = _circle(20.0)
    kinematic_r = (p.wheelbase_m / 2) / math.sin(math.atan(0.5 * math.tan(p.max_steer_rad)))  # 4.4 m at the centre
    for a, b in zip(ms, ms[1:]):
        v = 0.5 * (a.speed_mps + b.speed_mps)
        a_lat = v * abs(_yaw_rate(a, b))
        assert math.hypot(a_lat, b.accel_mps2) <= p.grip_mps2 + 1e-6
        assert a_lat > 0.95 * math.sqrt(p.grip_mps2**2 - b.accel_mps2**2)  # the grip that is left is used
    v = ms[-1].speed_mps
    radius = v / abs(_yaw_rate(ms[-2], ms[-1]))
    assert radius > 5 * kinematic_r and math.isclose(radius, v * v / p.grip_mps2, rel_tol=0.05)


def test_low_speed_turn_keeps_the_kinematic_radius():
    p = EgoParams()
    ms = _circle(3.0)
    kinematic_r = (p.wheelbase_m / 2) / math.sin(math.atan(0.5 * math.tan(p.max_steer_rad)))
    radius = ms[-1].speed_mps / abs(_yaw_rate(ms[-2], ms[-1]))
    assert math.isclose(radius, kinematic_r, rel_tol=1e-3)  # 3^2 / 4.4 = 2 m/s^2: well inside the circle


def test_braking_in_a_turn_leaves_less_lateral_grip():
    p = EgoParams()
    start = EgoMotion(0.0, 0.0, 0.0, 15.0, steer_rad=p.max_steer_rad)
    coast = bicycle_step(start, Control(steer=-1.0), 0.1)
    braked = bicycle_step(start, Control(steer=-1.0, brake=0.8), 0.1)
    lat = lambda b: 0.5 * (start.speed_mps + b.speed_mps) * abs(_yaw_rate(start, b))  # noqa: E731
    assert lat(braked) < lat(coast)
    assert math.isclose(lat(braked), math.sqrt(p.grip_mps2**2 - braked.accel_mps2**2), rel_tol=1e-6)
    full = bicycle_step(start, Control(steer=-1.0, brake=1.0), 0.1)
    assert math.isclose(full.accel_mps2, -p.grip_mps2) and abs(full.yaw_rad) < 1e-9  # all grip to the brake
