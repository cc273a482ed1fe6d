"""The ego's own motion: controls in, a kinematic bicycle model out (pure numpy, no SUMO).

State is kept at the box centre in the world frame (x east, y north, m; yaw ccw from +x, rad).
Steering follows CARLA's sign: ``steer`` +1 is full right, -1 full left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Control:
    steer: float = 0.0  # [-1, 1], + right (CARLA convention)
    throttle: float = 0.0  # [0, 1]
    brake: float = 0.0  # [0, 1]

    def clipped(self) -> "Control":
        return Control(min(1.0, max(-1.0, self.steer)), min(1.0, max(0.0, self.throttle)),
                       min(1.0, max(0.0, self.brake)))


@dataclass(frozen=True)
class EgoParams:
    """A mid-size car (about a Lincoln MKZ, CARLA's usual ego)."""

    length_m: float = 4.9
    width_m: float = 2.1
    wheelbase_m: float = 2.9
    max_steer_rad: float = 0.61  # 35 degrees at the front wheels
    max_steer_rate_radps: float = 3.0  # how fast the wheels can turn
    max_accel_mps2: float = 3.5  # full throttle at low speed
    max_brake_mps2: float = 8.0  # full brake
    drag_per_m: float = 0.0015  # aerodynamic drag: decel = drag_per_m * v^2
    rolling_mps2: float = 0.15  # rolling resistance
    max_speed_mps: float = 35.0


@dataclass(frozen=True)
class EgoMotion:
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steer_rad: float = 0.0  # front wheel angle, + left
    accel_mps2: float = 0.0


def bicycle_step(m: EgoMotion, control: Control, dt_s: float, p: EgoParams = EgoParams()) -> EgoMotion:
    """Advance the kinematic bicycle model (reference point: box centre) by ``dt_s``."""
    c = control.clipped()
    target = -c.steer * p.max_steer_rad  # CARLA's +steer (right) is a negative (clockwise) wheel angle
    dmax = p.max_steer_rate_radps * dt_s
    steer = m.steer_rad + min(dmax, max(-dmax, target - m.steer_rad))
    resist = p.rolling_mps2 + p.drag_per_m * m.speed_mps**2 if m.speed_mps > 0 else 0.0
    throttle_gain = max(0.0, 1.0 - m.speed_mps / p.max_speed_mps)
    accel = c.throttle * p.max_accel_mps2 * throttle_gain - c.brake * p.max_brake_mps2 - resist
    speed = max(0.0, m.speed_mps + accel * dt_s)
    v = 0.5 * (m.speed_mps + speed)
    lr = p.wheelbase_m / 2
    beta = math.atan(0.5 * math.tan(steer))  # slip angle at the centre
    yaw = m.yaw_rad + v / lr * math.sin(beta) * dt_s
    yaw_mid = 0.5 * (m.yaw_rad + yaw)
    x = m.x_m + v * math.cos(yaw_mid + beta) * dt_s
    y = m.y_m + v * math.sin(yaw_mid + beta) * dt_s
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return EgoMotion(x, y, yaw, speed, steer, (speed - m.speed_mps) / dt_s)
