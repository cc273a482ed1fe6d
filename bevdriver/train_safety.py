"""Fit the safety heads (``bevdriver.safety``) on a trained checkpoint's frozen encoder.

``bevdriver train-safety --data D/train --init CKPT --out OUT``: every frame's encoder tokens are
cached once (``train.cache_features``, the same cache as stage 2), each frame's labels read from the
recording (detection grid, light state, in a junction, the road layout: ``road_grid`` of the birdview), and the heads fitted alone: every other
weight stays as ``--init`` had it (tested). The last ``val_episodes`` episodes (by name) are held out
and give the figures in ``OUT/run.json``: occupancy precision / recall per cell at the rule's
threshold, light accuracy, P(red or yellow) precision / recall, junction accuracy, road-layout
accuracy and off-road precision / recall per cell.

Writes ``OUT/checkpoint`` (``--init`` plus the heads, its controller settings, and the rule's
``SafetyConfig`` under ``"safety"``), ``OUT/train_log.jsonl``, ``OUT/loss.png``, ``OUT/run.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bevdriver.checkpoint import load_checkpoint, save_checkpoint
from bevdriver.data import _episodes, light_label, road_grid
from bevdriver.pretrain_heads import DET_GRID
from bevdriver.safety import OFFROAD_CLASSES, STOP_CLASSES, SafetyConfig, p_offroad, safety_loss
from langauto import dataset as D
from langauto.control import PIDConfig
from sumo_scenarios.configs import add_flags, check_numbers, flag_values, from_known


@dataclass(frozen=True)
class SafetyTrainConfig:
    steps: int = 2000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.01
    val_episodes: int = 2  # held out for the figures (0: none)
    lidar_points: int = 0  # points per frame for the cached tokens (0: the checkpoint's own, as the agent uses)
    log_every: int = 50
    seed: int = 0
    threads: int = 2

    def __post_init__(self):
        check_numbers(self, skip=("val_episodes", "lidar_points", "seed"))
        for name in ("val_episodes", "lidar_points"):
            if type(getattr(self, name)) is not int or getattr(self, name) < 0:
                raise ValueError(f"{name}: expected an int >= 0, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "SafetyTrainConfig":
        return from_known(cls, d, "SafetyTrainConfig")


def labels_of(features: dict) -> dict[Path, tuple]:
    """Per cached episode folder: (detection (N, 20, 20, 7), light (N,), junction (N,), road (N, 20, 20)) in the
    cache's frame order."""
    out = {}
    for ep_dir, (_feats, index) in features.items():
        steps = sorted(index, key=index.get)
        det, light, junction, road = [], [], [], []
        for s in steps:
            folder = D.frame_dir(ep_dir, s)
            meas = D.read_measurements(folder)
            det.append(D.read_detection(folder))
            light.append(light_label(meas))
            junction.append(bool(meas["is_junction"]))
            road.append(road_grid(D.read_birdview(folder)))
        out[ep_dir] = (torch.from_numpy(np.stack(det)), torch.tensor(light), torch.tensor(junction), torch.stack(road))
    return out


def _gather(features: dict, labels: dict, names: list[str]) -> dict:
    return {"tokens": torch.cat([features[n][0] for n in names]),  # (N, S, d) float16
            **{key: torch.cat([labels[n][i] for n in names])
               for i, key in enumerate(("detection", "light", "junction", "road"))}}


@torch.no_grad()
def figures(heads, split: dict, rule: SafetyConfig, batch: int = 256) -> dict:
    """Held-out figures of the heads at the rule's thresholds."""
    heads.eval()
    tp = fp = fn = near_tp = near_fp = light_ok = junction_ok = stop_tp = stop_fp = stop_fn = 0
    road_ok = off_tp = off_fp = off_fn = 0
    n = len(split["light"])
    for i in range(0, n, batch):
        out = heads(split["tokens"][i:i + batch])
        occ, want = out["detection"][..., 0] > rule.occupied_p, split["detection"][i:i + batch, ..., 0] > 0.5
        tp, fp, fn = tp + int((occ & want).sum()), fp + int((occ & ~want).sum()), fn + int((~occ & want).sum())
        # within a cell: an object counts as seen where a neighbouring cell fires (a 1 m error), and so back
        near_occ = torch.nn.functional.max_pool2d(occ[:, None].float(), 3, 1, 1)[:, 0] > 0
        near_want = torch.nn.functional.max_pool2d(want[:, None].float(), 3, 1, 1)[:, 0] > 0
        near_tp, near_fp = near_tp + int((want & near_occ).sum()), near_fp + int((occ & ~near_want).sum())
        p_light = torch.softmax(out["light_logits"], -1)  # (b, 4)
        light = split["light"][i:i + batch]
        light_ok += int((p_light.argmax(-1) == light).sum())
        stop = p_light[:, list(STOP_CLASSES)].sum(-1) > rule.light_p
        is_stop = (light == STOP_CLASSES[0]) | (light == STOP_CLASSES[1])
        stop_tp, stop_fp, stop_fn = (stop_tp + int((stop & is_stop).sum()), stop_fp + int((stop & ~is_stop).sum()),
                                     stop_fn + int((~stop & is_stop).sum()))
        junction_ok += int(((torch.sigmoid(out["junction_logit"]) > rule.junction_p) == split["junction"][i:i + batch]
                            ).sum())
        road = split["road"][i:i + batch]  # (b, 20, 20) ROAD_CLASSES index
        road_ok += int((out["road_logits"].argmax(1) == road).sum())
        # (b, 20, 20) bool each: predicted and labelled off the road
        off, is_off = p_offroad(out["road_logits"]) > rule.offroad_p, torch.isin(road, torch.tensor(OFFROAD_CLASSES))
        off_tp, off_fp, off_fn = (off_tp + int((off & is_off).sum()), off_fp + int((off & ~is_off).sum()),
                                  off_fn + int((~off & is_off).sum()))

    def ratio(a: int, b: int) -> float | None:
        return round(a / b, 4) if b else None  # None (JSON null) where nothing was counted

    return {"frames": n, "occupied_cells": tp + fn, "occupancy_precision": ratio(tp, tp + fp),
            "occupancy_recall": ratio(tp, tp + fn), "occupancy_recall_1m": ratio(near_tp, tp + fn),
            "false_cells_1m_per_frame": round(near_fp / n, 3) if n else None,
            "light_accuracy": ratio(light_ok, n),
            "stop_light_frames": stop_tp + stop_fn, "stop_light_precision": ratio(stop_tp, stop_tp + stop_fp),
            "stop_light_recall": ratio(stop_tp, stop_tp + stop_fn), "junction_accuracy": ratio(junction_ok, n),
            "road_cell_accuracy": ratio(road_ok, n * DET_GRID ** 2), "offroad_precision": ratio(off_tp, off_tp + off_fp),
            "offroad_recall": ratio(off_tp, off_tp + off_fn)}


def train_safety(cfg: SafetyTrainConfig, data: Path, init: Path, out: Path, rule: SafetyConfig = SafetyConfig(),
                 progress: bool = True, cache: Path | None = None) -> Path:
    """Fit the safety heads on ``init``'s frozen encoder; returns the new checkpoint folder. ``cache``: where
    the encoder's tokens are cached (default OUT/features; stage 2's folder of the same encoder serves)."""
    from bevdriver.train import PartsMean, _bar, cache_features, plot_log

    episodes = len(_episodes(Path(data)))
    if episodes == 0:
        raise ValueError(f"{data}: no episodes (expected a dataset folder written by langauto collect)")
    if cfg.val_episodes >= episodes:
        raise ValueError(f"val_episodes: {cfg.val_episodes} of the {episodes} episodes in {data} leaves none to train on")
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model, meta = load_checkpoint(init)
    model.cfg = dataclasses.replace(model.cfg, heads=dataclasses.replace(model.cfg.heads, safety=True))
    model.add_safety_heads()
    points = cfg.lidar_points or int(meta.get("lidar_points", 4096))
    features = cache_features(model, Path(data), Path(cache) if cache else out / "features", points, progress)
    labels = labels_of(features)
    names = sorted(features)
    held = names[len(names) - cfg.val_episodes:]
    train_split = _gather(features, labels, names[:len(names) - cfg.val_episodes])
    heads = model.safety_head
    opt = torch.optim.AdamW(heads.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = random.Random(cfg.seed)
    n = len(train_split["light"])
    log = (out / "train_log.jsonl").open("w")
    bar, window, t0 = _bar(cfg.steps, "safety heads", progress), PartsMean(cfg.log_every, cfg.steps), time.perf_counter()
    heads.train()
    for step in range(1, cfg.steps + 1):
        lr = cfg.lr * 0.5 * (1 + math.cos(math.pi * (step - 1) / cfg.steps))  # cosine to 0
        for g in opt.param_groups:
            g["lr"] = lr
        idx = torch.tensor([rng.randrange(n) for _ in range(cfg.batch_size)])
        batch = {k: v[idx] for k, v in train_split.items()}
        loss, parts = safety_loss(heads(batch["tokens"]), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        means = window.add(step, parts)
        if means is not None:
            row = {"step": step, "lr": lr, **means,
                   "samples_per_s": round(step * cfg.batch_size / (time.perf_counter() - t0), 1)}
            log.write(json.dumps(row) + "\n")
            log.flush()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    log.close()
    plot_log(out / "train_log.jsonl", out / "loss.png")
    run = {"config": dataclasses.asdict(cfg), "rule": dataclasses.asdict(rule), "data": str(data), "init": str(init),
           "train_frames": n, "held_out_episodes": held,
           "held_out": figures(heads, _gather(features, labels, held), rule) if held else {}}
    (out / "run.json").write_text(json.dumps(run, indent=1))
    extra = {k: v for k, v in meta.items() if k not in ("model", "lidar_points", "pid")}
    extra["safety"] = dataclasses.asdict(rule)
    return save_checkpoint(model, out / "checkpoint", int(meta.get("lidar_points", points)),
                           PIDConfig.from_dict(meta.get("pid", {})), extra)


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="bevdriver train-safety", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, help="a dataset folder written by langauto collect")
    p.add_argument("--init", required=True, help="the trained checkpoint whose encoder the heads read")
    p.add_argument("--out", required=True, help="the run folder")
    p.add_argument("--cache", help="where the encoder's tokens are cached (default OUT/features)")
    add_flags(p, SafetyTrainConfig)
    p.add_argument("--no-objects", action="store_true", help="the rule ignores the detection grid (an encoder "
                   "whose tokens carry no object positions: see the held-out figures)")
    p.add_argument("--no-lights", action="store_true", help="the rule does not stop for predicted lights")
    p.add_argument("--no-road", action="store_true", help="the rule does not cap the speed where the waypoints "
                   "lead off the predicted road")
    p.add_argument("--occupied-p", type=float, default=SafetyConfig.occupied_p, help="the rule's threshold on a "
                   "detection cell's P(occupied) (see the held-out figures in OUT/run.json)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    cfg = SafetyTrainConfig(**flag_values(a, SafetyTrainConfig))
    rule = SafetyConfig(objects=not a.no_objects, lights=not a.no_lights, road=not a.no_road,
                        occupied_p=a.occupied_p)
    ckpt = train_safety(cfg, Path(a.data), Path(a.init), Path(a.out), rule, progress=not a.quiet,
                        cache=Path(a.cache) if a.cache else None)
    print(ckpt)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
