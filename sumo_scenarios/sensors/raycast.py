"""Ray casting through Embree (embreex): a static town scene plus a small per-frame dynamic one.

There is no silent fallback: without Embree, trimesh's pure-Python intersector is some
5000x slower, so :func:`require_embree` fails at start-up with a clear message instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def require_embree():
    """Import embreex's scene builders or fail with what to install."""
    try:
        from embreex import mesh_construction, rtcore_scene
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise RuntimeError("the sensors need Embree: `pip install embreex` (trimesh's pure-Python ray "
                           "intersector is ~5000x slower and is never used as a fallback)") from exc
    return rtcore_scene, mesh_construction


@dataclass(frozen=True)
class Hits:
    t_m: np.ndarray  # (N,) distance along the ray, inf on a miss
    sem: np.ndarray  # (N,) uint8 class (SKY on a miss)
    rgb: np.ndarray  # (N, 3) uint8 albedo
    normal: np.ndarray  # (N, 3) float32 unit normal facing the ray origin
    lamp: np.ndarray  # (N,) int32 traffic-light head index of a lamp face, -1 otherwise
    dynamic: np.ndarray  # (N,) bool: the hit is an actor


def _normals(tris: np.ndarray) -> np.ndarray:
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])  # (M, 3)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


class StaticCaster:
    """An Embree scene built once from (M, 3, 3) triangles, with per-triangle class, colour and lamp id."""

    def __init__(self, tris: np.ndarray, sem: np.ndarray, rgb: np.ndarray, lamp: np.ndarray):
        rtcore_scene, mesh_construction = require_embree()
        self._rtcore, self._mesh = rtcore_scene, mesh_construction
        self.scene = rtcore_scene.EmbreeScene()
        mesh_construction.TriangleMesh(self.scene, np.ascontiguousarray(tris, dtype=np.float32))
        self.sem, self.rgb, self.lamp = sem, rgb, lamp
        self.normals = _normals(tris)

    def raw(self, origins: np.ndarray, dirs: np.ndarray) -> dict:
        """One plain Embree query: primID, tfar (the benchmark's baseline)."""
        return self.scene.run(origins, dirs, output=1)

    def cast(self, origins: np.ndarray, dirs: np.ndarray, actors: "DynamicScene | None" = None,
             groups: list[slice] | None = None) -> Hits:
        """Nearest hits; ``groups`` are slices of rays sharing one origin (a sensor) or pointing straight
        down (the birdview), used to skip rays that cannot reach an actor."""
        from sumo_scenarios.sensors.semantic import SKY

        r = self.scene.run(origins, dirs, output=1)
        prim = r["primID"]  # (N,)
        hit = prim >= 0
        t = np.where(hit, r["tfar"], np.inf).astype(np.float32)
        idx = np.where(hit, prim, 0)
        sem = np.where(hit, self.sem[idx], SKY).astype(np.uint8)
        rgb = self.rgb[idx]
        normal = self.normals[idx]
        lamp = np.where(hit, self.lamp[idx], -1)
        dynamic = np.zeros(len(t), dtype=bool)
        if actors is not None and actors.n:
            sel = actors.candidates(origins, dirs, t, groups or [slice(0, len(dirs))])
            if len(sel):
                d = actors.scene.run(origins[sel], dirs[sel], output=1)
                dp = d["primID"]
                closer = (dp >= 0) & (d["tfar"] < t[sel])
                rows, di = sel[closer], dp[closer]
                t[rows] = d["tfar"][closer]
                sem[rows] = actors.sem[di]
                rgb = rgb.copy()
                rgb[rows] = actors.rgb[di]
                normal = normal.copy()
                normal[rows] = actors.normals[di]
                lamp[rows] = -1
                dynamic[rows] = True
        flip = np.einsum("ij,ij->i", normal, dirs) > 0
        normal = np.where(flip[:, None], -normal, normal)
        return Hits(t, sem, rgb, normal, lamp, dynamic)


class DynamicScene:
    """This frame's actors as boxes in their own small Embree scene.

    ``candidates`` culls rays that cannot reach any actor: those whose azimuth misses every
    actor's bounding circle as seen from the ray's origin, or whose static hit is nearer
    than the nearest actor could be.
    """

    def __init__(self, tris: np.ndarray, sem: np.ndarray, rgb: np.ndarray, circles: np.ndarray):
        self.n = len(tris)
        self.circles = circles  # (K, 3): x, y, radius of each actor's footprint
        if self.n:
            rtcore_scene, mesh_construction = require_embree()
            self.scene = rtcore_scene.EmbreeScene()
            mesh_construction.TriangleMesh(self.scene, np.ascontiguousarray(tris, dtype=np.float32))
            self.sem, self.rgb, self.normals = sem, rgb, _normals(tris)

    def candidates(self, origins: np.ndarray, dirs: np.ndarray, t_static: np.ndarray, groups: list[slice]
                   ) -> np.ndarray:
        """Row indices of rays that may hit an actor before their static hit."""
        keep = np.zeros(len(dirs), dtype=bool)
        for g in groups:
            o, d = origins[g], dirs[g]
            if len(o) == 0:
                continue
            if np.all(d[:, 2] < -0.999):  # straight down: inside some actor's footprint circle
                seg = np.zeros(len(o), dtype=bool)
                for cx, cy, r in self.circles:
                    seg |= (o[:, 0] - cx) ** 2 + (o[:, 1] - cy) ** 2 <= r * r
                keep[g] = seg
                continue
            ox, oy = float(o[0, 0]), float(o[0, 1])  # one origin for the whole group
            dx, dy = self.circles[:, 0] - ox, self.circles[:, 1] - oy
            dist = np.hypot(dx, dy)
            if np.any(dist <= self.circles[:, 2]):
                seg = np.ones(len(o), dtype=bool)  # the origin is inside an actor's circle
            else:
                near = float((dist - self.circles[:, 2]).min())
                seg = _in_intervals(np.arctan2(d[:, 1], d[:, 0]), np.arctan2(dy, dx),
                                    np.arcsin(np.minimum(1.0, self.circles[:, 2] / dist)))
                seg &= t_static[g] * np.hypot(d[:, 0], d[:, 1]) >= near  # reaches beyond the nearest actor
            keep[g] = seg
        return np.flatnonzero(keep)


def _in_intervals(az: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Whether each angle of ``az`` (rad, in [-pi, pi]) lies in any interval centre +/- half."""
    lo = (centre - half + math.pi) % (2 * math.pi) - math.pi  # (K,) starts in [-pi, pi)
    hi = lo + 2 * half
    wrap = hi > math.pi  # these continue from -pi
    starts = np.concatenate([lo, np.full(int(wrap.sum()), -math.pi)])
    ends = np.concatenate([np.minimum(hi, math.pi), hi[wrap] - 2 * math.pi])
    order = np.argsort(starts)
    ms, me = [], []
    for a, b in zip(starts[order], ends[order]):
        if ms and a <= me[-1]:
            me[-1] = max(me[-1], b)
        else:
            ms.append(a)
            me.append(b)
    ms_a, me_a = np.asarray(ms), np.asarray(me)
    k = np.searchsorted(ms_a, az, side="right") - 1  # (N,) the interval starting at or before each angle
    return (k >= 0) & (az <= me_a[np.maximum(k, 0)])
