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
from sumo_scenarios.sensors.raycast import DynamicScene, StaticCaster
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
    depth_m: np.ndarray  # (H, W) float32, along the optical axis
    semantic: np.ndarray  # (H, W) uint8 CARLA class ids


@dataclass(frozen=True)
class SensorFrame:
    step: int
    weather: str
    cameras: dict[str, CameraImage]
    lidar: np.ndarray  # (P, 4) float32: x, y, z (ego frame, m), intensity 0..1
    lidar_semantic: np.ndarray  # (P,) uint8
    labels: Labels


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


class Sensors:
    """The rig for one town: the static scene and Embree built once, then ``render`` per frame."""

    def __init__(self, files: TownFiles, rig: RigConfig = RigConfig(), weather: str = "ClearNoon", seed: int = 0,
                 scene: StaticScene | None = None):
        self.rig, self.seed = rig, seed
        self.look: WeatherLook = look(weather)
        self.scene = scene or load_scene(files)
        self.caster = StaticCaster(self.scene.tris, self.scene.sem, self.scene.rgb, self.scene.lamp)
        self._cam_dirs = [c.ray_dirs() for c in rig.cameras]  # ego frame, each (H*W, 3)
        self._cam_fwd = [c.forward() for c in rig.cameras]
        self._lidar_dirs = rig.lidar.ray_dirs()  # (C*A, 3)
        n_bev = rig.bev_size
        res = rig.bev_resolution_m
        rows = (np.arange(n_bev) + 0.5) * res  # distance from the raster's far edge
        xs = rig.bev_ahead_m - rows  # (S,) forward coordinate of each row, top row = ahead
        ys = (n_bev / 2 - (np.arange(n_bev) + 0.5)) * res  # (S,) left coordinate of each column
        gx, gy = np.meshgrid(xs, ys, indexing="ij")  # (S, S)
        self._bev_xy = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)  # (S*S, 2) ego frame
        self._sun = self._sun_dir()

    # -------------------------------------------------------------- one frame
    def rays(self, ego) -> tuple[np.ndarray, np.ndarray, list[slice]]:
        """Every ray of the rig for ego pose ``ego`` (world frame): origins, dirs, a slice per sensor."""
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)
        base = np.array([ego.x_m, ego.y_m, ego.z_m], dtype=np.float32)
        origins, dirs, slices, n = [], [], [], 0
        mounts = [(cam.x_m, cam.y_m, cam.z_m) for cam in self.rig.cameras]
        lid = self.rig.lidar
        for mount, d in zip(mounts + [(lid.x_m, lid.y_m, lid.z_m)], self._cam_dirs + [self._lidar_dirs]):
            o = base + rot @ np.asarray(mount, dtype=np.float32)
            origins.append(np.broadcast_to(o, d.shape))
            dirs.append(d @ rot.T)
            slices.append(slice(n, n + len(d)))
            n += len(d)
        bev = self._bev_xy @ rot[:2, :2].T + base[:2]  # (S*S, 2) world
        # from just above the ego's roof, so a tunnel shows its road, not the ground above it
        origins.append(np.column_stack([bev, np.full(len(bev), ego.z_m + BEV_ABOVE_M, np.float32)]))
        dirs.append(np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), (len(bev), 3)))
        slices.append(slice(n, n + len(bev)))
        return (np.ascontiguousarray(np.concatenate(origins), dtype=np.float32),
                np.ascontiguousarray(np.concatenate(dirs), dtype=np.float32), slices)

    def render(self, state, signals: dict[str, str] | None = None) -> SensorFrame:
        """Render ``state`` (a WorldState); ``signals`` maps tls id -> SUMO state string (e.g. 'GGrr')."""
        ego = state.ego
        origins, dirs, slices = self.rays(ego)
        dyn = DynamicScene(*actor_geometry(state.actors))
        hits = self.caster.cast(origins, dirs, dyn, slices)
        lamp_rgb = self._lamp_colours(signals or {})
        rng = np.random.default_rng([self.seed, state.step])
        cams = {}
        for k, cam in enumerate(self.rig.cameras):
            sl = slices[k]
            cams[cam.name] = self._camera(cam, k, hits, sl, dirs[sl], lamp_rgb, rng, ego)
        lid_sl = slices[len(self.rig.cameras)]
        lidar, lidar_sem = self._lidar(hits, lid_sl, dirs[lid_sl], rng)
        bev_sl = slices[-1]
        bev = np.where(np.isfinite(hits.t_m[bev_sl]), hits.sem[bev_sl], S.UNLABELED).reshape(
            self.rig.bev_size, self.rig.bev_size)
        labels = compute_labels(state, self.scene.geometry, bev)
        return SensorFrame(state.step, self.look.name, cams, lidar, lidar_sem, labels)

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
        top = top + (grey - top) * w.cloudiness
        horizon = horizon + (grey - horizon) * w.cloudiness
        return horizon + (top - horizon) * np.sqrt(up)

    def _lamp_colours(self, signals: dict[str, str]) -> np.ndarray:
        out = np.zeros((len(self.scene.heads), 3), dtype=np.float32)
        names = {"r": "red", "R": "red", "y": "yellow", "Y": "yellow", "g": "green", "G": "green"}
        for i, head in enumerate(self.scene.heads):
            st = signals.get(head.tls_id, "")
            chars = [st[k] for k in head.link_indices if k < len(st)]
            state = "green" if any(ch in "gG" for ch in chars) else (
                "yellow" if any(ch in "yY" for ch in chars) else ("red" if chars else "off"))
            out[i] = np.asarray(LAMP_RGB[names.get(state[0], state)], dtype=np.float32) / 255.0
        return out

    def _camera(self, cam, k: int, hits, sl: slice, dirs: np.ndarray, lamp_rgb: np.ndarray, rng, ego) -> CameraImage:
        w = self.look
        t = hits.t_m[sl]
        hit = np.isfinite(t)
        sem = hits.sem[sl]
        albedo = hits.rgb[sl].astype(np.float32) / 255.0  # (n, 3)
        normal = hits.normal[sl]
        sun, amb = self._light()
        lam = np.clip(normal @ self._sun, 0.0, 1.0)[:, None]  # (n, 1)
        light = amb[None, :] * (0.6 + 0.4 * np.clip(normal[:, 2:3], 0, 1)) + sun[None, :] * lam
        if w.night:  # the ego's headlights: a cone ahead of the car, falling off with distance
            fwd = np.array([math.cos(ego.yaw_rad), math.sin(ego.yaw_rad), 0.0], dtype=np.float32)
            cone = np.clip((dirs @ fwd - 0.75) / 0.25, 0.0, 1.0)[:, None]
            light = light + cone * 1.6 / (1.0 + (np.nan_to_num(t, posinf=1e3)[:, None] / 18.0) ** 2)
        colour = albedo * light
        if w.wetness > 0:  # wet asphalt: darker, and it mirrors the sky
            road = (sem == S.ROAD)[:, None]
            refl = self._sky(dirs * np.array([1, 1, -1], np.float32))
            colour = np.where(road, colour * (1 - 0.45 * w.wetness) + 0.25 * w.wetness * refl * (
                0.3 if w.night else 1.0), colour)
        lamps = hits.lamp[sl]
        lit = lamps >= 0
        if lit.any():  # lamps glow whatever the light
            colour[lit] = lamp_rgb[lamps[lit]] * (1.0 if not w.night else 1.3)
        sky = self._sky(dirs)
        colour = np.where(hit[:, None], colour, sky)
        fog = 1.0 - np.exp(-np.nan_to_num(t, posinf=1e4) / w.visibility_m)[:, None]  # (n, 1)
        haze = sky.mean(axis=0) if not w.night else np.array([0.03, 0.035, 0.05])
        colour = np.where(hit[:, None], colour * (1 - fog) + haze * fog, colour)
        img = np.clip(colour, 0.0, 1.0).reshape(cam.height, cam.width, 3)
        if w.rain > 0:
            img = _rain_streaks(img, w.rain, rng)
        rgb = (np.sqrt(img) * 255.0 + 0.5).astype(np.uint8)  # gamma 2
        depth = np.where(hit, t * (dirs @ _rotated_fwd(self._cam_fwd[k], ego.yaw_rad)), SKY_DEPTH_M)
        return CameraImage(rgb, depth.reshape(cam.height, cam.width).astype(np.float32),
                           sem.reshape(cam.height, cam.width))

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
        cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal[sl][keep], world_dirs[keep]))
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
