"""InterFuser's safety layer beside BEVDriver (not the paper's; off unless a checkpoint has it).

BEVDriver drops its encoder's pre-training heads at inference; InterFuser, whose encoder it borrows,
keeps them and lets its controller check the waypoints against what they see. Here:

- ``SafetyHeads`` reads the frozen encoder's tokens of the new frame: the detection grid (the
  pre-training head's 20 x 20 x 7 layout, ``bevdriver.pretrain_heads.detection_grid``) and the road
  layout of the same cells (``ROAD_CLASSES``, the stage-1 road target's layout) from the BEV tokens,
  and from the light token the light state (``LIGHT_CLASSES``) and whether the ego is inside a
  junction. Trained on cached features with the recorder's labels (``bevdriver.train_safety``).
- ``speed_limit`` (plain numpy): objects (cells above ``occupied_p``) standing in, or predicted by
  their speed to enter, the corridor the waypoints sweep (the ego's width plus a margin) cap the
  desired speed to what stops the car ``stop_gap_m`` short of them at ``decel_mps2``; a red or yellow
  light predicted outside a junction stops it; waypoints that lead off the road (the ego's width
  along them reaching a cell predicted sidewalk or other above ``offroad_p``) cap it to what stops
  ``road_gap_m`` short of that cell, or to ``offroad_speed_mps`` where that is higher. The waypoint
  controller takes the cap (``WaypointController.step(..., speed_limit_mps=...)``).

Frames: ego frame, x forward, y left, metres, origin the ego's box centre (the waypoints' frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from bevdriver.config import LIGHT_CLASSES, ROAD_CLASSES, EncoderConfig
from bevdriver.pretrain_heads import DET_CHANNELS, DET_GRID, detection_grid, detection_loss, road_grid_logits
from sumo_scenarios.configs import check_numbers, from_known
from sumo_scenarios.sensors.labels import AHEAD_M, SIDE_M  # the detection grid's extent ahead and to each side
STOP_CLASSES = (LIGHT_CLASSES.index("red"), LIGHT_CLASSES.index("yellow"))
OFFROAD_CLASSES = (ROAD_CLASSES.index("other"), ROAD_CLASSES.index("sidewalk"))  # not to be driven on


class SafetyHeads(nn.Module):
    def __init__(self, enc: EncoderConfig):
        super().__init__()
        d, self.g = enc.d_model, enc.bev_grid
        block = DET_GRID // self.g
        self.detection = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, block ** 2 * DET_CHANNELS))
        self.meta = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, len(LIGHT_CLASSES) + 1))
        self.road = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, block ** 2 * len(ROAD_CLASSES)))

    def forward(self, tokens: torch.Tensor) -> dict:
        """tokens (B, G*G + 2, d) -> detection (B, 20, 20, 7), light_logits (B, 4), junction_logit (B,),
        road_logits (B, 4, 20, 20)."""
        g = self.g
        bev = tokens[:, :g * g].float()  # (B, G*G, d)
        det = detection_grid(self.detection(bev), g)  # (B, 20, 20, 7)
        road = road_grid_logits(self.road(bev), g)  # (B, 4, 20, 20)
        meta = self.meta(tokens[:, -2].float())  # (B, 5) from the light token
        return {"detection": det, "light_logits": meta[:, :-1], "junction_logit": meta[:, -1], "road_logits": road}


def p_offroad(road_logits: torch.Tensor) -> torch.Tensor:
    """(B, 4, 20, 20) road logits -> (B, 20, 20) P(the cell is not to be driven on: other or sidewalk)."""
    return torch.softmax(road_logits, 1)[:, list(OFFROAD_CLASSES)].sum(1)  # (B, 20, 20)


def safety_loss(out: dict, targets: dict) -> tuple[torch.Tensor, dict]:
    """targets: detection (B, 20, 20, 7), light (B,) LIGHT_CLASSES index, junction (B,) 0/1, road
    (B, 20, 20) ROAD_CLASSES index. Total = detection (occupancy by BCE, a calibrated P(occupied) for
    the rule's threshold, and the pre-training's box L1) + light CE + junction BCE + road CE."""
    parts = {"detection": detection_loss(out["detection"], targets["detection"], calibrated=True),
             "light": F.cross_entropy(out["light_logits"], targets["light"].long()),
             "junction": F.binary_cross_entropy_with_logits(out["junction_logit"], targets["junction"].float()),
             "road": F.cross_entropy(out["road_logits"], targets["road"].long())}
    return sum(parts.values()), {k: float(v.detach()) for k, v in parts.items()}


@dataclass(frozen=True)
class SafetyConfig:
    objects: bool = True  # cap the speed for objects in the corridor
    lights: bool = True  # stop for a predicted red / yellow light outside a junction
    road: bool = True  # cap the speed where the waypoints lead off the road
    occupied_p: float = 0.5  # a detection cell holds an object above this occupancy
    light_p: float = 0.5  # P(red) + P(yellow) above this is a stop
    junction_p: float = 0.5  # ... unless P(in a junction) is above this (it clears the box)
    half_width_m: float = 1.05  # the ego's half width
    front_m: float = 2.45  # box centre to front bumper
    margin_m: float = 0.5  # added to both half widths for the corridor
    stop_gap_m: float = 1.5  # stop this far short of an object
    decel_mps2: float = 3.0  # the braking the cap plans with
    horizon_s: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0)  # moving objects predicted straight on at these
    moving_mps: float = 0.5  # objects slower than this are standing: only t = 0 counts
    offroad_p: float = 0.5  # a cell is off the road above this P(other) + P(sidewalk)
    road_gap_m: float = 0.5  # stop the front bumper this far short of an off-road cell
    road_inset_m: float = 0.5  # the road check sweeps the ego's width less this each side (half a 1 m cell:
    # a cell is off the road by its majority, so its edge may lie half a cell beyond what it says)
    offroad_speed_mps: float = 0.0  # ... or drive on at this speed, where higher (0: stop)

    def __post_init__(self):
        h = self.horizon_s
        if not isinstance(h, (tuple, list)) or not h or any(
                isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0 for t in h):
            raise ValueError(f"horizon_s: expected a non-empty list of finite times >= 0 (s), got {h!r}")
        object.__setattr__(self, "horizon_s", tuple(float(t) for t in h))
        check_numbers(self, skip=("horizon_s",))
        for name in ("occupied_p", "light_p", "junction_p", "offroad_p"):
            if getattr(self, name) > 1:
                raise ValueError(f"{name}: expected a probability in [0, 1], got {getattr(self, name)!r}")
        if self.decel_mps2 <= 0:
            raise ValueError(f"decel_mps2: expected > 0, got {self.decel_mps2!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "SafetyConfig":
        return from_known(cls, d, "SafetyConfig")


def objects_of(det: np.ndarray, occupied_p: float) -> np.ndarray:
    """(20, 20, 7) grid -> (N, 6) objects: x, y (m), yaw (rad, relative), length, width (m), speed (m/s)."""
    rows, cols = np.nonzero(det[..., 0] > occupied_p)
    cell = det[rows, cols]  # (N, 7)
    x, y = AHEAD_M - rows - 0.5 + cell[:, 1], SIDE_M - cols - 0.5 + cell[:, 2]
    size = np.clip(cell[:, 4:6], 0.3, 20.0)  # (N, 2) length, width
    return np.stack([x, y, cell[:, 3], size[:, 0], size[:, 1], np.clip(cell[:, 6], 0.0, 40.0)], axis=1)


def speed_limit(det: np.ndarray, p_light: np.ndarray, p_junction: float, waypoints: np.ndarray,
                cfg: SafetyConfig = SafetyConfig(), offroad: np.ndarray | None = None) -> tuple[float, str]:
    """(cap on the desired speed in m/s, why: 'object', 'light', 'road' or '' for none (inf)).

    det (20, 20, 7) as SafetyHeads gives it, p_light (4,) over LIGHT_CLASSES, p_junction, waypoints
    (K, 2) ego frame 0.5 s apart (the corridor: origin -> waypoints), offroad (20, 20) P(a cell is not
    to be driven on) (``p_offroad``; None: no road check)."""
    if cfg.lights and float(p_light[list(STOP_CLASSES)].sum()) > cfg.light_p and p_junction <= cfg.junction_p:
        return 0.0, "light"
    path = np.vstack([np.zeros((1, 2)), np.asarray(waypoints, dtype=np.float64)])  # (K+1, 2)
    seg = np.diff(path, axis=0)  # (K, 2)
    seg_len = np.linalg.norm(seg, axis=1)  # (K,)
    if seg_len.sum() < 0.05:
        return math.inf, ""  # standing still by the waypoints: nothing to cap
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])  # (K+1,) arc length at each path point
    road = road_limit(offroad, path, arc, cfg) if cfg.road and offroad is not None else math.inf
    objects = object_limit(det, path, seg, seg_len, arc, cfg) if cfg.objects else math.inf
    if not math.isfinite(min(road, objects)):
        return math.inf, ""
    return (objects, "object") if objects <= road else (road, "road")


def road_limit(offroad: np.ndarray, path: np.ndarray, arc: np.ndarray, cfg: SafetyConfig, step_m: float = 0.5
               ) -> float:
    """The cap for the road (inf: none). offroad (20, 20) P(off the road) per detection cell; path (K+1, 2)
    ego frame m (origin, then the waypoints), arc (K+1,) arc length at each path point, as ``speed_limit``
    builds them. The ego's width less ``road_inset_m`` each side (points at most ``step_m`` apart
    across) is swept along the path
    from the front bumper on, every ``step_m``, out to where the front bumper is when the box centre
    has reached the last waypoint (run on straight along the path's last metre); the first point in a
    cell above ``offroad_p`` stops the car ``road_gap_m`` short of the step before it (or lets it on
    at ``offroad_speed_mps``). Points outside the grid are not known and pass."""
    def at(s_m: float) -> np.ndarray:  # (2,) the path's point at arc length s_m (clipped to it)
        return np.array([np.interp(s_m, arc, path[:, 0]), np.interp(s_m, arc, path[:, 1])])

    tail = path[-1] - at(max(arc[-1] - 1.0, 0.0))  # (2,) the last metre's chord: the run-on direction
    tail = tail / np.linalg.norm(tail)
    half_m = max(cfg.half_width_m - cfg.road_inset_m, 0.0)
    across_m = np.linspace(-half_m, half_m, max(3, math.ceil(2 * half_m / step_m) + 1))  # (n,) left of the path
    for s in np.arange(cfg.front_m, arc[-1] + cfg.front_m + 1e-9, step_m):
        if s <= arc[-1]:
            centre, ahead = at(s), at(min(s + 0.25, arc[-1])) - at(max(s - 0.25, 0.0))  # (2,), (2,)
            ahead = ahead / np.linalg.norm(ahead) if np.linalg.norm(ahead) > 1e-6 else tail
        else:
            centre, ahead = path[-1] + (s - arc[-1]) * tail, tail
        left = np.array([-ahead[1], ahead[0]])  # (2,) unit, left of the path
        for side in across_m:
            x, y = centre + side * left
            row, col = int(math.floor(AHEAD_M - x)), int(math.floor(SIDE_M - y))
            if 0 <= row < DET_GRID and 0 <= col < DET_GRID and offroad[row, col] > cfg.offroad_p:
                gap = s - step_m - cfg.front_m - cfg.road_gap_m  # the cell begins within a step before s
                return max(cfg.offroad_speed_mps, math.sqrt(2.0 * cfg.decel_mps2 * max(gap, 0.0)))
    return math.inf


def object_limit(det: np.ndarray, path: np.ndarray, seg: np.ndarray, seg_len: np.ndarray, arc: np.ndarray,
                 cfg: SafetyConfig) -> float:
    """The cap for the objects of the detection grid ``det`` (20, 20, 7) in the waypoints' corridor (inf:
    none); path and arc as for ``road_limit``, seg (K, 2) and seg_len (K,) the path's segments."""
    plan_t = np.arange(len(path)) * 0.5  # (K+1,) when the plan is at each point
    best = math.inf
    for x, y, yaw, length, width, speed in objects_of(det, cfg.occupied_p):
        if x <= 0.0:
            continue  # beside or behind the ego's centre: a follower (braking for it helps nobody)
        times = cfg.horizon_s if speed >= cfg.moving_mps else (0.0,)
        for t in times:
            px, py = x + speed * t * math.cos(yaw), y + speed * t * math.sin(yaw)
            s, lateral, heading = _project(path, seg, seg_len, arc, px, py)
            rel = yaw - heading
            half_along = abs(length / 2 * math.cos(rel)) + abs(width / 2 * math.sin(rel))
            half_across = abs(length / 2 * math.sin(rel)) + abs(width / 2 * math.cos(rel))
            if lateral > cfg.half_width_m + half_across + cfg.margin_m or s <= 0.0:
                continue
            if t > 0 and np.interp(t + 1.0, plan_t, arc) + cfg.front_m < s - half_along:
                continue  # the plan is not there by then (one second of slack)
            gap = s - half_along - cfg.front_m - cfg.stop_gap_m
            best = min(best, math.sqrt(2.0 * cfg.decel_mps2 * max(gap, 0.0)))
            break
    return best


def _project(path: np.ndarray, seg: np.ndarray, seg_len: np.ndarray, arc: np.ndarray, px: float, py: float
             ) -> tuple[float, float, float]:
    """(arc length, distance, heading) of the point of the corridor's centreline nearest (px, py); the
    last segment runs on straight (an object just past the plan's end is still ahead)."""
    best = (math.inf, math.inf, 0.0)
    for k in range(len(seg)):
        if seg_len[k] < 1e-6:
            continue
        u = seg[k] / seg_len[k]  # (2,)
        d = np.array([px, py]) - path[k]  # (2,)
        along = float(d @ u)
        along = max(0.0, along) if k == len(seg) - 1 else min(max(0.0, along), float(seg_len[k]))
        foot = path[k] + along * u
        dist = float(math.hypot(px - foot[0], py - foot[1]))
        if dist < best[1]:
            best = (float(arc[k] + along), dist, math.atan2(u[1], u[0]))
    return best
