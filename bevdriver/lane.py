"""A LiDAR lane head beside BEVDriver's waypoints (not the paper's; off unless asked for).

The tiny model's BEV tokens are 8-13 m blocks: they hardly carry where the car sits in its lane, so
its waypoints under-correct its own drift. The lane head reads the raw LiDAR of the new frame on a
fine raster around the car (the road's raised kerbs and its retro-reflective markings are plain
there) and says the car's offset from its lane's centre, its heading against the lane and whether
it is in a junction. The rule (:func:`lane_shift`) moves the predicted waypoints sideways onto the
lane it sees: ``-(offset_gain * offset + heading_gain * tan(heading) * x)`` at each waypoint's
distance ``x`` ahead, weighted by P(not in a junction) (a junction has no lane to keep; the model's
own waypoints turn there) and clipped to ``max_shift_m``; ``turn_gain`` (0: off) scales the waypoints' sideways offsets by
``1 + turn_gain`` in a junction, weighted by P(junction) (the model's turns run wide).

- the raster (:func:`lane_raster`): ``cell_m`` cells over x in [-behind_m, ahead_m) and y in
  [-side_m, side_m) of the ego frame; three channels per cell: the highest point's z + 1 (0 where
  the cell is empty), the brightest return's intensity, log(1 + the points in it);
- the net (:class:`LaneNet`): four stride-2 convolutions and an MLP to (offset_m, heading_rad,
  junction logit); ``bevdriver train-lane`` fits it on recorded frames (``bevdriver.train_lane``);
- a lane folder: ``lane.pt`` (the net's float32 state dict) and ``lane.json`` (its ``LaneConfig``
  and the figures of its training run).

Frames: ego frame, x forward, y left, z up, metres, origin on the road under the box centre (the
LiDAR's and the waypoints' frame, ``langauto.dataset``); offset and heading left positive, as the
recorder's ``route_offset_m`` / ``route_heading_rad``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from langauto import dataset as D
from sumo_scenarios.configs import check_numbers, from_known

HEADING_SCALE = 5.0  # the net predicts heading x this (radians to about metres at 5 m ahead)


@dataclass(frozen=True)
class LaneConfig:
    cell_m: float = 0.25  # raster cell
    ahead_m: float = 16.0  # raster extent ahead of the box centre
    behind_m: float = 4.0  # ... behind it
    side_m: float = 8.0  # ... to each side
    offset_gain: float = 0.7  # the rule: the share of the seen offset the waypoints are moved back by
    heading_gain: float = 0.7  # ... and of the seen heading error (times each waypoint's x)
    max_shift_m: float = 1.0  # no waypoint moves further sideways than this
    turn_gain: float = 0.0  # in a junction (by P(junction)) the waypoints' sideways offsets are scaled by 1 + this

    def __post_init__(self):
        check_numbers(self)
        for name in ("cell_m", "ahead_m", "side_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        for name in ("ahead_m", "behind_m", "side_m"):
            if abs(getattr(self, name) / self.cell_m - round(getattr(self, name) / self.cell_m)) > 1e-6:
                raise ValueError(f"{name}: expected a multiple of cell_m ({self.cell_m}), got {getattr(self, name)!r}")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows along x, columns along y) of the raster."""
        return (round((self.ahead_m + self.behind_m) / self.cell_m), round(2 * self.side_m / self.cell_m))

    @classmethod
    def from_dict(cls, d: dict) -> "LaneConfig":
        return from_known(cls, d, "LaneConfig")


@dataclass(frozen=True)
class LaneEstimate:
    offset_m: float  # the car's box centre from its lane's centre, left positive
    heading_rad: float  # its heading less the lane's, left positive
    p_junction: float  # P(in a junction)


def lane_raster(points: np.ndarray, cfg: LaneConfig) -> np.ndarray:
    """(P, 4) x, y, z, intensity (ego frame) -> (3, R, W) float32: max z + 1 (0: empty), max intensity,
    log(1 + count). Row 0 is the far edge ahead, column 0 the left edge."""
    rows, cols = cfg.shape
    pts = np.asarray(points, dtype=np.float32)
    x, y = pts[:, 0], pts[:, 1]
    inside = (x >= -cfg.behind_m) & (x < cfg.ahead_m) & (y >= -cfg.side_m) & (y < cfg.side_m)
    r = np.minimum(((cfg.ahead_m - x[inside]) / cfg.cell_m).astype(np.int64), rows - 1)
    c = np.minimum(((cfg.side_m - y[inside]) / cfg.cell_m).astype(np.int64), cols - 1)
    cell = r * cols + c
    out = np.zeros((3, rows * cols), np.float32)
    np.maximum.at(out[0], cell, np.clip(pts[inside, 2], -1.0, 2.0) + 1.0)
    np.maximum.at(out[1], cell, pts[inside, 3])
    out[2] = np.log1p(np.bincount(cell, minlength=rows * cols))
    return out.reshape(3, rows, cols)


class LaneNet(nn.Module):
    """(B, 3, R, W) raster -> (B, 3): offset_m, heading_rad * HEADING_SCALE, junction logit."""

    def __init__(self, cfg: LaneConfig = LaneConfig()):
        super().__init__()
        self.cfg = cfg
        widths = (3, 16, 32, 64, 64)
        layers = []
        for a, b in zip(widths, widths[1:]):
            layers += [nn.Conv2d(a, b, 3, 2, 1), nn.BatchNorm2d(b), nn.ReLU()]
        self.features = nn.Sequential(*layers)  # (B, 64, R/16, W/16), rounded up
        rows, cols = cfg.shape
        for _ in range(4):
            rows, cols = (rows + 1) // 2, (cols + 1) // 2
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(64 * rows * cols, 128), nn.ReLU(), nn.Linear(128, 3))

    def forward(self, raster: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(raster))  # (B, 3)

    @torch.inference_mode()
    def estimate(self, points: np.ndarray) -> LaneEstimate:
        """One frame's LiDAR points (P, 4) -> what the head sees (the net in eval mode)."""
        out = self(torch.from_numpy(lane_raster(points, self.cfg))[None])[0]
        return LaneEstimate(float(out[0]), float(out[1]) / HEADING_SCALE, float(torch.sigmoid(out[2])))


def lane_shift(waypoints: np.ndarray, seen: LaneEstimate, cfg: LaneConfig) -> np.ndarray:
    """(N, 2) ego-frame waypoints moved sideways onto the lane the head sees, and their sideways offsets
    scaled by ``1 + turn_gain`` in a junction (a new array)."""
    wp = np.array(waypoints, dtype=np.float64)
    dy = -(1.0 - seen.p_junction) * (cfg.offset_gain * seen.offset_m
                                     + cfg.heading_gain * math.tan(seen.heading_rad) * wp[:, 0])
    dy += seen.p_junction * cfg.turn_gain * wp[:, 1]
    wp[:, 1] += np.clip(dy, -cfg.max_shift_m, cfg.max_shift_m)
    return wp


def save_lane(net: LaneNet, folder: str | Path, run: dict | None = None) -> Path:
    """Write a lane folder (``lane.pt``, ``lane.json``); returns it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    torch.save({k: v.detach().clone() for k, v in net.state_dict().items()}, folder / "lane.pt")
    (folder / "lane.json").write_text(json.dumps({"config": dataclasses.asdict(net.cfg), **(run or {})}, indent=1))
    return folder


def load_lane(folder: str | Path, overrides: dict | None = None) -> LaneNet:
    """A lane folder's net in eval mode; ``overrides``: rule fields of LaneConfig to change (the gains, the
    clip), never the raster's, which the weights were fitted on."""
    folder = Path(folder)
    if not (folder / "lane.pt").is_file() or not (folder / "lane.json").is_file():
        raise ValueError(f"{folder}: not a lane folder (expected lane.pt and lane.json, from bevdriver train-lane)")
    meta = D.read_json(folder / "lane.json")
    raster_keys = ("cell_m", "ahead_m", "behind_m", "side_m")
    bad = sorted(set(overrides or {}) & set(raster_keys))
    if bad:
        raise ValueError(f"lane: {bad} set the raster the head was trained on; only the rule's fields may change")
    cfg = LaneConfig.from_dict({**meta.get("config", {}), **(overrides or {})})
    net = LaneNet(cfg)
    with D.reading(folder / "lane.pt"):
        net.load_state_dict(torch.load(folder / "lane.pt", map_location="cpu", weights_only=True))
    return net.eval()


def lane_hash(folder: str | Path) -> str:
    """16 hex digits of SHA-256 over a lane folder's lane.pt and its config: what the result rows name."""
    import hashlib

    folder = Path(folder)
    h = hashlib.sha256()
    with D.reading(folder / "lane.pt"):
        h.update((folder / "lane.pt").read_bytes())
    h.update(json.dumps(D.read_json(folder / "lane.json").get("config", {}), sort_keys=True).encode())
    return h.hexdigest()[:16]
