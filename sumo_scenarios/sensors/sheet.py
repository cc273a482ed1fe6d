"""A contact sheet of one sensor frame: cameras, semantic, depth, LiDAR from above, BEV and detection labels.

Drawn, resized and written with OpenCV (as the route videos); arrays are RGB until written.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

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
    img = np.full((cell * GRID, cell * GRID, 3), (20, 20, 24), np.uint8)
    for r in range(GRID):
        for c in range(GRID):
            x0, y0 = c * cell, r * cell
            cv2.rectangle(img, (x0, y0), (x0 + cell - 1, y0 + cell - 1), (45, 45, 50), 1)
            if grid[r, c, 0] > 0:
                cv2.rectangle(img, (x0 + 1, y0 + 1), (x0 + cell - 2, y0 + cell - 2), (0, 90, 220), -1)
                yaw = grid[r, c, 3]
                cx, cy = x0 + cell / 2, y0 + cell / 2
                tip = (round(cx - np.sin(yaw) * cell * 0.45), round(cy - np.cos(yaw) * cell * 0.45))
                cv2.line(img, (round(cx), round(cy)), tip, (255, 255, 255), 2)
    er, ec = int(AHEAD_M), int(SIDE_M)  # the ego's cell (x 0, y 0)
    cv2.rectangle(img, (ec * cell - cell // 2, er * cell - cell), (ec * cell + cell // 2, er * cell + cell),
                  (255, 60, 60), 2)
    return img


def _label(img: np.ndarray, text: str, y: int) -> None:
    cv2.putText(img, text.encode("ascii", "replace").decode(), (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                (255, 255, 255), 1, cv2.LINE_AA)


def contact_sheet(frame: SensorFrame, title: str = "") -> np.ndarray:
    """(H, W, 3) uint8 RGB: cameras, their semantic and depth in rows; LiDAR from above, the BEV
    semantic labels and the detection grid below."""
    cams = [frame.cameras[n] for n in ORDER if n in frame.cameras]
    h, w = cams[0].rgb.shape[:2]
    rows = [np.concatenate([c.rgb for c in cams], axis=1),
            np.concatenate([colorize(c.semantic) for c in cams], axis=1),
            np.concatenate([depth_image(c.depth_m) for c in cams], axis=1)]
    side = max(2 * h, 160)
    lid = lidar_image(frame.lidar, frame.lidar_semantic, side)
    bev = cv2.resize(colorize(frame.labels.bev), (side, side), interpolation=cv2.INTER_NEAREST)
    det = cv2.resize(detection_image(frame.labels.detection, side), (side, side), interpolation=cv2.INTER_AREA)
    bottom = np.concatenate([lid, bev, det], axis=1)
    width = max(rows[0].shape[1], bottom.shape[1])
    pad = lambda a: np.pad(a, ((0, 0), (0, width - a.shape[1]), (0, 0)))  # noqa: E731
    header = 18
    canvas = np.concatenate([np.zeros((header, width, 3), np.uint8), *[pad(r) for r in rows],
                             np.zeros((header, width, 3), np.uint8), pad(bottom)], axis=0)
    lb = frame.labels
    _label(canvas, f"{title}  step {frame.step}  weather {frame.weather}  cameras: {' | '.join(ORDER)}", 13)
    _label(canvas, f"LiDAR from above ({len(frame.lidar)} points)   BEV semantic   detection grid 20x20   "
                   f"light {lb.light_state}  stop sign {lb.stop_sign}  junction {lb.junction}", header + 3 * h + 13)
    return canvas


def save_sheet(frame: SensorFrame, path: Path, title: str = "") -> Path:
    """Write the contact sheet as PNG (OpenCV, zlib level 6 as Pillow's; OpenCV's default, level 1,
    wrote 3x the bytes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    bgr = cv2.cvtColor(contact_sheet(frame, title), cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 6]):  # zlib's default level, as Pillow's
        raise OSError(f"{path}: OpenCV could not write the contact sheet")
    return path
