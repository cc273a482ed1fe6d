"""Controllers: plain numpy (no simulator, no neural network), each tested alone.

- :func:`pure_pursuit` and :func:`speed_control`: the expert's and the baseline's path tracking.

Steering follows CARLA's sign (+ right); speeds in m/s; world frame for paths.
"""

from __future__ import annotations

import math

import numpy as np

from sumo_scenarios.ego import EgoParams


def pure_pursuit(ego, path_xy: np.ndarray, path_s: np.ndarray, s_m: float, lookahead_m: float,
                 params: EgoParams) -> float:
    """Steering (CARLA sign, + right) toward the path point ``lookahead_m`` ahead of ``s_m``.

    Pure pursuit about the rear axle (where a kinematic bicycle turns about), so the car's
    front does not cut the inside of tight corners.
    """
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    rx, ry = ego.x_m - c * params.wheelbase_m / 2, ego.y_m - s * params.wheelbase_m / 2  # rear axle
    target = min(s_m + lookahead_m, path_s[-1])
    tx, ty = np.interp(target, path_s, path_xy[:, 0]), np.interp(target, path_s, path_xy[:, 1])
    dx, dy = tx - rx, ty - ry
    lx, ly = c * dx + s * dy, -s * dx + c * dy  # rear-axle frame
    curvature = 2.0 * ly / max(lx * lx + ly * ly, 1e-3)
    # the model turns about the box centre with slip: tan(beta) = tan(delta) / 2, yaw rate v sin(beta) / (L/2)
    wheel = math.atan(2.0 * math.tan(math.asin(max(-1.0, min(1.0, curvature * params.wheelbase_m / 2)))))
    return -wheel / params.max_steer_rad


def speed_control(target_mps: float, speed_mps: float, params: EgoParams) -> tuple[float, float]:
    """(throttle, brake) for a speed target: proportional, braking up to about 5 m/s^2."""
    if target_mps <= 0.05 and speed_mps < 0.3:
        return 0.0, 1.0
    accel = (1.5 if target_mps >= speed_mps else 3.0) * (target_mps - speed_mps)  # brake harder than it speeds up
    if accel >= 0:
        return min(0.75, accel / params.max_accel_mps2 + 0.1 * target_mps / 10.0), 0.0
    return 0.0, min(1.0, -accel / params.max_brake_mps2)
