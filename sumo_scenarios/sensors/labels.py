"""Labels the BEVDriver encoder trains on, computed from the world state (ego frame).

- ``detection``: InterFuser's 20 x 20 x 7 grid of 1 m cells, 18 m ahead to 2 m behind and
  10 m to each side. Row 0 is the farthest ahead, column 0 the farthest left. Channels:
  occupancy (1 where an actor's centre lies), dx and dy of that centre from the cell centre (m),
  yaw relative to the ego (rad), length, width (m), speed (m/s).
- ``light_state``: the next light on the route within 40 m ('red', 'yellow', 'green') or 'none'.
- ``stop_sign``: a stop line for the ego's direction within 20 m ahead.
- ``junction``: the ego is inside a junction.
- ``bev``: top-down semantic raster around the ego (rows ahead -> behind, columns left -> right).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRID = 20
AHEAD_M, SIDE_M = 18.0, 10.0
LIGHT_RANGE_M = 40.0
STOP_RANGE_M = 20.0


@dataclass(frozen=True)
class Labels:
    detection: np.ndarray  # (20, 20, 7) float32
    light_state: str
    stop_sign: bool
    junction: bool
    bev: np.ndarray  # (S, S) uint8 CARLA classes


def to_ego(ego, x: float, y: float) -> tuple[float, float]:
    """World (x, y) -> ego frame (forward, left)."""
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    dx, dy = x - ego.x_m, y - ego.y_m
    return c * dx + s * dy, -s * dx + c * dy


def detection_grid(ego, actors) -> np.ndarray:
    grid = np.zeros((GRID, GRID, 7), dtype=np.float32)
    for a in actors:
        fx, fy = to_ego(ego, a.x_m, a.y_m)
        row, col = int(math.floor(AHEAD_M - fx)), int(math.floor(SIDE_M - fy))
        if not (0 <= row < GRID and 0 <= col < GRID):
            continue
        yaw = (a.yaw_rad - ego.yaw_rad + math.pi) % (2 * math.pi) - math.pi
        cx, cy = AHEAD_M - row - 0.5, SIDE_M - col - 0.5  # cell centre, ego frame
        grid[row, col] = (1.0, fx - cx, fy - cy, yaw, a.length_m, a.width_m, a.speed_mps)
    return grid


def stop_sign_ahead(ego, signs) -> bool:
    for sign in signs:
        fx, fy = to_ego(ego, *sign.xy)
        dyaw = abs((sign.heading_rad - ego.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
        if 0.0 <= fx <= STOP_RANGE_M and abs(fy) < 4.0 and dyaw < math.radians(35):
            return True
    return False


def compute_labels(state, geometry, bev: np.ndarray) -> Labels:
    ego = state.ego
    light = next((lt.state for lt in state.lights if lt.distance_m <= LIGHT_RANGE_M), "none")
    return Labels(detection_grid(ego, state.actors), light, stop_sign_ahead(ego, geometry.stop_signs),
                  ego.edge_id.startswith(":"), bev)
