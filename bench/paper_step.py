"""BEVDriver at the paper's sizes: parameter counts, one training step's time, and the tiny agent's step time.

1. Parameter counts per module of ``paper`` at full size (built on the meta device: no memory, no
   download, random weights) and of ``tiny``.
2. One stage-2 training step (frozen encoder; Q-Former, projection, LoRA and heads trained) of
   ``paper`` with random weights: forward + loss + backward + AdamW. ``--reduced`` (the default on
   CPU) keeps the encoder and Q-Former at paper size but shrinks the Llama-7B-shaped LLM to
   ``--reduced-layers`` x ``--reduced-hidden`` so it runs on a CPU in well under a minute; on a
   GPU ``--full`` runs the 32 x 4096 LLM in bfloat16.
3. The tiny model's closed-loop ``step()`` with a full history (40 frames), split into encoder /
   Q-Former / LLM / heads.

``--threads 1`` (the default) on purpose: on a 2-core machine where another process keeps a core
busy, 2 OpenMP threads spin-wait and ran about 20x slower (measured).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from bevdriver.config import PAPER, TINY
from bevdriver.model import BEVDriver, parameter_counts

TEXT = "At the next traffic light, please turn left."


def _fmt(counts: dict[str, int]) -> str:
    return "  ".join(f"{k}={v / 1e6:.2f}M" for k, v in counts.items())


def paper_counts() -> dict[str, int]:
    with torch.device("meta"):
        return parameter_counts(BEVDriver(dataclasses.replace(PAPER, llm=dataclasses.replace(PAPER.llm,
                                                                                            dtype="float32"))))


def paper_step(reduced: bool, frames: int, batch: int, layers: int, hidden: int, steps: int, device: str) -> None:
    llm = PAPER.llm
    if reduced:
        llm = dataclasses.replace(llm, layers=layers, hidden=hidden, heads=max(1, hidden // 128),
                                  kv_heads=max(1, hidden // 128), intermediate=int(hidden * 11008 / 4096))
    dtype = "bfloat16" if device == "cuda" else "float32"
    cfg = dataclasses.replace(PAPER, llm=dataclasses.replace(llm, dtype=dtype))
    t0 = time.perf_counter()
    model = BEVDriver(cfg).to(device)
    model.set_trainable().train()  # stage 2
    print(f"paper{' (reduced LLM)' if reduced else ''}: built in {time.perf_counter() - t0:.1f} s: "
          f"{_fmt(parameter_counts(model))}")
    h, w = cfg.encoder.image_hw
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (batch, frames, 4, 3, h, w), dtype=torch.uint8, generator=g)
    lidar = torch.randn(batch, frames, 16384, 4, generator=g) * 20
    speed = torch.rand(batch, frames, generator=g) * 8
    target, done = torch.randn(batch, frames, 5, 2, generator=g), torch.zeros(batch, frames, dtype=torch.long)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4, weight_decay=0.06)
    times = []
    for i in range(steps + 1):  # the first is a warm-up
        t0 = time.perf_counter()
        out = model(rgb, lidar, speed, [TEXT] * batch)
        loss, _ = model.loss(out, target, done)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    mem = f", peak {torch.cuda.max_memory_allocated() / 2**30:.1f} GiB" if device == "cuda" else ""
    print(f"paper train step (B={batch}, T={frames}, {device}, {torch.get_num_threads()} threads): "
          f"{np.mean(times[1:]):.2f} s (warm-up {times[0]:.2f} s){mem}, loss {loss.item():.3f}")


def tiny_step(history: int, steps: int) -> None:
    model = BEVDriver(TINY)
    print(f"tiny: {_fmt(parameter_counts(model))}")
    model.new_episode()
    rng = np.random.default_rng(0)
    cams = rng.integers(0, 256, (4, 120, 160, 3), dtype=np.uint8)
    lidar = (rng.normal(size=(8192, 4)) * 10).astype(np.float32)
    for _ in range(history):  # fill the history
        model.step(cams, lidar, 5.0, TEXT)
    parts: dict[str, float] = {}
    t0 = time.perf_counter()
    for _ in range(steps):
        model.step(cams, lidar, 5.0, TEXT, timings=parts)
    per = (time.perf_counter() - t0) / steps
    split = "  ".join(f"{k} {v / steps * 1e3:.1f} ms" for k, v in parts.items())
    print(f"tiny step (160x120 cameras, {len(model._frames)}-frame history, {torch.get_num_threads()} thread(s)): "
          f"{per * 1e3:.1f} ms = {1 / per:.1f} steps/s  [{split}]")


def main() -> None:
    cuda = torch.cuda.is_available()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--reduced", action=argparse.BooleanOptionalAction, default=not cuda,
                   help="shrink the LLM (default on CPU); --no-reduced runs the Llama-7B shape")
    p.add_argument("--frames", type=int, default=40 if cuda else 2, help="frames per training clip")
    p.add_argument("--batch", type=int, default=1, help="clips per training batch")
    p.add_argument("--steps", type=int, default=1, help="timed training steps after one warm-up")
    p.add_argument("--reduced-layers", type=int, default=2, help="LLM layers with --reduced")
    p.add_argument("--reduced-hidden", type=int, default=512, help="LLM width with --reduced")
    p.add_argument("--tiny-steps", type=int, default=50, help="timed tiny steps after filling the history")
    p.add_argument("--skip-paper", action="store_true", help="only the counts and the tiny step")
    p.add_argument("--threads", type=int, default=1, help="torch threads on CPU (1: see the docstring)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    print(f"paper at full size (meta device): {_fmt(paper_counts())}")
    if not a.skip_paper:
        paper_step(a.reduced, a.frames, a.batch, a.reduced_layers, a.reduced_hidden, a.steps, "cuda" if cuda else "cpu")
    tiny_step(TINY.history, a.tiny_steps)


if __name__ == "__main__":
    main()
