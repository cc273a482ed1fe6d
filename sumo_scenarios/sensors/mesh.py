"""Triangle soup with a class and a colour per triangle, and the shapes scenes are made of.

A :class:`Soup` is three aligned arrays: ``tris`` (M, 3, 3) float32 world-frame corners,
``sem`` (M,) uint8 CARLA class ids, ``rgb`` (M, 3) uint8 albedo. Flat things (roads,
markings) are triangulated polygons, never extruded tiles, so no wall artefacts appear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon


@dataclass
class Soup:
    tris: list
    sem: list
    rgb: list

    @classmethod
    def empty(cls) -> "Soup":
        return cls([], [], [])

    def add(self, tris: np.ndarray, sem: int, rgb) -> None:
        if len(tris):
            self.tris.append(np.asarray(tris, dtype=np.float32).reshape(-1, 3, 3))
            self.sem.append(np.full(len(self.tris[-1]), sem, dtype=np.uint8))
            self.rgb.append(np.tile(np.asarray(rgb, dtype=np.uint8), (len(self.tris[-1]), 1)))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.tris:
            return np.zeros((0, 3, 3), np.float32), np.zeros(0, np.uint8), np.zeros((0, 3), np.uint8)
        return np.concatenate(self.tris), np.concatenate(self.sem), np.concatenate(self.rgb)


def polyline_offset(pts: np.ndarray, left_m: float) -> np.ndarray:
    """Offset a (K, 2+) polyline ``left_m`` to the left of its direction (keeps extra columns)."""
    xy = pts[:, :2]
    d = np.gradient(xy, axis=0) if len(xy) > 2 else np.repeat(np.diff(xy, axis=0), 2, axis=0)  # (K, 2)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.maximum(n, 1e-9)
    left = np.stack([-d[:, 1], d[:, 0]], axis=1)  # (K, 2)
    out = pts.copy()
    out[:, :2] = xy + left_m * left
    return out


def strip(center: np.ndarray, half_width_m: float, z_offset_m: float = 0.0, left_m: float = 0.0) -> np.ndarray:
    """Flat quad strip along a (K, 3) centreline: (2(K-1), 3, 3) triangles."""
    if len(center) < 2:
        return np.zeros((0, 3, 3))
    a = polyline_offset(center, left_m + half_width_m)  # (K, 3) left edge
    b = polyline_offset(center, left_m - half_width_m)  # (K, 3) right edge
    a[:, 2] += z_offset_m
    b[:, 2] += z_offset_m
    t1 = np.stack([b[:-1], b[1:], a[1:]], axis=1)  # (K-1, 3, 3)
    t2 = np.stack([b[:-1], a[1:], a[:-1]], axis=1)
    return np.concatenate([t1, t2])


def wall(line: np.ndarray, z0: np.ndarray | float, z1: np.ndarray | float) -> np.ndarray:
    """Vertical quads along a (K, 2+) line from height z0 to z1 (absolute): (2(K-1), 3, 3)."""
    k = len(line)
    z0 = np.broadcast_to(np.asarray(z0, dtype=float), (k,))
    z1 = np.broadcast_to(np.asarray(z1, dtype=float), (k,))
    lo = np.column_stack([line[:, :2], z0])
    hi = np.column_stack([line[:, :2], z1])
    t1 = np.stack([lo[:-1], lo[1:], hi[1:]], axis=1)
    t2 = np.stack([lo[:-1], hi[1:], hi[:-1]], axis=1)
    return np.concatenate([t1, t2])


def resample(pts: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) polyline -> points about ``step_m`` apart and their arc lengths."""
    seg = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return pts[:1], s[:1]
    n = max(2, int(math.ceil(s[-1] / step_m)) + 1)
    ss = np.linspace(0.0, s[-1], n)
    out = np.column_stack([np.interp(ss, s, pts[:, i]) for i in range(pts.shape[1])])
    return out, ss


def dashes(center: np.ndarray, half_width_m: float, dash_m: float, gap_m: float, z_offset_m: float) -> np.ndarray:
    """Dashed marking along a (K, 3) line: triangles of the dashes only."""
    pts, s = resample(center, 0.5)
    on = (s % (dash_m + gap_m)) < dash_m
    out = []
    i = 0
    while i < len(pts) - 1:
        if on[i]:
            j = i
            while j + 1 < len(pts) and on[j + 1]:
                j += 1
            if j > i:
                out.append(strip(pts[i:j + 1], half_width_m, z_offset_m))
            i = j + 1
        else:
            i += 1
    return np.concatenate(out) if out else np.zeros((0, 3, 3))


def triangulate(poly: Polygon, z_m: float) -> np.ndarray:
    """Triangles (T, 3, 3) covering a shapely polygon (holes respected) at height ``z_m``."""
    if poly.is_empty or poly.area <= 1e-6:
        return np.zeros((0, 3, 3))
    tris = shapely.constrained_delaunay_triangles(poly)
    out = []
    for t in getattr(tris, "geoms", [tris]):
        c = np.asarray(t.exterior.coords)[:3, :2]  # (3, 2)
        out.append(np.column_stack([c, np.full(3, z_m)]))
    return np.asarray(out) if out else np.zeros((0, 3, 3))


def prism(poly: Polygon, z0_m: float, z1_m: float) -> np.ndarray:
    """A polygon extruded from z0 to z1: roof plus walls (floor left out: nothing sees it)."""
    parts = [triangulate(poly, z1_m)]
    for ring in [poly.exterior, *poly.interiors]:
        parts.append(wall(np.asarray(ring.coords), z0_m, z1_m))
    return np.concatenate(parts)


def box(center, yaw_rad: float, length_m: float, width_m: float, z0_m: float, z1_m: float) -> np.ndarray:
    """An oriented box (12 triangles minus the floor: 10) from z0 to z1."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hl, hw = length_m / 2, width_m / 2
    corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    xy = [(center[0] + c * a - s * b, center[1] + s * a + c * b) for a, b in corners]
    return prism(Polygon(xy), z0_m, z1_m)


def boxes(centers: np.ndarray, yaws: np.ndarray, lengths: np.ndarray, widths: np.ndarray, z0: np.ndarray,
          z1: np.ndarray) -> np.ndarray:
    """Many oriented boxes at once (vectorised, for the per-frame dynamic scene): (N*10, 3, 3)."""
    n = len(centers)
    if n == 0:
        return np.zeros((0, 3, 3), np.float32)
    c, s = np.cos(yaws), np.sin(yaws)  # (N,)
    sx = np.array([1, -1, -1, 1])[None, :] * (lengths / 2)[:, None]  # (N, 4)
    sy = np.array([1, 1, -1, -1])[None, :] * (widths / 2)[:, None]
    x = centers[:, 0:1] + c[:, None] * sx - s[:, None] * sy  # (N, 4)
    y = centers[:, 1:2] + s[:, None] * sx + c[:, None] * sy
    lo = np.stack([x, y, np.repeat(z0[:, None], 4, 1)], axis=2)  # (N, 4, 3)
    hi = np.stack([x, y, np.repeat(z1[:, None], 4, 1)], axis=2)
    top = np.stack([hi[:, [0, 1, 2]], hi[:, [0, 2, 3]]], axis=1)  # (N, 2, 3, 3)
    sides = []
    for a, b in ((0, 1), (1, 2), (2, 3), (3, 0)):
        sides.append(np.stack([lo[:, a], lo[:, b], hi[:, b]], axis=1))
        sides.append(np.stack([lo[:, a], hi[:, b], hi[:, a]], axis=1))
    return np.concatenate([top, np.stack(sides, axis=1)], axis=1).reshape(-1, 3, 3).astype(np.float32)
