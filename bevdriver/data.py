"""PyTorch datasets over a ``langauto collect`` folder, read through the contract in :mod:`langauto.dataset`.

Frames are decoded by ``langauto.dataset.read_frame`` (JPEG q90 cameras, float16 LiDAR) and turned
into tensors by :func:`frame_inputs`, the same two steps an agent takes on a live frame
(``frame_inputs(live_frame(obs.cameras, obs.lidar), n)``): training and evaluation see identical inputs.

:class:`ClipDataset`, one item per instruction clip: the last ``history`` frames of the clip (frames
before the clip's start are not used), padded at the end to ``history`` frames when ``pad``:

- ``rgb``: (T, 4, 3, H, W) uint8, cameras front/left/right/rear
- ``lidar``: (T, P, 4) float32 (x, y, z, intensity, ego frame), cut or zero-padded to ``lidar_points``
  (:func:`langauto.dataset.fixed_points`); ``lidar_valid``: (T, P) bool, real points
- ``speed``: (T,) float32 m/s
- ``waypoints``: (T, 5, 2) float32: for EACH frame, its own next positions 0.5, 1.0, ... 2.5 s later,
  in that frame's ego frame (x forward, y left, m); ``waypoint_valid``: (T, 5) bool, positions the
  ego actually drove (False past the episode's end, where the recorder repeats the last position)
- ``brake``: (T,) int64, 1 where the expert brakes (``should_brake``: its brake > 0.3; the optional
  brake flag's target)
- ``completed``: (T,) int64, 1 on the clip's last frame when its instruction is done there, else 0
  (a clip ends where its instruction is done, so no frame after completion is in a clip)
- ``valid``: (T,) bool, real frames (False on padding; every padded tensor is zero there)
- ``frame``: (T,) int64, the frames' steps in the episode (-1 on padding)
- ``instruction``: the text exactly as the harness showed it (the same vocabulary at evaluation);
  ``instruction_id`` (int), ``misleading`` (bool)

:class:`FrameDataset`, one item per recorded frame, for the BEV encoder's pre-training:

- ``rgb`` (4, 3, H, W) uint8, ``lidar`` (P, 4) float32, ``lidar_valid`` (P,) bool, as above
- ``detection``: (20, 20, 7) float32 InterFuser grid; ``light_state``: int64 index into
  ``langauto.dataset.LIGHT_CLASSES`` (red, yellow, green, none; an unlit light is none);
  ``stop_sign``, ``junction``: int64 0/1
- ``semantic``: (H, W) uint8 CARLA class ids of the front camera (``.long()`` for the loss)
- ``road``: (20, 20) int64 road layout of the detection area (:func:`road_grid`, from the birdview)
- ``episode``, ``frame``: int64, the episode's index in ``episodes`` and the frame's step (for the
  temporal contrastive loss: frames of one episode, near or far in steps)
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch.utils.data import Dataset

from bevdriver.config import ROAD_CLASSES
from langauto import dataset as D
from langauto.dataset import CAMERAS, WAYPOINT_STEPS, FrameArrays  # noqa: F401  (re-exported)


def road_grid(birdview, span_m: float = 40.0, ahead_m: float = 28.0) -> torch.Tensor:
    """The road layout of the detection area (18 m ahead to 2 m behind, 10 m each side: 20 x 20 cells
    of 1 m, row 0 farthest ahead, column 0 farthest left, as the detection grid) from a birdview
    (S, S) of CARLA class ids (rows ahead -> behind, columns left -> right, ``span_m`` across, reaching
    ``ahead_m`` ahead, centred across: the rigs' 160 px x 0.25 m): (20, 20) int64 index into ``ROAD_CLASSES``, a cell
    being road_line if any of its pixels is a marking, else its most frequent of road (vehicles on it
    count as road), sidewalk, other."""
    from sumo_scenarios.sensors.semantic import ROAD, ROAD_LINE, SIDEWALK, VEHICLE

    bev = torch.as_tensor(birdview).long()  # (S, S)
    size = bev.shape[0]
    resolution_m = span_m / size
    px = int(round(1.0 / resolution_m))  # pixels per 1 m cell
    r0 = int(round((ahead_m - 18.0) / resolution_m))
    c0 = int(round((size * resolution_m / 2 - 10.0) / resolution_m))
    crop = bev[r0:r0 + 20 * px, c0:c0 + 20 * px]  # (20 px, 20 px)
    if px < 1 or abs(px * resolution_m - 1.0) > 1e-6 or crop.shape != (20 * px, 20 * px):
        raise ValueError(f"birdview {tuple(bev.shape)} does not cover the 20 x 20 m detection area")
    cls = torch.zeros_like(crop)  # other
    cls[(crop == ROAD) | (crop == VEHICLE)] = 1
    cls[crop == ROAD_LINE] = 2
    cls[crop == SIDEWALK] = 3
    cells = cls.view(20, px, 20, px).permute(0, 2, 1, 3).reshape(20, 20, px * px)  # (20, 20, px*px)
    counts = torch.stack([(cells == k).sum(-1) for k in range(len(ROAD_CLASSES))], -1)  # (20, 20, 4)
    out = counts[..., [0, 1, 3]].argmax(-1)  # (20, 20) most frequent of other / road / sidewalk
    out = torch.tensor([0, 1, 3])[out]
    out[counts[..., 2] > 0] = 2  # a marking anywhere in the cell
    return out


def frame_inputs(frame: FrameArrays, lidar_points: int) -> dict[str, torch.Tensor]:
    """Model inputs of one frame: rgb (4, 3, H, W) uint8, lidar (P, 4) float32, lidar_valid (P,) bool."""
    pts, valid = D.fixed_points(frame.lidar, lidar_points)
    return {"rgb": torch.from_numpy(frame.rgb).permute(0, 3, 1, 2),  # (4, H, W, 3) -> (4, 3, H, W)
            "lidar": torch.from_numpy(pts), "lidar_valid": torch.from_numpy(valid)}


def light_label(meas: dict) -> int:
    """A frame's light target (LIGHT_CLASSES index) from its measurements: ``light_state`` (before format 2,
    ``affected_light_state``: the same 40 m rule)."""
    return D.light_class(meas["light_state"] if "light_state" in meas else meas["affected_light_state"])


def _episodes(root: Path) -> list[Path]:
    index = root / "index.json"
    episodes = D.read_json(index, list) if index.exists() else []
    if not all(isinstance(ep, dict) and isinstance(ep.get("route_id"), str) and ep["route_id"] for ep in episodes):
        raise ValueError(f"{index}: expected a list of {{\"route_id\": name, ...}} entries")
    return [root / ep["route_id"] for ep in episodes]


def roots_of(data) -> list[Path]:
    """The dataset folders of ``data``: one folder, or several (a distillation round's collection beside
    the earlier ones), each written by ``langauto collect``; a folder named twice is an error."""
    roots = [Path(data)] if isinstance(data, (str, Path)) else [Path(r) for r in data]
    if not roots:
        raise ValueError("--data: expected at least one dataset folder")
    seen = set()
    for r in roots:
        if not (r / "index.json").exists():
            raise ValueError(f"{r}: no index.json (expected a dataset folder written by langauto collect)")
        if r.resolve() in seen:
            raise ValueError(f"{r}: named twice in --data")
        seen.add(r.resolve())
    return roots


def episodes_in(data) -> list[Path]:
    """Every episode folder of ``data`` (one dataset folder or several: see :func:`roots_of`), in order."""
    return [ep for root in roots_of(data) for ep in _episodes(root)]


def lane_target(meas: dict) -> torch.Tensor:
    """(2,) float32: the car's place in its lane (``route_offset_m``, ``route_heading_rad``; recorder
    format 3), NaN where the frame was recorded without them (the lane loss then refuses the data)."""
    if "route_offset_m" not in meas or "route_heading_rad" not in meas:
        return torch.full((2,), float("nan"))
    return torch.tensor([float(meas["route_offset_m"]), float(meas["route_heading_rad"])])


class ClipDataset(Dataset):
    def __init__(self, root: str | Path, history: int = 40, lidar_points: int = 4096, include_misleading: bool = True,
                 pad: bool = True, waypoint_target: str = "driven"):
        if history < 1 or lidar_points < 1:
            raise ValueError(f"history and lidar_points: expected >= 1, got {history}, {lidar_points}")
        self.root, self.waypoint_target = Path(root), D.checked_target(waypoint_target)
        self.history, self.lidar_points, self.pad = history, lidar_points, pad
        self.items: list[tuple[Path, dict]] = []
        for ep_dir in _episodes(self.root):
            for clip in D.read_clips(ep_dir):
                if clip.get("misleading", False) and not include_misleading:
                    continue
                if D.frame_dir(ep_dir, clip["end"]).exists():
                    self.items.append((ep_dir, clip))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        ep_dir, clip = self.items[i]
        first = max(clip["start"], clip["end"] - self.history + 1)
        steps = list(range(first, clip["end"] + 1))
        n, t = len(steps), (self.history if self.pad else len(steps))
        out = None
        speed = torch.zeros(t)  # (T,)
        waypoints = torch.zeros(t, len(WAYPOINT_STEPS), 2)  # (T, 5, 2)
        waypoint_valid = torch.zeros(t, len(WAYPOINT_STEPS), dtype=torch.bool)  # (T, 5)
        brake = torch.zeros(t, dtype=torch.long)  # (T,)
        for j, step in enumerate(steps):
            folder = D.frame_dir(ep_dir, step)
            with D.reading(folder):
                x = frame_inputs(D.read_frame(folder), self.lidar_points)
                if out is None:  # (T, ...) zeros: padding stays zero
                    out = {k: torch.zeros((t, *v.shape), dtype=v.dtype) for k, v in x.items()}
                for k, v in x.items():
                    out[k][j] = v
                meas = D.read_measurements(folder)
                speed[j] = meas["speed"]
                wp, ok = D.frame_waypoints(meas, self.waypoint_target)  # (5, 2), (5,): ok where really driven
                waypoints[j], waypoint_valid[j] = torch.from_numpy(wp), torch.from_numpy(ok)
                brake[j] = int(meas["should_brake"])
        completed = torch.zeros(t, dtype=torch.long)  # (T,)
        if clip.get("completed", True):  # not when the clip was cut by the 20 s cap or the episode's end
            completed[n - 1] = 1
        valid = torch.arange(t) < n  # (T,)
        frame = torch.full((t,), -1, dtype=torch.long)
        frame[:n] = torch.tensor(steps)
        return {**out, "speed": speed, "waypoints": waypoints, "waypoint_valid": waypoint_valid,
                "brake": brake, "completed": completed, "valid": valid, "frame": frame, "instruction": clip["text"],
                "instruction_id": clip["id"], "misleading": clip["misleading"]}


class FrameDataset(Dataset):
    def __init__(self, root: str | Path, lidar_points: int = 4096, semantic_camera: str = "front"):
        if semantic_camera not in D.LABEL_CAMERAS:
            raise ValueError(f"semantic_camera: expected one of {D.LABEL_CAMERAS}, got {semantic_camera!r}")
        self.root = Path(root)
        self.lidar_points, self.semantic_camera = lidar_points, semantic_camera
        self.episodes = _episodes(self.root)
        self.index: list[tuple[int, int]] = []  # (episode, step), steps ascending within an episode
        for e, ep_dir in enumerate(self.episodes):
            with D.reading(ep_dir / D.FRAMES_DIR):
                steps = sorted(int(p.name) for p in (ep_dir / D.FRAMES_DIR).iterdir() if p.name.isdigit())
            self.index.extend((e, s) for s in steps)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        e, step = self.index[i]
        folder = D.frame_dir(self.episodes[e], step)
        with D.reading(folder):
            return self._item(folder, e, step)

    def _item(self, folder: Path, e: int, step: int) -> dict:
        meas = D.read_measurements(folder)
        return {**frame_inputs(D.read_frame(folder), self.lidar_points),
                "detection": torch.from_numpy(D.read_detection(folder)),  # (20, 20, 7)
                "light_state": torch.tensor(light_label(meas)),
                "stop_sign": torch.tensor(int(meas["is_stop_sign_present"])),
                "junction": torch.tensor(int(meas["is_junction"])),
                "semantic": torch.from_numpy(D.read_semantic(folder, self.semantic_camera)),  # (H, W) uint8
                "road": road_grid(D.read_birdview(folder)),  # (20, 20) int64 ROAD_CLASSES
                "lane": lane_target(meas),  # (2,) offset m, heading rad
                "episode": torch.tensor(e), "frame": torch.tensor(step)}
