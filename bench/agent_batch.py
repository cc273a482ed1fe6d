"""Would batching the steps of several routes in one agent process pay on 2 cores? (fast-loop issue, item 4)

Times the committed checkpoint's per-step work (encoder and Q-Former on the new frame, the LLM over a
16-frame history, the heads) for B routes at once against B = 1, side by side in one process: B = 1 on
one thread (each route's agent today), B routes batched on one thread (the CPU time the batch needs:
below B x the single step, it frees a core for the Worlds and renderers) and on B threads. Prints ms
per step and each batched way's throughput as a ratio to B agents of one thread each (> 1: it wins).
"""

from __future__ import annotations

import argparse
import time

import torch

from bevdriver.agent import DEFAULT_CHECKPOINT
from bevdriver.checkpoint import load_checkpoint


def step_ms(model, b: int, frames: int, reps: int) -> float:
    """Mean ms of one batched step for ``b`` routes (random inputs at the checkpoint's camera size)."""
    h, w = model.cfg.encoder.image_hw
    rgb = torch.randint(0, 255, (b, 4, 3, h, w), dtype=torch.uint8)
    pts = torch.randn(b, 4096, 4)
    q_ids, q_mask = model.qformer.tokenize(["Turn left at the next intersection."] * b, model.device)
    text, text_mask = model.llm_text(["Turn left at the next intersection."] * b)
    with torch.inference_mode():
        bev = model.encoder(rgb, pts)
        past = model.proj(model.qformer(bev, q_ids, q_mask))  # (b, Q, D)
        vis = past[:, None].expand(-1, frames, -1, -1).contiguous()  # (b, T, Q, D)
        times = []
        for _ in range(reps + 1):
            t0 = time.perf_counter()
            bev = model.encoder(rgb, pts)
            new = model.proj(model.qformer(bev, q_ids, q_mask))
            vis = torch.cat([vis[:, 1:], new[:, None]], 1)
            hid = model.llm_frames(text, text_mask, vis)[:, -1:]
            model.heads(hid, torch.zeros(b, 1), vis[:, -1:])
            times.append(time.perf_counter() - t0)
    return 1000 * sum(times[1:]) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--routes", type=int, default=2, help="route processes the batch would serve")
    a = ap.parse_args()
    model, _ = load_checkpoint(DEFAULT_CHECKPOINT)
    model.eval()
    torch.set_num_threads(1)
    one = step_ms(model, 1, a.frames, a.reps)
    batched_1 = step_ms(model, a.routes, a.frames, a.reps)
    torch.set_num_threads(a.routes)
    batched_n = step_ms(model, a.routes, a.frames, a.reps)
    b = a.routes
    print(f"one route, 1 thread: {one:.1f} ms a step; {b} routes batched, 1 thread: {batched_1:.1f} ms; "
          f"{b} threads: {batched_n:.1f} ms")
    print(f"CPU time per route step, batched on 1 thread / alone: {batched_1 / b / one:.2f} (< 1: the batch saves "
          f"CPU); throughput of the batch on {b} threads / {b} agents of 1 thread: {one / batched_n:.2f} (> 1: it wins)")


if __name__ == "__main__":
    main()
