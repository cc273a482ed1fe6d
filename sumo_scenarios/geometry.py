"""Oriented boxes in the world frame (x east, y north, metres; yaw ccw from +x), pure numpy."""

from __future__ import annotations

import math

import numpy as np


def box_points(x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float
               ) -> list[tuple[float, float]]:
    """The 4 corners of a box centred at (x, y), counter-clockwise from front-left, as plain tuples."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fx, fy = c * length_m / 2, s * length_m / 2  # half the box forward
    lx, ly = -s * width_m / 2, c * width_m / 2  # half the box to the left
    return [(x_m + fx + lx, y_m + fy + ly), (x_m - fx + lx, y_m - fy + ly),
            (x_m - fx - lx, y_m - fy - ly), (x_m + fx - lx, y_m + fy - ly)]


def box_corners(x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float) -> np.ndarray:
    """(4, 2) corners of a box centred at (x, y), counter-clockwise from front-left."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fx, fy = c * length_m / 2, s * length_m / 2  # half the box forward
    lx, ly = -s * width_m / 2, c * width_m / 2  # half the box to the left
    return np.array([(x_m + fx + lx, y_m + fy + ly), (x_m - fx + lx, y_m - fy + ly),
                     (x_m - fx - lx, y_m - fy - ly), (x_m + fx - lx, y_m + fy - ly)])  # (4, 2)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two (4, 2) convex boxes; touching edges count as overlap."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly  # (4, 2)
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)  # (4, 2)
        pa, pb = a @ normals.T, b @ normals.T  # (4, 4) projections
        if np.any((pa.max(0) < pb.min(0)) | (pb.max(0) < pa.min(0))):
            return False
    return True


class Bitmap:
    """A boolean raster of polygons (world frame), for O(1) point-in-area tests on the hot path.

    ``resolution_m`` is the cell size; a point counts as inside when its cell's centre was inside.
    """

    def __init__(self, polygons, resolution_m: float = 0.2, margin_m: float = 5.0):
        from PIL import Image, ImageDraw

        rings = [np.asarray(p.exterior.coords)[:, :2] for p in polygons if not p.is_empty]  # each (K, 2)
        allpts = np.concatenate(rings) if rings else np.zeros((1, 2))
        self.x0, self.y0 = (float(v) for v in allpts.min(0) - margin_m)
        self.res = resolution_m
        w, h = (np.ceil((allpts.max(0) + margin_m - (self.x0, self.y0)) / resolution_m)).astype(int) + 1
        img = Image.new("1", (int(w), int(h)), 0)
        draw = ImageDraw.Draw(img)
        for ring in rings:
            px = (ring - (self.x0, self.y0)) / resolution_m  # (K, 2) pixel coordinates, y up
            draw.polygon([tuple(p) for p in px], fill=1)
        self.mask = np.asarray(img, dtype=bool)  # (H, W), row = y
        self.h, self.w = self.mask.shape

    def contains(self, x_m: float, y_m: float) -> bool:
        i, j = int((y_m - self.y0) / self.res), int((x_m - self.x0) / self.res)
        return 0 <= i < self.h and 0 <= j < self.w and self.mask.item(i, j)

    def contains_all(self, points) -> bool:
        """Whether every (x, y) of ``points`` is inside."""
        x0, y0, res, h, w, item = self.x0, self.y0, self.res, self.h, self.w, self.mask.item
        for x, y in points:
            i, j = int((y - y0) / res), int((x - x0) / res)
            if not (0 <= i < h and 0 <= j < w and item(i, j)):
                return False
        return True
