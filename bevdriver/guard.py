"""A LiDAR guard beside BEVDriver's controller (not the paper's; off unless asked for).

The committed tiny model never learned the longitudinal decision: its waypoints ask for the same
speed whatever stands ahead, so it drives into stopped cars and walkers. The guard reads the raw
LiDAR points of the new frame (no learned part) and caps the controller's desired speed so that the
car stops ``stop_gap_m`` short of the first obstacle in the corridor the waypoints sweep:

- the corridor: the waypoints' polyline from the ego's box centre, run on straight along its last
  segment to at least ``look_m`` past the front bumper (straight ahead when the waypoints stand
  still), ``half_width_m + margin_m`` to each side;
- the ground along it: in ``bin_m`` slices from the front bumper on, the lowest point of each slice,
  allowed to rise at most ``ground_slope`` per metre from the last slice's (a ramp is ground, the
  bottom of a car's body is not); a slice with no points keeps the last one's;
- an obstacle: at least ``min_points`` points of one slice between ``min_height_m`` and
  ``max_height_m`` above its ground (a kerb is lower, a bridge or a light's mast arm higher);
- the cap: sqrt(2 ``decel_mps2`` gap), gap = the nearest obstacle point's arc length - ``front_m``
  - ``stop_gap_m`` (0 at or under the gap): the speed the car can still brake from in time.

Frames: ego frame, x forward, y left, z up, metres, origin on the road under the box centre (the
LiDAR's and the waypoints' frame, ``langauto.dataset``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sumo_scenarios.configs import check_numbers, from_known


@dataclass(frozen=True)
class GuardConfig:
    half_width_m: float = 1.05  # the ego's half width
    margin_m: float = 0.3  # added to each side of the corridor
    front_m: float = 2.45  # box centre to front bumper
    look_m: float = 12.0  # the corridor reaches at least this far past the front bumper
    bin_m: float = 1.0  # ground slices along the corridor
    ground_slope: float = 0.15  # the ground may rise this much per metre (a 15 % ramp)
    min_height_m: float = 0.4  # an obstacle point is this far above its slice's ground (a kerb is 0.15)
    max_height_m: float = 2.2  # ... and at most this (the ego is 1.5 m tall; overhead is clear)
    min_points: int = 2  # points of one slice needed (one stray return does not stop the car)
    stop_gap_m: float = 1.5  # stop the front bumper this far short of the obstacle
    decel_mps2: float = 3.0  # the braking the cap plans with

    def __post_init__(self):
        check_numbers(self)
        for name in ("half_width_m", "look_m", "bin_m", "decel_mps2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if self.max_height_m <= self.min_height_m:
            raise ValueError(f"max_height_m: expected above min_height_m ({self.min_height_m}), "
                             f"got {self.max_height_m!r}")
        if isinstance(self.min_points, bool) or not isinstance(self.min_points, int) or self.min_points < 1:
            raise ValueError(f"min_points: expected an integer >= 1, got {self.min_points!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "GuardConfig":
        return from_known(cls, d, "GuardConfig")


def corridor_path(waypoints: np.ndarray, reach_m: float) -> np.ndarray:
    """(M, 2) the corridor's centreline: the box centre, the waypoints (K, 2), then straight on along the
    last segment (+x where they stand still) until its arc length is at least ``reach_m``."""
    path = np.vstack([np.zeros((1, 2)), np.asarray(waypoints, dtype=np.float64)])  # (K+1, 2)
    seg_len = np.linalg.norm(np.diff(path, axis=0), axis=1)  # (K,)
    moving = np.nonzero(seg_len > 1e-3)[0]
    if len(moving) == 0:
        return np.array([[0.0, 0.0], [reach_m, 0.0]])  # standing still: straight ahead
    last = moving[-1]
    u = (path[last + 1] - path[last]) / seg_len[last]  # (2,) the run-on direction
    rest = reach_m - float(seg_len.sum())
    return np.vstack([path, path[-1] + max(rest, 0.0) * u]) if rest > 0 else path


def project(points_xy: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(arc length (N,), distance (N,)) of each point (N, 2) to the nearest point of the polyline path
    (M, 2), both in metres."""
    a, b = path[:-1], path[1:]  # (S, 2) each
    seg = b - a  # (S, 2)
    seg_len = np.linalg.norm(seg, axis=1)  # (S,)
    keep = seg_len > 1e-6
    a, seg, seg_len = a[keep], seg[keep], seg_len[keep]
    arc0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])  # (S,) arc length at each segment's start
    rel = points_xy[:, None, :] - a[None]  # (N, S, 2)
    along = np.clip((rel * seg[None]).sum(-1) / seg_len[None], 0.0, seg_len[None])  # (N, S)
    foot = a[None] + along[..., None] * (seg / seg_len[:, None])[None]  # (N, S, 2)
    dist = np.linalg.norm(points_xy[:, None, :] - foot, axis=-1)  # (N, S)
    k = np.argmin(dist, axis=1)  # (N,)
    rows = np.arange(len(points_xy))
    return arc0[k] + along[rows, k], dist[rows, k]


def obstacle_arc_m(lidar: np.ndarray, waypoints: np.ndarray, cfg: GuardConfig = GuardConfig()) -> float:
    """The arc length along the corridor (m from the box centre) of the nearest obstacle point, inf
    when there is none. lidar (P, >=3) x, y, z (ego frame); waypoints (K, 2) ego frame."""
    pts = np.asarray(lidar, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"lidar: expected (P, 3+) x, y, z, got {pts.shape}")
    reach = cfg.front_m + cfg.look_m
    pts = pts[np.isfinite(pts[:, :3]).all(axis=1)]
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < reach + cfg.half_width_m + cfg.margin_m]  # (n, >=3) near enough
    if len(pts) == 0:
        return math.inf
    path = corridor_path(waypoints, reach)
    s, dist = project(pts[:, :2], path)  # (N,), (N,)
    inside = (dist <= cfg.half_width_m + cfg.margin_m) & (s >= cfg.front_m) & (s <= reach)
    s, z = s[inside], pts[inside, 2]
    if len(s) == 0:
        return math.inf
    slices = np.floor((s - cfg.front_m) / cfg.bin_m).astype(int)  # (n,) 0 at the front bumper
    ground, ground_s = 0.0, 0.0  # the road under the box centre is z = 0
    for b in np.unique(slices):  # nearest first
        here = slices == b
        centre_s = cfg.front_m + (b + 0.5) * cfg.bin_m
        ground = min(float(z[here].min()), ground + cfg.ground_slope * (centre_s - ground_s))
        ground_s = centre_s
        height = z[here] - ground
        hit = (height >= cfg.min_height_m) & (height <= cfg.max_height_m)
        if hit.sum() >= cfg.min_points:
            return float(s[here][hit].min())
    return math.inf


def guard_limit(lidar: np.ndarray, waypoints: np.ndarray, cfg: GuardConfig = GuardConfig()) -> tuple[float, float]:
    """(cap on the desired speed in m/s, inf: none; the obstacle's arc length in m, inf: none)."""
    arc = obstacle_arc_m(lidar, waypoints, cfg)
    if not math.isfinite(arc):
        return math.inf, math.inf
    gap = arc - cfg.front_m - cfg.stop_gap_m
    return math.sqrt(2.0 * cfg.decel_mps2 * max(gap, 0.0)), arc
