"""A PyTorch ``Dataset`` over instruction clips written by ``langauto collect``.

Each item is one clip: up to ``history`` frames ending at the clip's last frame (the frames
before the clip's start are not used), with

- ``rgb``: (T, 4, 3, H, W) uint8, cameras front/left/right/rear
- ``lidar``: (T, P, 4) float32, cut or zero-padded to ``lidar_points`` (x, y, z, intensity, ego frame)
- ``speed``: (T,) float32 m/s
- ``waypoints``: (5, 2) float32, the ego's positions 0.5 s, 1.0 s, ... 2.5 s after the last frame,
  in the last frame's ego frame (x forward, y left, metres)
- ``completed``: (T,) int64, 1 on the clip's last frame when the instruction is done there, else 0
- ``instruction``: the text exactly as the harness showed it (the same vocabulary at evaluation);
  ``instruction_id``, ``misleading``
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

CAMERAS = ("front", "left", "right", "rear")
WAYPOINT_STEPS = (5, 10, 15, 20, 25)  # 0.5 s apart at 10 Hz, from the 50 future positions


class ClipDataset(Dataset):
    def __init__(self, root: str | Path, history: int = 40, lidar_points: int = 4096, include_misleading: bool = True):
        self.root = Path(root)
        self.history, self.lidar_points = history, lidar_points
        self.items: list[tuple[Path, dict]] = []
        index = self.root / "index.json"
        episodes = json.loads(index.read_text()) if index.exists() else []
        for ep in episodes:
            ep_dir = self.root / ep["route_id"]
            clips = json.loads((ep_dir / "clips.json").read_text())["clips"]
            for clip in clips:
                if clip["misleading"] and not include_misleading:
                    continue
                if (ep_dir / "frames" / f"{clip['end']:06d}").exists():
                    self.items.append((ep_dir, clip))

    def __len__(self) -> int:
        return len(self.items)

    def _frame(self, ep_dir: Path, k: int) -> tuple[np.ndarray, np.ndarray, dict]:
        from PIL import Image

        f = ep_dir / "frames" / f"{k:06d}"
        rgb = np.stack([np.asarray(Image.open(f / f"rgb_{c}.jpg").convert("RGB")) for c in CAMERAS])  # (4, H, W, 3)
        pts = np.load(f / "lidar.npy").astype(np.float32)  # (P', 4)
        lidar = np.zeros((self.lidar_points, 4), dtype=np.float32)
        lidar[: min(len(pts), self.lidar_points)] = pts[: self.lidar_points]
        return rgb, lidar, json.loads((f / "measurements.json").read_text())

    def __getitem__(self, i: int) -> dict:
        ep_dir, clip = self.items[i]
        first = max(clip["start"], clip["end"] - self.history + 1)
        frames = [self._frame(ep_dir, k) for k in range(first, clip["end"] + 1)]
        rgb = torch.from_numpy(np.stack([f[0] for f in frames])).permute(0, 1, 4, 2, 3)  # (T, 4, 3, H, W)
        lidar = torch.from_numpy(np.stack([f[1] for f in frames]))  # (T, P, 4)
        speed = torch.tensor([f[2]["speed"] for f in frames], dtype=torch.float32)  # (T,)
        future = frames[-1][2]["future_waypoints"]  # 50 x (x, y), last frame's ego frame
        waypoints = torch.tensor([future[k - 1] for k in WAYPOINT_STEPS], dtype=torch.float32)  # (5, 2)
        completed = torch.zeros(len(frames), dtype=torch.long)  # (T,)
        if clip.get("completed", True):  # not when the clip was cut by the 20 s cap or the episode's end
            completed[-1] = 1
        return {"rgb": rgb, "lidar": lidar, "speed": speed, "waypoints": waypoints, "completed": completed,
                "instruction": clip["text"], "instruction_id": clip["id"], "misleading": clip["misleading"]}
