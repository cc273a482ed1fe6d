"""Controllers: plain numpy (no simulator, no neural network), each tested alone.

- :func:`pure_pursuit` and :func:`speed_control`: the expert's and the baseline's path tracking.
- :class:`WaypointController` (config :class:`PIDConfig`): BEVDriver's predicted waypoints (ego frame)
  to Control, with LMDrive's two PID controllers and rules.

Steering follows CARLA's sign (+ right); speeds in m/s; world frame for paths.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sumo_scenarios.configs import check_numbers, from_known
from sumo_scenarios.ego import Control, EgoParams


def pure_pursuit(ego, path_xy: np.ndarray, path_s: np.ndarray, s_m: float, lookahead_m: float,
                 params: EgoParams, offset_m: float = 0.0) -> float:
    """Steering (CARLA sign, + right) toward the path point ``lookahead_m`` ahead of ``s_m``, moved
    ``offset_m`` to the path's left (world frame, + left of the path's heading there).

    Pure pursuit about the rear axle (where a kinematic bicycle turns about), so the car's
    front does not cut the inside of tight corners.
    """
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    rx, ry = ego.x_m - c * params.wheelbase_m / 2, ego.y_m - s * params.wheelbase_m / 2  # rear axle
    target = min(s_m + lookahead_m, path_s[-1])
    tx, ty = np.interp(target, path_s, path_xy[:, 0]), np.interp(target, path_s, path_xy[:, 1])
    if offset_m:
        a = min(target + 0.5, path_s[-1]) - 1.0
        hx = np.interp(a + 1.0, path_s, path_xy[:, 0]) - np.interp(a, path_s, path_xy[:, 0])
        hy = np.interp(a + 1.0, path_s, path_xy[:, 1]) - np.interp(a, path_s, path_xy[:, 1])
        norm = math.hypot(hx, hy)
        if norm > 1e-6:
            tx, ty = tx - offset_m * hy / norm, ty + offset_m * hx / norm
    dx, dy = tx - rx, ty - ry
    return steer_to_point(c * dx + s * dy, -s * dx + c * dy, params)  # the target in the rear-axle frame


def steer_to_point(x_m: float, y_m: float, params: EgoParams) -> float:
    """Steering (CARLA sign, + right; not clipped: up to (pi / 2) / max_steer_rad) that drives the
    rear axle on the circle through a point at ``(x_m, y_m)`` of its own frame (x forward, y left).

    The ego model turns about the box centre with slip: tan(beta) = tan(delta) / 2, yaw rate
    v sin(beta) / (L/2); the circle's curvature is 2 y / (x^2 + y^2) (pure pursuit).
    """
    curvature = 2.0 * y_m / max(x_m * x_m + y_m * y_m, 1e-3)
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


# --- BEVDriver's waypoint-to-control (LMDrive's controller) ------------------------------------------------


@dataclass(frozen=True)
class PIDConfig:
    """LMDrive's two PID controllers and rules; the integral window is the BEVDriver paper's 20 (LMDrive: 40).

    A PID's integral is the mean of its last ``n`` errors (the window starts as ``n`` zeros), its
    derivative the difference of the last two errors, per control step.
    """

    turn_kp: float = 1.25
    turn_ki: float = 0.75
    turn_kd: float = 0.3
    turn_n: int = 20  # integral window, control steps
    speed_kp: float = 5.0
    speed_ki: float = 0.5
    speed_kd: float = 1.0
    speed_n: int = 20  # integral window, control steps
    waypoint_dt_s: float = 0.5  # time between predicted waypoints: desired speed = |wp0 - wp1| / dt
    brake_speed_mps: float = 0.1  # brake when the desired speed is below this
    brake_ratio: float = 1.1  # ... or when speed / desired speed is above this
    clip_delta_mps: float = 0.35  # the speed PID's error, desired - speed, is clipped to [0, this]
    max_throttle: float = 0.75
    still_speed_mps: float = 0.01  # below this the steering error is 0 (no integral wind-up standing still)
    max_speed_mps: float = 0.0  # the desired speed is capped here (0: no cap, LMDrive's)
    brake_flag_p: float = 0.5  # with a model's brake flag (not LMDrive's): brake when P(brake now) is above this
    brake_flag_min_speed_mps: float = 0.5  # ... at or above this speed only: it decides to stop, the waypoints hold it
    # pid: LMDrive's turn PID on the aim's bearing (its gains were set for CARLA's cars) | pursuit (not
    # LMDrive's): the wheel angle that puts the ego model on the circle through the aim point (pure
    # pursuit, as the expert steers), the aim at least pursuit_min_m along the waypoints
    turn_mode: str = "pid"
    pursuit_min_m: float = 2.5
    # not LMDrive's: the desired speed is capped at sqrt(this / curvature) of the circle the rear axle
    # drives to the aim and to the fourth waypoint (the expert slows for 2.2 m/s^2 in bends); 0: off
    bend_lat_mps2: float = 0.0

    def __post_init__(self):
        check_numbers(self, skip=("turn_mode",))
        if self.turn_mode not in ("pid", "pursuit"):
            raise ValueError(f"turn_mode: expected 'pid' or 'pursuit', got {self.turn_mode!r}")
        if self.brake_flag_p > 1:
            raise ValueError(f"brake_flag_p: expected a probability in [0, 1], got {self.brake_flag_p!r}")
        if self.waypoint_dt_s <= 0:
            raise ValueError(f"waypoint_dt_s: expected > 0, got {self.waypoint_dt_s!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "PIDConfig":
        return from_known(cls, d, "PIDConfig")


LMDRIVE_PID = PIDConfig(turn_n=40, speed_n=40)  # LMDrive's released controller


class PID:
    """One PID controller whose integral is the mean of the last ``n`` errors."""

    def __init__(self, kp: float, ki: float, kd: float, n: int):
        self.kp, self.ki, self.kd, self.n = kp, ki, kd, n
        self.reset()

    def reset(self) -> None:
        self._window: deque[float] = deque([0.0] * self.n, maxlen=self.n)

    def step(self, error: float) -> float:
        self._window.append(float(error))
        integral = sum(self._window) / self.n
        derivative = self._window[-1] - self._window[-2] if self.n >= 2 else 0.0
        return self.kp * error + self.ki * integral + self.kd * derivative


@dataclass(frozen=True)
class ControlTrace:
    """What the last :meth:`WaypointController.step` computed (for logs and plots)."""

    desired_speed_mps: float
    aim_xy: tuple[float, float]  # ego frame, m
    angle: float  # aim bearing, degrees / 90, + right
    delta_mps: float  # the speed PID's clipped error
    brake: bool


def _along(wp: np.ndarray, dist_m: float) -> np.ndarray:
    """The point ``dist_m`` along the polyline origin -> wp[0] -> ... (ego frame); the last waypoint where
    the polyline is shorter."""
    pts = np.vstack([np.zeros((1, 2)), wp])  # (K + 1, 2)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)  # (K,)
    s = np.concatenate([[0.0], np.cumsum(seg)])  # (K + 1,)
    if dist_m >= s[-1]:
        return pts[-1]
    i = int(np.searchsorted(s, dist_m, side="right")) - 1
    t = (dist_m - s[i]) / max(seg[i], 1e-9)
    return pts[i] + t * (pts[i + 1] - pts[i])


def _pursuit_aim(wp: np.ndarray, cfg: PIDConfig) -> np.ndarray:
    """Pursuit's aim (ego frame): the point ``max(pursuit_min_m, |(wp0 + wp1) / 2|)`` along the waypoints."""
    return _along(wp, max(cfg.pursuit_min_m, float(np.linalg.norm((wp[0] + wp[1]) / 2))))


def bend_speed(wp: np.ndarray, cfg: PIDConfig, params: EgoParams) -> float:
    """The speed (m/s) for ``cfg.bend_lat_mps2`` of lateral acceleration on the sharper of the two
    circles the rear axle would drive: to the point ``max(pursuit_min_m, |(wp0 + wp1) / 2|)`` along the
    waypoints (pursuit's aim, in either turn mode) and to the fourth waypoint. Only points ahead of
    the box centre count (ego frame); inf where none is, or where both circles are straight."""
    kappa = 0.0
    for x, y in (_pursuit_aim(wp, cfg), wp[min(3, len(wp) - 1)]):
        if x > 0:
            x = x + params.wheelbase_m / 2  # rear-axle frame
            kappa = max(kappa, abs(2.0 * y / (x * x + y * y)))
    return math.sqrt(cfg.bend_lat_mps2 / kappa) if kappa > 1e-6 else math.inf


class WaypointController:
    """BEVDriver's waypoints -> Control: a turn PID on the aim bearing and a speed PID (LMDrive's rules).

    ``step(waypoints, speed_mps, p_brake=None, speed_limit_mps=None)`` with waypoints (K >= 2, 2) in
    the ego frame (x forward, y left, m), ``waypoint_dt_s`` apart. desired speed = |wp0 - wp1| / dt;
    aim = (wp0 + wp1) / 2;
    angle = bearing of the aim in degrees / 90, + right (CARLA's steer sign; LMDrive computes
    degrees(pi/2 - atan2(forward, right)) / 90 in its own frame, the same for aims ahead);
    steer = clip(turn PID(angle), -1, 1) (``turn_mode="pursuit"``: the ego model's wheel angle onto the
    circle through the point ``max(pursuit_min_m, |aim|)`` along the waypoints, :func:`steer_to_point`);
    throttle = clip(speed PID(clip(desired - speed, 0, 0.35)), 0, 0.75); brake (full, throttle 0)
    when desired < 0.1 m/s or speed / desired > 1.1, or, given a
    model's ``p_brake`` = P(brake now) (the optional brake flag), when it is above ``brake_flag_p``
    while the car moves at ``brake_flag_min_speed_mps`` or more (standing, the waypoints decide).
    ``speed_limit_mps`` (a safety layer's cap, e.g. ``bevdriver.safety``) caps the desired speed like
    ``max_speed_mps``: 0 brakes; so does ``bend_lat_mps2`` > 0 (:func:`bend_speed`), through the same
    brake rule (faster than 1.1 x the capped speed: full brake). Stateful: ``reset()`` at the start of each route.
    """

    def __init__(self, cfg: PIDConfig = PIDConfig(), params: EgoParams = EgoParams()):
        self.cfg, self.params = cfg, params  # params: the ego model, for turn_mode "pursuit"
        self.turn = PID(cfg.turn_kp, cfg.turn_ki, cfg.turn_kd, cfg.turn_n)
        self.speed = PID(cfg.speed_kp, cfg.speed_ki, cfg.speed_kd, cfg.speed_n)
        self.last: ControlTrace | None = None

    def reset(self) -> None:
        self.turn.reset()
        self.speed.reset()
        self.last = None

    def step(self, waypoints: np.ndarray, speed_mps: float, p_brake: float | None = None,
             speed_limit_mps: float | None = None) -> Control:
        cfg = self.cfg
        wp = np.asarray(waypoints, dtype=np.float64)
        if wp.ndim != 2 or wp.shape[0] < 2 or wp.shape[1] != 2 or not np.all(np.isfinite(wp)):
            raise ValueError(f"waypoints: expected finite (K >= 2, 2), got {wp.shape}")
        speed = float(speed_mps)
        desired = float(np.linalg.norm(wp[0] - wp[1])) / cfg.waypoint_dt_s  # m/s
        if p_brake is not None and not math.isfinite(p_brake):
            raise ValueError(f"p_brake: expected a finite probability, got {p_brake!r}")
        if cfg.max_speed_mps > 0:
            desired = min(desired, cfg.max_speed_mps)
        if speed_limit_mps is not None:
            if math.isnan(speed_limit_mps) or speed_limit_mps < 0:
                raise ValueError(f"speed_limit_mps: expected a speed >= 0 (inf: none), got {speed_limit_mps!r}")
            desired = min(desired, float(speed_limit_mps))
        if cfg.bend_lat_mps2 > 0:
            desired = min(desired, bend_speed(wp, cfg, self.params))
        brake = desired < cfg.brake_speed_mps or desired <= 0.0 or speed / desired > cfg.brake_ratio
        if p_brake is not None and speed >= cfg.brake_flag_min_speed_mps:
            brake = brake or p_brake > cfg.brake_flag_p
        aim = _pursuit_aim(wp, cfg) if cfg.turn_mode == "pursuit" else (wp[0] + wp[1]) / 2.0  # (2,) ego frame
        angle = -math.degrees(math.atan2(aim[1], aim[0])) / 90.0  # + right: y is left in the ego frame
        if speed < cfg.still_speed_mps:
            angle = 0.0
        if cfg.turn_mode == "pursuit":  # standing still (angle 0), straight on
            steer = 0.0 if angle == 0.0 else steer_to_point(aim[0] + self.params.wheelbase_m / 2, aim[1], self.params)
        else:
            steer = self.turn.step(angle)
        steer = min(1.0, max(-1.0, steer))
        delta = min(cfg.clip_delta_mps, max(0.0, desired - speed))
        throttle = min(cfg.max_throttle, max(0.0, self.speed.step(delta)))
        if brake:
            throttle = 0.0
        self.last = ControlTrace(desired, (float(aim[0]), float(aim[1])), angle, delta, brake)
        return Control(steer=steer, throttle=throttle, brake=1.0 if brake else 0.0)
