"""BEVDriver-tiny's step under other execution paths, each against eager PyTorch on the same frames.

Feeds the same recorded frames (a short collection made here, or ``--data``'s first episode) through
``BEVDriver.step`` with one instruction, so the history fills to the checkpoint's window, once per
variant, side by side in one process, one torch thread:

- ``eager``: the model as the agent loads it;
- ``merged``: the LoRA adapters folded into the LLM's weights (``--agent-option merge_lora=true``);
- ``int8``: merged, then ``torch.ao.quantization.quantize_dynamic`` on every ``nn.Linear`` of the
  Q-Former, the projection and the LLM (int8 weights, activations quantized per step; the encoder's
  ``nn.TransformerEncoderLayer`` takes no quantized linears);
- ``compiled``: merged, the encoder, the Q-Former and the LLM's decoder through ``torch.compile``
  (the first steps, which compile, are left out of the timing).

Prints per variant the mean step ms (and per part), its ratio to eager, and the waypoints' largest
and mean distance from eager's over the frames (a variant whose mean distance is under 0.01 m
changes the open-loop ADE by less than that).
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def frames_of(data: str | None, count: int) -> list[tuple]:
    """(cameras (4, H, W, 3) uint8, lidar, speed m/s) of the first ``count`` frames of one episode."""
    from bevdriver.data import episodes_in, frame_inputs
    from langauto import dataset as D

    if data is None:
        from langauto.collect import CollectConfig, collect
        from langauto.routes import generate

        data = tempfile.mkdtemp(prefix="agent-variants-")
        collect(generate("Town10", "tiny", 1, 5), Path(data), CollectConfig(max_frames=count), workers=1,
                progress=False)
    ep = episodes_in(Path(data))[0]
    steps = sorted(int(p.name) for p in (ep / D.FRAMES_DIR).iterdir() if p.name.isdigit())[:count]
    out = []
    for s in steps:
        folder = D.frame_dir(ep, s)
        x = frame_inputs(D.read_frame(folder), 4096)
        out.append((x["rgb"].permute(0, 2, 3, 1).contiguous(), x["lidar"], float(D.read_measurements(folder)["speed"])))
    return out


def variant(model, name: str):
    m = copy.deepcopy(model)
    m.new_episode()
    if name == "eager":
        return m
    m.merge_lora()
    if name == "int8":  # the encoder's nn.TransformerEncoderLayer cannot take quantized linears: it stays float
        for part in ("qformer", "llm", "proj"):
            setattr(m, part, torch.ao.quantization.quantize_dynamic(getattr(m, part), {torch.nn.Linear},
                                                                     dtype=torch.qint8))
    elif name == "compiled":
        m.encoder = torch.compile(m.encoder)
        m.qformer = torch.compile(m.qformer)
    return m


def drive(model, frames, warm: int) -> tuple[np.ndarray, dict]:
    """Waypoints (N, 5, 2) and mean seconds per part over the frames after ``warm``."""
    model.new_episode()
    wps, parts, n = [], {}, 0
    for k, (cams, lidar, speed) in enumerate(frames):
        t: dict = {}
        t0 = time.perf_counter()
        out = model.step(cams, lidar, speed, "Follow this road.", t)
        t["total"] = time.perf_counter() - t0
        wps.append(out.waypoints)
        if k >= warm:
            n += 1
            for key, v in t.items():
                parts[key] = parts.get(key, 0.0) + v
    return np.stack(wps), {k: v / max(n, 1) for k, v in parts.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="default: the committed bevdriver/checkpoints/tiny")
    p.add_argument("--data", help="a dataset folder (default: a 120-frame collection made here)")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--variants", nargs="+", default=["eager", "merged", "int8", "compiled"])
    args = p.parse_args()
    from bevdriver.checkpoint import load_checkpoint
    from bevdriver.agent import DEFAULT_CHECKPOINT

    torch.set_num_threads(1)
    model, _meta = load_checkpoint(Path(args.checkpoint or DEFAULT_CHECKPOINT))
    frames = frames_of(args.data, args.frames)
    warm = min(20, len(frames) // 4)
    base = None
    for name in args.variants:
        try:
            wp, t = drive(variant(model, name), frames, warm if name == "compiled" else 2)
        except Exception as exc:  # a path this machine cannot take (no compiler, no quantized engine)
            print(f"{name:9s} failed: {type(exc).__name__}: {str(exc).splitlines()[0][:160]}")
            continue
        if base is None:
            base = (wp, t["total"])
        d = np.linalg.norm(wp - base[0], axis=-1)  # (N, 5)
        print(f"{name:9s} {1000 * t['total']:6.1f} ms/step  ratio {t['total'] / base[1]:.2f}  "
              + " ".join(f"{k} {1000 * v:.1f}" for k, v in t.items() if k != "total")
              + f"  waypoints vs eager: max {d.max():.4f} m, mean {d.mean():.4f} m")


if __name__ == "__main__":
    main()
