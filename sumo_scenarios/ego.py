"""The ego's own motion: controls in, a kinematic bicycle model with a friction circle out (pure numpy, no SUMO).

State is kept at the box centre in the world frame (x east, y north, m; yaw ccw from +x, rad).
Steering follows CARLA's sign: ``steer`` +1 is full right, -1 full left.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Control:
    steer: float = 0.0  # [-1, 1], + right (CARLA convention)
    throttle: float = 0.0  # [0, 1]
    brake: float = 0.0  # [0, 1]

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ValueError(f"Control.{f.name}: expected a real number, got {type(v).__name__} {v!r}")
            if not math.isfinite(v):
                raise ValueError(f"Control.{f.name}: expected a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))  # numpy scalars and ints become plain floats

    def clipped(self) -> "Control":
        return Control(*_clamped(self.steer, self.throttle, self.brake))


def _clamped(steer: float, throttle: float, brake: float) -> tuple[float, float, float]:
    """steer into [-1, 1], throttle and brake into [0, 1]."""
    return min(1.0, max(-1.0, steer)), min(1.0, max(0.0, throttle)), min(1.0, max(0.0, brake))


G_MPS2 = 9.81  # standard gravity


@dataclass(frozen=True)
class EgoParams:
    """A mid-size car (about a Lincoln MKZ, CARLA's usual ego)."""

    length_m: float = 4.9
    width_m: float = 2.1
    wheelbase_m: float = 2.9
    max_steer_rad: float = 0.61  # 35 degrees at the front wheels
    max_steer_rate_radps: float = 3.0  # how fast the wheels can turn
    max_accel_mps2: float = 3.5  # full throttle at low speed
    max_brake_mps2: float = 8.0  # full brake (the friction circle caps it at friction_mu * g)
    drag_per_m: float = 0.0015  # aerodynamic drag: decel = drag_per_m * v^2
    rolling_mps2: float = 0.15  # rolling resistance
    max_speed_mps: float = 35.0
    friction_mu: float = 0.8  # tyre-road friction (dry asphalt): |a_total| <= friction_mu * G_MPS2 = 7.85 m/s^2

    @property
    def grip_mps2(self) -> float:
        """Radius of the friction circle, m/s^2."""
        return self.friction_mu * G_MPS2


@dataclass(frozen=True)
class EgoMotion:
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steer_rad: float = 0.0  # front wheel angle, + left
    accel_mps2: float = 0.0


def bicycle_step(m: EgoMotion, control: Control, dt_s: float, p: EgoParams = EgoParams()) -> EgoMotion:
    """Advance the kinematic bicycle model (reference point: box centre) by ``dt_s``.

    Grip is a friction circle of radius ``p.grip_mps2``: the longitudinal acceleration is served first
    (capped at the radius), the lateral one (speed x yaw rate) gets what is left,
    sqrt(grip^2 - a_lon^2). A turn tighter than that at speed understeers: the yaw rate and the slip
    angle are capped, so the path is wider than the wheels' kinematic radius.
    """
    steer_cmd, throttle, brake = _clamped(float(control.steer), float(control.throttle), float(control.brake))
    target = -steer_cmd * p.max_steer_rad  # CARLA's +steer (right) is a negative (clockwise) wheel angle
    dmax = p.max_steer_rate_radps * dt_s
    steer = m.steer_rad + min(dmax, max(-dmax, target - m.steer_rad))
    resist = p.rolling_mps2 + p.drag_per_m * m.speed_mps**2 if m.speed_mps > 0 else 0.0
    throttle_gain = max(0.0, 1.0 - m.speed_mps / p.max_speed_mps)
    grip = p.grip_mps2
    accel = throttle * p.max_accel_mps2 * throttle_gain - brake * p.max_brake_mps2 - resist
    accel = min(grip, max(-grip, accel))
    speed = max(0.0, m.speed_mps + accel * dt_s)
    a_lon = (speed - m.speed_mps) / dt_s  # what the tyres actually transmit (a stop ends the braking)
    v = 0.5 * (m.speed_mps + speed)
    lr = p.wheelbase_m / 2
    beta = math.atan(0.5 * math.tan(steer))  # kinematic slip angle at the centre
    if v > 1e-6:
        lat_max = math.sqrt(max(0.0, grip * grip - a_lon * a_lon))  # what the circle leaves for turning
        sin_cap = min(1.0, lat_max * lr / (v * v))  # a_lat = v * yaw_rate = v^2 sin(beta) / lr
        if abs(math.sin(beta)) > sin_cap:
            beta = math.copysign(math.asin(sin_cap), beta)  # understeer
    yaw = m.yaw_rad + v / lr * math.sin(beta) * dt_s
    yaw_mid = 0.5 * (m.yaw_rad + yaw)
    x = m.x_m + v * math.cos(yaw_mid + beta) * dt_s
    y = m.y_m + v * math.sin(yaw_mid + beta) * dt_s
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return EgoMotion(x, y, yaw, speed, steer, a_lon)
