"""Fit the LiDAR lane head (``bevdriver.lane``) on recorded frames.

``bevdriver train-lane --data D [D ...] --out OUT``: every ``stride``-th frame of every episode is
rastered once (``lane_raster``) with its labels from the recording (``route_offset_m``,
``route_heading_rad``, ``is_junction``); episodes of the ``val_towns`` are held out and give the
figures in ``OUT/run.json``. The offset and heading are fitted on frames outside junctions within
``max_offset_m`` of the centre (beyond about half a lane the car is in another lane, which the
LiDAR cannot tell from its own); the junction flag on every frame. Each batch is mirrored (y -> -y:
the labels change sign) half the time, and with probability ``pose_p`` resampled as seen from a
pose moved up to ``shift_m`` sideways and turned up to ``yaw_rad`` (the labels moved with it), so the
head sees more of the offsets a drifting student reaches than the expert's driving holds.

Writes ``OUT/lane`` (the lane folder the agent reads: ``langauto run --agent bevdriver
--agent-option lane=OUT/lane``), ``OUT/train_log.jsonl`` and ``OUT/run.json``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from bevdriver.data import episodes_in
from bevdriver.lane import HEADING_SCALE, LaneConfig, LaneNet, lane_raster, save_lane
from langauto import dataset as D
from sumo_scenarios.configs import add_flags, check_numbers, flag_values, from_known

OFFSET_BINS_M = (0.0, 0.3, 0.6, 1.0, 1.6)  # the held-out figures per |offset| bin


@dataclass(frozen=True)
class LaneTrainConfig:
    steps: int = 5000
    batch_size: int = 64
    lr: float = 2e-3  # the one-cycle schedule's peak
    weight_decay: float = 1e-4
    stride: int = 2  # every this-th frame of an episode
    max_offset_m: float = 1.6  # offset / heading targets only within this of the centre
    pose_p: float = 0.7  # share of samples seen from a moved pose
    shift_m: float = 1.2  # ... moved up to this sideways
    yaw_rad: float = 0.15  # ... and turned up to this
    junction_weight: float = 0.3
    val_towns: str = "Town10"  # comma-separated towns held out for the figures ("": none)
    log_every: int = 100
    seed: int = 0
    threads: int = 1

    def __post_init__(self):
        check_numbers(self, skip=("val_towns", "seed", "pose_p"))
        if not 0.0 <= self.pose_p <= 1.0:
            raise ValueError(f"pose_p: expected a probability in [0, 1], got {self.pose_p!r}")
        if type(self.seed) is not int or self.seed < 0:
            raise ValueError(f"seed: expected an int >= 0, got {self.seed!r}")

    @property
    def held_towns(self) -> tuple[str, ...]:
        return tuple(t.strip() for t in self.val_towns.split(",") if t.strip())

    @classmethod
    def from_dict(cls, d: dict) -> "LaneTrainConfig":
        return from_known(cls, d, "LaneTrainConfig")


def load_frames(data, cfg: LaneTrainConfig, lane: LaneConfig) -> dict[str, tuple[str, torch.Tensor, torch.Tensor]]:
    """Per episode folder: (town, rasters (N, 3, R, W) float16, labels (N, 3): offset_m, heading_rad, junction)."""
    out = {}
    for ep in episodes_in(data):
        # the town (for the held-out towns) from the recorder's episode.json; an episode without one is trained on
        town = D.read_json(ep / "episode.json").get("town", "") if (ep / "episode.json").exists() else ""
        rasters, labels = [], []
        for folder in sorted((ep / D.FRAMES_DIR).iterdir())[::cfg.stride]:
            meas = D.read_measurements(folder)
            with D.reading(folder / D.MEASUREMENTS_FILE):
                label = [float(meas["route_offset_m"]), float(meas["route_heading_rad"]), float(bool(meas["is_junction"]))]
            rasters.append(lane_raster(D.read_lidar(folder), lane).astype(np.float16))
            labels.append(label)
        if rasters:
            out[str(ep)] = (town, torch.from_numpy(np.stack(rasters)), torch.tensor(labels, dtype=torch.float32))
    if not out:
        raise ValueError(f"{data}: no frames (expected dataset folders written by langauto collect, recorder format 3+)")
    return out


def moved_pose(raster: torch.Tensor, labels: torch.Tensor, shift_m: torch.Tensor, yaw_rad: torch.Tensor,
               lane: LaneConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Rasters (B, 3, R, W) as seen by an ego moved ``shift_m`` (B,) to its left and turned ``yaw_rad`` (B,)
    left: each new cell at p' takes the old cell at R(yaw) p' + (0, shift); labels: offset + shift, heading
    + yaw (the lane taken as straight near the car)."""
    rows, cols = lane.shape
    x = lane.ahead_m - (torch.arange(rows) + 0.5) * lane.cell_m  # (R,) cell centres ahead
    y = lane.side_m - (torch.arange(cols) + 0.5) * lane.cell_m  # (W,)
    gx, gy = torch.meshgrid(x, y, indexing="ij")  # (R, W)
    c, s = torch.cos(yaw_rad)[:, None, None], torch.sin(yaw_rad)[:, None, None]
    sx, sy = gx * c - gy * s, gx * s + gy * c + shift_m[:, None, None]  # (B, R, W) where each cell samples
    col, row = (lane.side_m - sy) / lane.cell_m, (lane.ahead_m - sx) / lane.cell_m
    grid = torch.stack([col / cols * 2 - 1, row / rows * 2 - 1], -1)  # (B, R, W, 2) grid_sample's (u, v)
    moved = F.grid_sample(raster, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    labels = labels.clone()
    labels[:, 0] += shift_m
    labels[:, 1] += yaw_rad
    return moved, labels


def lane_loss(out: torch.Tensor, labels: torch.Tensor, cfg: LaneTrainConfig) -> tuple[torch.Tensor, dict]:
    """Smooth L1 on offset and scaled heading (lane frames only), BCE on the junction flag."""
    lane = (labels[:, 2] < 0.5) & (labels[:, 0].abs() < cfg.max_offset_m)
    if lane.any():
        off = F.smooth_l1_loss(out[lane, 0], labels[lane, 0], beta=0.2)
        head = F.smooth_l1_loss(out[lane, 1], labels[lane, 1] * HEADING_SCALE, beta=0.2)
    else:
        off = head = out[:, 0].sum() * 0.0
    junction = F.binary_cross_entropy_with_logits(out[:, 2], labels[:, 2])
    return off + head + cfg.junction_weight * junction, {"offset": float(off.detach()), "heading": float(head.detach()),
                                                         "junction": float(junction.detach())}


@torch.no_grad()
def figures(net: LaneNet, rasters: torch.Tensor, labels: torch.Tensor, cfg: LaneTrainConfig, batch: int = 256) -> dict:
    """Held-out figures: offset / heading errors on lane frames (and per |offset| bin), junction accuracy."""
    net.eval()
    out = torch.cat([net(rasters[i:i + batch].float()) for i in range(0, len(rasters), batch)])
    net.train()
    off, head, p_junction = out[:, 0], out[:, 1] / HEADING_SCALE, torch.sigmoid(out[:, 2])
    lane = (labels[:, 2] < 0.5) & (labels[:, 0].abs() < cfg.max_offset_m)

    def r2(pred, true):
        var = float(((true - true.mean()) ** 2).mean())
        return round(1.0 - float(((pred - true) ** 2).mean()) / var, 3) if var > 0 else None

    bins = []
    for lo, hi in zip(OFFSET_BINS_M, OFFSET_BINS_M[1:]):
        k = lane & (labels[:, 0].abs() >= lo) & (labels[:, 0].abs() < hi)
        if k.any():
            bins.append({"abs_offset_m": [lo, hi], "frames": int(k.sum()),
                         "offset_mae_m": round(float((off[k] - labels[k, 0]).abs().mean()), 3)})
    return {"frames": len(labels), "lane_frames": int(lane.sum()),
            "offset_mae_m": round(float((off[lane] - labels[lane, 0]).abs().mean()), 3) if lane.any() else None,
            "offset_r2": r2(off[lane], labels[lane, 0]) if lane.any() else None,
            "heading_mae_deg": round(float((head[lane] - labels[lane, 1]).abs().mean()) * 57.2958, 2) if lane.any()
            else None,
            "heading_r2": r2(head[lane], labels[lane, 1]) if lane.any() else None,
            "junction_accuracy": round(float(((p_junction > 0.5) == (labels[:, 2] > 0.5)).float().mean()), 4),
            "offset_bins": bins}


def train_lane(cfg: LaneTrainConfig, data, out: Path, lane: LaneConfig = LaneConfig(), progress: bool = True) -> Path:
    """Fit a lane head; returns its lane folder (OUT/lane)."""
    from bevdriver.train import PartsMean, _bar

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    episodes = load_frames(data, cfg, lane)
    held = sorted(e for e, (town, _, _) in episodes.items() if town in cfg.held_towns)
    train = [e for e in sorted(episodes) if e not in held]
    if not train:
        raise ValueError(f"val_towns: {cfg.val_towns!r} holds out every episode; none is left to train on")
    rasters = torch.cat([episodes[e][1] for e in train])  # (N, 3, R, W) float16
    labels = torch.cat([episodes[e][2] for e in train])  # (N, 3)
    load_s = time.perf_counter() - t0
    net = LaneNet(lane)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.steps)
    g = torch.Generator().manual_seed(cfg.seed)
    log = (out / "train_log.jsonl").open("w")
    bar, window = _bar(cfg.steps, "lane head", progress), PartsMean(cfg.log_every, cfg.steps)
    for step in range(1, cfg.steps + 1):
        idx = torch.randint(0, len(labels), (cfg.batch_size,), generator=g)
        x, y = rasters[idx].float(), labels[idx].clone()
        flip = torch.rand(cfg.batch_size, generator=g) < 0.5  # the mirror image: y -> -y
        x[flip] = x[flip].flip(-1)
        y[flip, :2] *= -1
        moved = (torch.rand(cfg.batch_size, generator=g) < cfg.pose_p).float()
        shift = (torch.rand(cfg.batch_size, generator=g) * 2 - 1) * cfg.shift_m * moved
        yaw = (torch.rand(cfg.batch_size, generator=g) * 2 - 1) * cfg.yaw_rad * moved
        x, y = moved_pose(x, y, shift, yaw, lane)
        loss, parts = lane_loss(net(x), y, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        means = window.add(step, parts)
        if means is not None:
            log.write(json.dumps({"step": step, **{n: round(v, 5) for n, v in means.items()}}) + "\n")
            log.flush()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    log.close()
    run = {"train": dataclasses.asdict(cfg), "data": [str(d) for d in ([data] if isinstance(data, (str, Path))
                                                                          else data)],
           "train_frames": len(labels), "held_out_episodes": [f"{Path(e).parent.name}/{Path(e).name}" for e in held],
           "load_s": round(load_s, 1), "wall_s": round(time.perf_counter() - t0, 1),
           "held_out": figures(net, torch.cat([episodes[e][1] for e in held]),
                               torch.cat([episodes[e][2] for e in held]), cfg) if held else {}}
    (out / "run.json").write_text(json.dumps(run, indent=1))
    return save_lane(net, out / "lane", {"run": {k: run[k] for k in ("train", "data", "train_frames", "held_out")}})


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="bevdriver train-lane", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", help="dataset folders written by langauto collect")
    p.add_argument("--out", required=True, help="the run folder")
    add_flags(p, LaneTrainConfig)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    cfg = LaneTrainConfig(**flag_values(a, LaneTrainConfig))
    print(train_lane(cfg, a.data, Path(a.out), progress=not a.quiet))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
