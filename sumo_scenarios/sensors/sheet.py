"""A contact sheet of one sensor frame: cameras, semantic, depth, LiDAR from above, BEV and detection labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from sumo_scenarios.sensors.labels import AHEAD_M, GRID, SIDE_M
from sumo_scenarios.sensors.render import SensorFrame
from sumo_scenarios.sensors.semantic import colorize

ORDER = ("left", "front", "right", "rear")


def depth_image(depth_m: np.ndarray, far_m: float = 100.0) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8, near bright, log scale."""
    v = 1.0 - np.clip(np.log1p(depth_m) / np.log1p(far_m), 0.0, 1.0)
    return np.repeat((v * 255).astype(np.uint8)[..., None], 3, axis=2)


def lidar_image(points: np.ndarray, semantic: np.ndarray, size: int, range_m: float = 40.0) -> np.ndarray:
    """LiDAR seen from above, ego at the centre facing up, points coloured by class."""
    img = np.zeros((size, size, 3), dtype=np.uint8)
    scale = size / (2 * range_m)
    col = (size / 2 - points[:, 1] * scale).astype(int)
    row = (size / 2 - points[:, 0] * scale).astype(int)
    ok = (row >= 0) & (row < size) & (col >= 0) & (col < size)
    img[row[ok], col[ok]] = colorize(semantic[ok])
    c = size // 2
    img[c - 2:c + 3, c - 1:c + 2] = 255
    return img


def detection_image(grid: np.ndarray, size: int) -> np.ndarray:
    """The 20 x 20 detection grid: occupied cells bright, with a tick for each actor's heading."""
    cell = size // GRID
    img = Image.new("RGB", (cell * GRID, cell * GRID), (20, 20, 24))
    draw = ImageDraw.Draw(img)
    for r in range(GRID):
        for c in range(GRID):
            x0, y0 = c * cell, r * cell
            draw.rectangle([x0, y0, x0 + cell - 1, y0 + cell - 1], outline=(45, 45, 50))
            if grid[r, c, 0] > 0:
                draw.rectangle([x0 + 1, y0 + 1, x0 + cell - 2, y0 + cell - 2], fill=(0, 90, 220))
                yaw = grid[r, c, 3]
                cx, cy = x0 + cell / 2, y0 + cell / 2
                draw.line([cx, cy, cx - np.sin(yaw) * cell * 0.45, cy - np.cos(yaw) * cell * 0.45],
                          fill=(255, 255, 255), width=2)
    er, ec = int(AHEAD_M), int(SIDE_M)  # the ego's cell (x 0, y 0)
    draw.rectangle([ec * cell - cell // 2, er * cell - cell, ec * cell + cell // 2, er * cell + cell],
                   outline=(255, 60, 60), width=2)
    return np.asarray(img)


def contact_sheet(frame: SensorFrame, title: str = "") -> Image.Image:
    cams = [frame.cameras[n] for n in ORDER if n in frame.cameras]
    h, w = cams[0].rgb.shape[:2]
    rows = [np.concatenate([c.rgb for c in cams], axis=1),
            np.concatenate([colorize(c.semantic) for c in cams], axis=1),
            np.concatenate([depth_image(c.depth_m) for c in cams], axis=1)]
    side = max(2 * h, 160)
    lid = lidar_image(frame.lidar, frame.lidar_semantic, side)
    bev = np.asarray(Image.fromarray(colorize(frame.labels.bev)).resize((side, side), Image.NEAREST))
    det = np.asarray(Image.fromarray(detection_image(frame.labels.detection, side)).resize((side, side)))
    bottom = np.concatenate([lid, bev, det], axis=1)
    width = max(rows[0].shape[1], bottom.shape[1])
    pad = lambda a: np.pad(a, ((0, 0), (0, width - a.shape[1]), (0, 0)))  # noqa: E731
    header = 18
    canvas = np.concatenate([np.zeros((header, width, 3), np.uint8), *[pad(r) for r in rows],
                             np.zeros((header, width, 3), np.uint8), pad(bottom)], axis=0)
    img = Image.fromarray(canvas)
    draw = ImageDraw.Draw(img)
    lb = frame.labels
    draw.text((4, 3), f"{title}  step {frame.step}  weather {frame.weather}  cameras: {' | '.join(ORDER)}",
              fill=(255, 255, 255))
    y = header + 3 * h + 3
    draw.text((4, y), f"LiDAR from above ({len(frame.lidar)} points)   BEV semantic   detection grid 20x20   "
                      f"light {lb.light_state}  stop sign {lb.stop_sign}  junction {lb.junction}",
              fill=(255, 255, 255))
    return img


def save_sheet(frame: SensorFrame, path: Path, title: str = "") -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    contact_sheet(frame, title).save(path)
    return path
