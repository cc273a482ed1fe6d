"""The LiDAR guard on hand-made point clouds (ego frame: x forward, y left, z up, m)."""

import math

import numpy as np
import pytest

from bevdriver.guard import GuardConfig, corridor_path, guard_limit, obstacle_arc_m, project

STRAIGHT = np.array([[2.0 * k, 0.0] for k in range(1, 6)])  # (5, 2) 4 m/s straight on


def ground(x0=3.0, x1=20.0, half_m=3.0, z_of=lambda x: 0.0 * x):
    """(P, 4) road returns on a grid, z from z_of(x)."""
    xs, ys = np.meshgrid(np.arange(x0, x1, 0.5), np.arange(-half_m, half_m + 1e-9, 0.5))
    xs, ys = xs.ravel(), ys.ravel()
    return np.stack([xs, ys, z_of(xs), np.full_like(xs, 0.3)], axis=1)


def box(x_m, y_m, length_m=4.5, width_m=1.8, z0_m=0.0, height_m=1.5, step_m=0.2):
    """(P, 4) returns from the near face and sides of a box whose rear face is at x_m."""
    ys = np.arange(y_m - width_m / 2, y_m + width_m / 2 + 1e-9, step_m)
    zs = np.arange(z0_m, z0_m + height_m + 1e-9, step_m)
    yy, zz = np.meshgrid(ys, zs)
    face = np.stack([np.full(yy.size, x_m), yy.ravel(), zz.ravel(), np.ones(yy.size)], axis=1)
    xs = np.arange(x_m, x_m + length_m, step_m)
    xx, zz = np.meshgrid(xs, zs)
    side = np.stack([xx.ravel(), np.full(xx.size, y_m - width_m / 2), zz.ravel(), np.ones(xx.size)], axis=1)
    return np.vstack([face, side])


def test_an_empty_road_sets_no_cap():
    assert guard_limit(ground(), STRAIGHT) == (math.inf, math.inf)
    assert guard_limit(np.zeros((0, 4)), STRAIGHT) == (math.inf, math.inf)


def test_a_car_ahead_caps_the_speed_to_stop_short_of_it():
    cfg = GuardConfig()
    cap, arc = guard_limit(np.vstack([ground(), box(9.0, 0.0)]), STRAIGHT, cfg)
    assert arc == pytest.approx(9.0)
    assert cap == pytest.approx(math.sqrt(2 * cfg.decel_mps2 * (9.0 - cfg.front_m - cfg.stop_gap_m)))
    cap, arc = guard_limit(box(3.5, 0.0), STRAIGHT, cfg)  # closer than the stop gap: stop
    assert cap == 0.0 and arc == pytest.approx(3.5)
    cap, _ = guard_limit(np.vstack([ground(), box(9.0, 0.0), box(6.0, 0.3, length_m=0.5, width_m=0.5,
                                                                   height_m=1.8)]), STRAIGHT, cfg)
    assert cap == pytest.approx(math.sqrt(2 * cfg.decel_mps2 * (6.0 - cfg.front_m - cfg.stop_gap_m)))  # the nearest


def test_kerbs_overhead_structures_stray_returns_and_cars_beside_the_corridor_pass():
    kerb = ground(half_m=1.0, z_of=lambda x: 0.15 + 0.0 * x)
    overhead = ground(x0=6.0, x1=8.0, half_m=2.0, z_of=lambda x: 4.5 + 0.0 * x)
    stray = np.array([[8.0, 0.0, 1.0, 0.5]])
    beside = box(6.0, 3.3)  # the next lane's car: its near side 2.4 m left of the centreline
    behind = box(-8.0, 0.0)  # a follower
    for pts in (kerb, overhead, stray, beside, behind):
        assert guard_limit(np.vstack([ground(), pts]), STRAIGHT) == (math.inf, math.inf)
    left_turn = np.array([[2.0, 0.2], [3.8, 0.9], [5.2, 2.2], [6.0, 3.8], [6.3, 5.6]])  # (5, 2) into that lane
    assert math.isfinite(guard_limit(np.vstack([ground(), beside]), left_turn)[1])


def test_a_ramp_is_ground_and_a_car_on_it_is_not():
    ramp = ground(z_of=lambda x: np.maximum(x - 5.0, 0.0) * 0.10)  # 10 % up from 5 m on
    assert guard_limit(ramp, STRAIGHT) == (math.inf, math.inf)
    car = box(12.0, 0.0, z0_m=0.7)  # standing on the ramp
    assert obstacle_arc_m(np.vstack([ramp, car]), STRAIGHT) == pytest.approx(12.0)


def test_the_corridor_runs_on_past_short_or_standing_waypoints():
    standing = np.zeros((5, 2))
    path = corridor_path(standing, 14.0)
    assert path.tolist() == [[0.0, 0.0], [14.0, 0.0]]
    short = np.array([[0.5 * k, 0.1 * k] for k in range(1, 6)])
    path = corridor_path(short, 14.0)
    s, dist = project(path[-1:], path)
    assert s[0] == pytest.approx(14.0) and dist[0] == pytest.approx(0.0)
    assert obstacle_arc_m(box(10.0, 1.0), short) == pytest.approx(10.0, abs=0.3)  # found along the run-on
    assert obstacle_arc_m(box(10.0, 0.0), standing) == pytest.approx(10.0)


def test_bad_settings_and_inputs_are_refused():
    with pytest.raises(ValueError, match="lookk"):
        GuardConfig.from_dict({"lookk": 3})
    for bad in ({"look_m": 0.0}, {"decel_mps2": -1.0}, {"min_points": 0}, {"min_points": 1.5},
                {"max_height_m": 0.3}, {"margin_m": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            GuardConfig(**bad)
    with pytest.raises(ValueError, match="lidar"):
        guard_limit(np.zeros((4, 2)), STRAIGHT)
    nan_rows = np.vstack([box(9.0, 0.0), [[np.nan, 0.0, 1.0, 0.0]]])
    assert obstacle_arc_m(nan_rows, STRAIGHT) == pytest.approx(9.0)  # a non-finite return is skipped
