"""Open-loop evaluation: waypoint ADE/FDE and completion-flag accuracy on a dataset (the validation split).

Every training window of the dataset (see :class:`bevdriver.train.WindowDataset`) goes through the
model as in training, without gradients; each real frame with all five future positions driven
counts once: ADE = mean over its 5 waypoints of the L2 error (m), FDE = the error of the last
(2.5 s); completion accuracy over all real frames, and recall on the frames where the instruction
is done (rare: one per clip). With the optional brake flag: its accuracy, precision and recall
(P(brake) > the checkpoint's ``brake_flag_p`` against the expert's brake) over the frames where it
is trained and acts, those moving at ``brake_flag_min_speed_mps`` or more.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch


@torch.no_grad()
def eval_open_loop(checkpoint: str | Path, data: str | Path, history: int = 16, stride: int = 8,
                   batch_size: int = 8, max_windows: int | None = None, threads: int = 2,
                   waypoint_target: str = "driven") -> dict:
    from bevdriver.checkpoint import load_checkpoint
    from bevdriver.train import WindowDataset, _collate
    from langauto.control import PIDConfig

    torch.set_num_threads(threads)
    model, meta = load_checkpoint(checkpoint)
    ds = WindowDataset(Path(data), history, stride, int(meta.get("lidar_points", 4096)), waypoint_target=waypoint_target)
    n = len(ds) if max_windows is None else min(len(ds), max_windows)
    if n == 0:
        raise ValueError(f"{data}: no evaluation windows")
    ade = fde = 0.0
    frames = correct = pos = pos_hit = counted = 0
    brake = {"correct": 0, "pred": 0, "true": 0, "hit": 0, "frames": 0}
    pid = PIDConfig.from_dict(meta.get("pid", {}))  # the controller's threshold and speed, as the agent reads them
    for i in range(0, n, batch_size):
        batch = _collate([ds[j] for j in range(i, min(n, i + batch_size))])
        valid = batch["valid"]  # (B, T)
        out = model(batch["rgb"], batch["lidar"], batch["speed"], batch["instruction"], valid)
        full = valid & batch["waypoint_valid"].all(-1)  # (B, T)
        err = (out["waypoints"] - batch["waypoints"]).norm(dim=-1)  # (B, T, 5)
        ade += float(err.mean(-1)[full].sum())
        fde += float(err[..., -1][full].sum())
        pred = out["completion_logits"].argmax(-1)  # (B, T)
        done = batch["completed"].bool()
        correct += int((pred.bool() == done)[valid].sum())
        frames += int(valid.sum())
        pos += int(done[valid].sum())
        pos_hit += int((pred.bool() & done)[valid].sum())
        counted += int(full.sum())
        if "brake_logits" in out:
            moving = valid & (batch["speed"] >= pid.brake_flag_min_speed_mps)  # (B, T)
            bp = torch.softmax(out["brake_logits"], -1)[..., 1][moving] > pid.brake_flag_p  # (M,)
            bt = batch["brake"].bool()[moving]  # (M,)
            for k, v in (("correct", bp == bt), ("pred", bp), ("true", bt), ("hit", bp & bt)):
                brake[k] += int(v.sum())
            brake["frames"] += int(moving.sum())
    flag = {} if model.brake_head is None else {
        "brake_accuracy": brake["correct"] / max(brake["frames"], 1),
        "brake_precision": brake["hit"] / max(brake["pred"], 1),
        "brake_recall": brake["hit"] / max(brake["true"], 1), "brake_positives": brake["true"],
        "brake_frames": brake["frames"]}
    return {**flag, "windows": n, "frames": frames, "ade_m": ade / max(counted, 1), "fde_m": fde / max(counted, 1),
            "completion_accuracy": correct / max(frames, 1), "completion_recall": pos_hit / max(pos, 1),
            "completion_positives": pos, "checkpoint": str(checkpoint), "data": str(data),
            "waypoint_target": waypoint_target}


def write_report(result: dict, path: Path) -> None:
    Path(path).write_text(json.dumps(result, indent=1) + "\n")
