"""One sensor frame from one world state: four cameras (RGB, depth, semantic), a LiDAR sweep, labels.

``Sensors(files, rig, weather, seed).render(state, signals)`` casts every ray of the rig in one
Embree query (static town plus this frame's actors), shades camera pixels for the weather,
and returns a frozen :class:`SensorFrame`. Cameras: depth is along the optical axis (as
CARLA's depth camera), misses are sky at 1000 m. LiDAR points are in the ego frame
(x forward, y left, z up, origin on the road under the ego's centre).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from sumo_scenarios.sensors import semantic as S
from sumo_scenarios.sensors.labels import Labels, compute_labels
from sumo_scenarios.sensors.mesh import boxes
from sumo_scenarios.sensors.raycast import DynamicScene, StaticCaster, merged_intervals
from sumo_scenarios.sensors.rig import RigConfig
from sumo_scenarios.sensors.scene import StaticScene, load_scene
from sumo_scenarios.weather import WeatherLook, look
from towns import TownFiles

SKY_DEPTH_M = 1000.0
BEV_ABOVE_M = 4.0  # birdview rays start this high above the road under the ego
LAMP_RGB = {"red": (255, 40, 30), "yellow": (255, 200, 40), "green": (40, 255, 120), "off": (40, 40, 40)}
CAR_COLOURS = ((180, 20, 20), (20, 40, 160), (200, 200, 200), (30, 30, 30), (120, 120, 125), (200, 160, 30),
               (30, 110, 60), (240, 240, 240))


@dataclass(frozen=True)
class CameraImage:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray | None  # (H, W) float32, along the optical axis (None: rendered without labels)
    semantic: np.ndarray | None  # (H, W) uint8 CARLA class ids (None: rendered without labels)


@dataclass(frozen=True)
class SensorFrame:
    step: int
    weather: str
    cameras: dict[str, CameraImage]
    lidar: np.ndarray  # (P, 4) float32: x, y, z (ego frame, m), intensity 0..1
    lidar_semantic: np.ndarray  # (P,) uint8
    labels: Labels | None  # None: rendered without labels (RGB and LiDAR only, what a sensors agent reads)


def actor_geometry(actors, lamp_free: bool = True):
    """Boxes for this frame's actors: (tris, sem, rgb, circles). World frame."""
    parts_c, parts_y, parts_l, parts_w, z0, z1, sem, rgb, circles = [], [], [], [], [], [], [], [], []
    for a in actors:
        colour = CAR_COLOURS[zlib.crc32(a.id.encode()) % len(CAR_COLOURS)]
        if a.kind == "pedestrian":
            shapes = [(a.length_m * 0.9, a.width_m * 0.8, 0.0, 1.45, S.PEDESTRIAN, (60, 70, 120)),
                      (0.25, 0.25, 1.45, 1.75, S.PEDESTRIAN, (200, 160, 130))]
        elif a.kind == "cyclist":
            shapes = [(a.length_m, 0.35, 0.3, 1.0, S.VEHICLE, (40, 40, 40)),
                      (0.5, 0.45, 1.0, 1.7, S.PEDESTRIAN, colour)]
        elif a.length_m > 7.0:
            shapes = [(a.length_m, a.width_m, 0.35, 3.2, S.VEHICLE, colour)]
        else:
            shapes = [(a.length_m, a.width_m, 0.25, 1.0, S.VEHICLE, colour),
                      (a.length_m * 0.55, a.width_m * 0.9, 1.0, 1.5, S.VEHICLE, (40, 45, 55))]
        for length, width, lo, hi, cls, col in shapes:
            parts_c.append((a.x_m, a.y_m))
            parts_y.append(a.yaw_rad)
            parts_l.append(length)
            parts_w.append(width)
            z0.append(a.z_m + lo)
            z1.append(a.z_m + hi)
            sem.append(cls)
            rgb.append(col)
        circles.append((a.x_m, a.y_m, 0.5 * math.hypot(a.length_m, a.width_m) + 0.1))
    tris = boxes(np.asarray(parts_c, float).reshape(-1, 2), np.asarray(parts_y, float), np.asarray(parts_l, float),
                 np.asarray(parts_w, float), np.asarray(z0, float), np.asarray(z1, float))  # (10 * boxes, 3, 3)
    per = 10
    return (tris, np.repeat(np.asarray(sem, np.uint8), per), np.repeat(np.asarray(rgb, np.uint8).reshape(-1, 3), per,
                                                                       axis=0),
            np.asarray(circles, float).reshape(-1, 3))


@dataclass(frozen=True)
class _Bundle:
    """One sensor's rays in the ego frame, with what culling needs precomputed."""

    name: str
    sl: slice
    origin: np.ndarray  # (3,) ego frame (the birdview: unused, its rays each start above their cell)
    az_sorted: np.ndarray  # (n,) ray azimuths in the ego frame, sorted
    perm: np.ndarray  # (n,) indices of az_sorted into the bundle's rays
    horiz: np.ndarray  # (n,) horizontal length of each unit direction
    slope: np.ndarray  # (n,) rise over run of each direction (the same in the world frame)
    down: bool  # the birdview's vertical rays


class Sensors:
    """The rig for one town: the static scene and Embree built once, then ``render`` per frame."""

    def __init__(self, files: TownFiles, rig: RigConfig = RigConfig(), weather: str = "ClearNoon", seed: int = 0,
                 scene: StaticScene | None = None):
        self.rig, self.seed = rig, seed
        self.look: WeatherLook = look(weather)
        self.scene = scene or load_scene(files)
        self.caster = StaticCaster(self.scene.tris, self.scene.sem, self.scene.rgb, self.scene.lamp)
        self._cam_fwd = [c.forward() for c in rig.cameras]
        self._lidar_dirs = rig.lidar.ray_dirs()  # (C*A, 3) ego frame
        n_bev, res = rig.bev_size, rig.bev_resolution_m
        xs = rig.bev_ahead_m - (np.arange(n_bev) + 0.5) * res  # (S,) forward coordinate of each row, top = ahead
        ys = (n_bev / 2 - (np.arange(n_bev) + 0.5)) * res  # (S,) left coordinate of each column
        gx, gy = np.meshgrid(xs, ys, indexing="ij")  # (S, S)
        bev_o = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, BEV_ABOVE_M)])  # (S*S, 3) ego frame
        lid = rig.lidar
        parts = [(c.name, np.array([c.x_m, c.y_m, c.z_m]), c.ray_dirs()) for c in rig.cameras]
        parts.append(("lidar", np.array([lid.x_m, lid.y_m, lid.z_m]), self._lidar_dirs))
        origins, dirs, self._bundles, n = [], [], [], 0
        for name, o, d in parts:
            az = np.arctan2(d[:, 1], d[:, 0])
            perm = np.argsort(az)
            horiz = np.hypot(d[:, 0], d[:, 1])
            self._bundles.append(_Bundle(name, slice(n, n + len(d)), o, az[perm], perm, horiz,
                                         d[:, 2] / np.maximum(horiz, 1e-6), False))
            origins.append(np.broadcast_to(o, d.shape))
            dirs.append(d)
            n += len(d)
        self._bev = slice(n, n + len(bev_o))
        self._bundles.append(_Bundle("bev", self._bev, np.zeros(3), np.zeros(0), np.zeros(0, int), np.zeros(0),
                                     np.zeros(0), True))
        origins.append(bev_o)
        dirs.append(np.broadcast_to(np.array([0.0, 0.0, -1.0]), bev_o.shape))
        self._orig_e = np.concatenate(origins).astype(np.float32)  # (N, 3) ego frame
        self._dirs_e = np.concatenate(dirs).astype(np.float32)  # (N, 3) ego frame
        self._sun = self._sun_dir()
        self._sun_rgb, self._amb_rgb = (v.astype(np.float32) for v in self._light())
        self._lit_static = self._lit_table(self.caster.normals, self.scene.rgb)  # (M, 2, 3)
        self._haze = self._sky(np.array([[1.0, 0.0, 0.0]], np.float32))[0] if not self.look.night else \
            np.array([0.03, 0.035, 0.05], np.float32)

    # -------------------------------------------------------------- one frame
    def rays(self, ego) -> tuple[np.ndarray, np.ndarray, list[slice]]:
        """Every ray of the rig for ego pose ``ego`` (world frame): origins, dirs, a slice per sensor."""
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        rot_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)  # R transposed
        base = np.array([ego.x_m, ego.y_m, ego.z_m], dtype=np.float32)
        origins = np.empty_like(self._orig_e)  # (N, 3): one origin per sensor, one per birdview cell
        for b in self._bundles:
            if b.down:
                origins[b.sl] = self._orig_e[b.sl] @ rot_t + base
            else:
                origins[b.sl] = b.origin.astype(np.float32) @ rot_t + base
        dirs = self._dirs_e @ rot_t  # (N, 3)
        return origins, np.ascontiguousarray(dirs), [b.sl for b in self._bundles]

    def _candidates(self, ego, dyn: DynamicScene, t_static: np.ndarray, birdview: bool = True) -> np.ndarray:
        """Rays that may reach an actor before their static hit (the rest skip the actor scene).

        For each sensor: rays whose azimuth falls in an actor's footprint circle as seen from the
        sensor, and whose static hit lies beyond the nearest actor; birdview rays inside a footprint.
        """
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        rel = dyn.circles[:, :2] - (ego.x_m, ego.y_m)  # (K, 2) world offsets from the ego
        cx, cy = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]  # ego frame
        radius = dyn.circles[:, 2]
        top_z = dyn.top_z_m - ego.z_m  # the highest actor roof, relative to the road under the ego
        out = []
        for b in self._bundles:
            if b.down and not birdview:
                continue
            if b.down:
                inside = np.zeros(b.sl.stop - b.sl.start, dtype=bool)
                xy = self._orig_e[b.sl, :2]
                for x, y, r in zip(cx, cy, radius):
                    inside |= (xy[:, 0] - x) ** 2 + (xy[:, 1] - y) ** 2 <= r * r
                out.append(b.sl.start + np.flatnonzero(inside))
                continue
            dx, dy = cx - b.origin[0], cy - b.origin[1]
            dist = np.hypot(dx, dy)
            if np.any(dist <= radius):
                out.append(np.arange(b.sl.start, b.sl.stop))
                continue
            rows = []
            for lo, hi in merged_intervals(np.arctan2(dy, dx), np.arcsin(np.minimum(1.0, radius / dist))):
                i0, i1 = np.searchsorted(b.az_sorted, lo), np.searchsorted(b.az_sorted, hi, side="right")
                rows.append(b.perm[i0:i1])
            if not rows:
                continue
            idx = np.concatenate(rows)
            near = float((dist - radius).min())
            # reaches beyond the nearest actor, and is not already above every roof there
            keep = t_static[b.sl.start + idx] * b.horiz[idx] >= near
            keep &= b.slope[idx] <= (top_z - b.origin[2]) / max(near, 0.1)
            idx = idx[keep]
            out.append(b.sl.start + idx)
        return np.sort(np.concatenate(out)) if out else np.zeros(0, dtype=int)

    def render(self, state, signals: dict[str, str] | None = None, labels: bool = True) -> SensorFrame:
        """Render ``state`` (a WorldState); ``signals`` maps tls id -> SUMO state string (e.g. 'GGrr').

        ``labels=False`` renders only what a ``sensors`` agent reads: the cameras' RGB and the LiDAR (the
        same arrays as with labels); no birdview rays, no depth or semantic images, no labels."""
        ego = state.ego
        origins, dirs, slices = self.rays(ego)
        if not labels:  # the birdview's rays come last
            origins, dirs = origins[: self._bev.start], dirs[: self._bev.start]
        dyn = DynamicScene(*actor_geometry(state.actors))
        hits = self.caster.cast(origins, dirs, dyn, lambda t: self._candidates(ego, dyn, t, labels))
        self._dyn_rgb = dyn.rgb
        lit_dynamic = self._lit_table(dyn.normals, dyn.rgb)
        lamp_rgb = self._lamp_colours(signals or {})
        rng = np.random.default_rng([self.seed, state.step])
        n_cam = len(self.rig.cameras)
        cam_sl = slice(0, slices[n_cam - 1].stop) if n_cam else slice(0, 0)
        shaded, depth = self._shade(hits, cam_sl, dirs[cam_sl], lamp_rgb, ego, lit_dynamic, labels)
        cams = {}
        for k, cam in enumerate(self.rig.cameras):
            sl = slice(slices[k].start - cam_sl.start, slices[k].stop - cam_sl.start)
            img = shaded[sl].reshape(cam.height, cam.width, 3)
            if self.look.rain > 0:
                img = _rain_streaks(img, self.look.rain, rng)
            rgb = (np.sqrt(img) * 255.0 + 0.5).astype(np.uint8)  # gamma 2
            if not labels:
                cams[cam.name] = CameraImage(rgb, None, None)
                continue
            cams[cam.name] = CameraImage(rgb, depth[sl].reshape(cam.height, cam.width),
                                         hits.sem[slices[k]].reshape(cam.height, cam.width))
        lid_sl = slices[n_cam]
        lidar, lidar_sem = self._lidar(hits, lid_sl, dirs[lid_sl], rng)
        if not labels:
            return SensorFrame(state.step, self.look.name, cams, lidar, lidar_sem, None)
        bev = np.where(np.isfinite(hits.t_m[self._bev]), hits.sem[self._bev], S.UNLABELED).reshape(
            self.rig.bev_size, self.rig.bev_size)
        return SensorFrame(state.step, self.look.name, cams, lidar, lidar_sem,
                           compute_labels(state, self.scene.geometry, bev))

    # -------------------------------------------------------------- shading
    def _sun_dir(self) -> np.ndarray:
        e, a = math.radians(max(self.look.sun_elevation_deg, 5.0)), math.radians(self.look.sun_azimuth_deg)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)], dtype=np.float32)

    def _light(self) -> tuple[np.ndarray, np.ndarray]:
        """(sun colour, ambient colour), linear 0..1 RGB."""
        w = self.look
        if w.night:
            return np.array([0.0, 0.0, 0.0]), np.array([0.05, 0.06, 0.09])
        sunset = w.sun_elevation_deg < 15
        sun = np.array([1.0, 0.62, 0.38]) if sunset else np.array([1.0, 0.97, 0.92])
        sun = sun * (1.0 - 0.75 * w.cloudiness) * (0.75 if sunset else 1.0)
        amb = np.array([0.35, 0.33, 0.34]) if sunset else np.array([0.38, 0.40, 0.45])
        return sun, amb * (1.0 + 0.4 * w.cloudiness)

    def _sky(self, dirs: np.ndarray) -> np.ndarray:
        w = self.look
        up = np.clip(dirs[:, 2], 0.0, 1.0)[:, None]  # (n, 1)
        if w.night:
            top, horizon = np.array([0.01, 0.015, 0.04]), np.array([0.04, 0.05, 0.08])
        elif w.sun_elevation_deg < 15:
            top, horizon = np.array([0.25, 0.35, 0.6]), np.array([0.95, 0.6, 0.35])
        else:
            top, horizon = np.array([0.25, 0.45, 0.85]), np.array([0.7, 0.8, 0.92])
        grey = np.array([0.6, 0.62, 0.65]) * (0.25 if w.night else 1.0)
        top = (top + (grey - top) * w.cloudiness).astype(np.float32)
        horizon = (horizon + (grey - horizon) * w.cloudiness).astype(np.float32)
        return horizon + (top - horizon) * np.sqrt(up)

    def _lamp_colours(self, signals: dict[str, str]) -> np.ndarray:
        out = np.zeros((len(self.scene.heads), 3), dtype=np.float32)
        for i, head in enumerate(self.scene.heads):
            st = signals.get(head.tls_id, "")
            chars = [st[k] for k in head.link_indices if k < len(st)]
            state = "green" if any(ch in "gG" for ch in chars) else (
                "yellow" if any(ch in "yY" for ch in chars) else ("red" if chars else "off"))
            out[i] = np.asarray(LAMP_RGB[state], dtype=np.float32) / 255.0
        return out

    def _lit_table(self, normals: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        """(M, 2, 3) linear colour of each triangle lit by this weather's sun and sky: seen from the
        side its normal points to (0) and from the other side (1)."""
        out = np.empty((len(normals), 2, 3), dtype=np.float32)
        albedo = rgb.astype(np.float32) / 255.0
        for side, sign in ((0, 1.0), (1, -1.0)):
            n = normals * sign
            lam = np.clip(n @ self._sun, 0.0, 1.0)[:, None]
            sky_light = 0.6 + 0.4 * np.clip(n[:, 2:3], 0.0, 1.0)  # faces turned up see more sky
            out[:, side] = albedo * (self._amb_rgb * sky_light + self._sun_rgb * lam)
        return out

    def _shade(self, hits, sl: slice, dirs: np.ndarray, lamp_rgb: np.ndarray, ego, lit_dynamic: np.ndarray,
               with_depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Linear RGB (n, 3) and optical-axis depth (n,; None unless ``with_depth``) of every camera pixel
        (all cameras at once)."""
        w = self.look
        t = hits.t_m[sl]
        hit = np.isfinite(t)
        sem = hits.sem[sl]
        prim = np.maximum(hits.prim[sl], 0)
        back = (np.einsum("ij,ij->i", hits.ng[sl], dirs) > 0).astype(np.intp)  # (n,) we see the normal's back
        on_actor = hits.dynamic[sl]
        static_prim = np.where(on_actor, 0, prim)  # an actor's triangle index is not a static one
        colour = self._lit_static[static_prim, back]  # (n, 3)
        dyn = np.flatnonzero(on_actor)
        if len(dyn):
            colour[dyn] = lit_dynamic[prim[dyn], back[dyn]]
        tt = np.where(hit, t, np.float32(1e4))
        if w.night:  # the ego's headlights: a cone ahead of the car, falling off with distance
            fwd = np.array([math.cos(ego.yaw_rad), math.sin(ego.yaw_rad), 0.0], dtype=np.float32)
            cone = np.clip((dirs @ fwd - 0.75) * 4.0, 0.0, 1.0)
            albedo = self.scene.rgb[static_prim].astype(np.float32)  # (n, 3)
            if len(dyn):
                albedo[dyn] = self._dyn_rgb[prim[dyn]]
            colour += albedo * (cone * (1.6 / 255.0) / (1.0 + (tt / 18.0) ** 2))[:, None]
        if w.wetness > 0:  # wet asphalt: darker, and it mirrors the sky
            road = np.flatnonzero(sem == S.ROAD)
            refl = self._sky(dirs[road] * np.array([1, 1, -1], np.float32)) * (0.3 if w.night else 1.0)
            colour[road] = colour[road] * (1 - 0.45 * w.wetness) + 0.25 * w.wetness * refl
        lamps = hits.lamp[sl]
        lit = lamps >= 0
        if lit.any():  # lamps glow whatever the light
            colour[lit] = lamp_rgb[lamps[lit]] * (1.3 if w.night else 1.0)
        fog = 1.0 - np.exp(-tt / w.visibility_m)[:, None]  # (n, 1)
        colour += (self._haze - colour) * fog
        miss = np.flatnonzero(~hit)
        colour[miss] = self._sky(dirs[miss])
        np.clip(colour, 0.0, 1.0, out=colour)
        if not with_depth:
            return colour, None
        # depth along each camera's optical axis: the pixel ray's component along it
        depth = np.full(len(t), SKY_DEPTH_M, dtype=np.float32)
        offset = 0
        for k, cam in enumerate(self.rig.cameras):
            n = cam.width * cam.height
            axis = _rotated_fwd(self._cam_fwd[k], ego.yaw_rad)
            part = slice(offset, offset + n)
            depth[part] = np.where(hit[part], t[part] * (dirs[part] @ axis), SKY_DEPTH_M)
            offset += n
        return colour, depth

    def _lidar(self, hits, sl: slice, world_dirs: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
        lid, w = self.rig.lidar, self.look
        t = hits.t_m[sl]
        keep = t <= lid.range_m
        if w.rain > 0:  # rain scatters pulses: drop-out grows with range, and noise
            keep &= rng.random(len(t)) >= w.rain * 0.35 * np.clip(np.nan_to_num(t, posinf=lid.range_m) / lid.range_m,
                                                                 0, 1) + w.rain * 0.05
        d = self._lidar_dirs[keep]  # ego frame
        r = t[keep] + (rng.normal(0.0, 0.02 + 0.04 * w.rain, int(keep.sum())) if w.rain > 0 else 0.0)
        pts = d * r[:, None] + np.array([lid.x_m, lid.y_m, lid.z_m], np.float32)  # (P, 3) ego frame
        sem = hits.sem[sl][keep]
        ng = hits.ng[sl][keep]
        cos_inc = np.abs(np.einsum("ij,ij->i", ng, world_dirs[keep])) / np.maximum(np.linalg.norm(ng, axis=1), 1e-9)
        intensity = S.REFLECTIVITY[sem] * (0.3 + 0.7 * cos_inc) * np.exp(-0.004 * r) * (1.0 - 0.3 * w.rain)
        return np.column_stack([pts, intensity]).astype(np.float32), sem


def _rotated_fwd(fwd_ego: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * fwd_ego[0] - s * fwd_ego[1], s * fwd_ego[0] + c * fwd_ego[1], 0.0], dtype=np.float32)


def _rain_streaks(img: np.ndarray, rain: float, rng) -> np.ndarray:
    """Bright, slanted streaks; their number grows with the rain (deterministic for a seed and step)."""
    h, w, _ = img.shape
    n = int(rain * h * w / 120)
    if n == 0:
        return img
    out = img.copy()
    x = rng.integers(0, w, n)
    y = rng.integers(0, h, n)
    length = rng.integers(max(2, h // 40), max(3, h // 12), n)
    for k in range(int(length.max())):
        yy, xx = y + k, x + k // 4
        ok = (yy < h) & (xx < w) & (k < length)
        out[yy[ok], xx[ok]] = out[yy[ok], xx[ok]] * 0.6 + 0.4 * 0.85
    return out * (1.0 - 0.15 * rain)
