"""BEVDriver-tiny's closed-loop step, split: sensor-to-tensor, encoder, Q-Former, LLM, heads, control.

Drives a tiny route with the agent in its own process beside the route's (the World, the renderer)
as ``langauto run --agent bevdriver`` does, one torch thread in the agent. The agent here is
BEVDriver's own, timing each part of every step; the figures are written by the agent process and
printed here: per part mean ms, agent steps/s over all steps and over the steps whose history holds
the full 40 frames (``--hold`` keeps one instruction so the history fills), and the route's wall
steps/s. Target: >= 10 agent steps/s on 2 cores with the 40-frame history.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bevdriver.agent import BEVDriverAgent


class TimedBEVDriver(BEVDriverAgent):
    """BEVDriver with a stopwatch; ``hold`` shows the model one fixed instruction (history fills to 40)."""

    def __init__(self, checkpoint: str | None = None, out: str = "", hold: bool = True):
        import dataclasses

        super().__init__(checkpoint)
        # the target is set at the paper's 40-frame window, whatever window the checkpoint keeps
        self.model.cfg = dataclasses.replace(self.model.cfg, history=40)
        self.out, self.hold, self.rows = out, hold, []

    def act(self, obs):
        from bevdriver.data import frame_inputs
        from langauto.dataset import live_frame

        t0 = time.perf_counter()
        x = frame_inputs(live_frame(obs.cameras, obs.lidar), self.lidar_points)
        cams = x["rgb"].permute(0, 2, 3, 1)
        t1 = time.perf_counter()
        timings: dict = {}
        text = "Follow this road." if self.hold else obs.instruction
        out = self.model.step(cams, x["lidar"], obs.speed_mps, text, timings)
        t2 = time.perf_counter()
        control = self.controller.step(out.waypoints, obs.speed_mps, out.p_brake)
        t3 = time.perf_counter()
        self.rows.append({"sensor_to_tensor": t1 - t0, **timings, "control": t3 - t2, "total": t3 - t0,
                          "history": len(self.model._frames)})
        if len(self.rows) % 20 == 0:
            Path(self.out).write_text(json.dumps(self.rows))
        return control


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="default: the committed bevdriver/checkpoints/tiny")
    p.add_argument("--seconds", type=float, default=12.0, help="simulated seconds to drive")
    args = p.parse_args()
    import dataclasses

    from langauto.routes import default_route_file, load_routes
    from langauto.runner import RunConfig, run_route

    out = Path(tempfile.mkdtemp()) / "timings.json"
    route = next(r for r in load_routes(default_route_file("tiny")) if r.town == "Town10")
    route = dataclasses.replace(route, end_s_m=route.start_s_m + max(5.0, (args.seconds - 5.0) / 0.8))  # its timeout
    opts = {"out": str(out), **({"checkpoint": str(Path(args.checkpoint).resolve())} if args.checkpoint else {})}
    row, _log = run_route(route, 0, RunConfig(agent="agent_step:TimedBEVDriver", agent_options=opts))
    rows = json.loads(out.read_text())[1:]  # the first step (model warm-up) left out
    parts = ("sensor_to_tensor", "encoder", "qformer", "llm", "heads", "control", "total")
    full = [r for r in rows if r["history"] >= 40]
    for name, sel in (("all steps", rows), ("40-frame history", full)):
        if not sel:
            continue
        means = {k: 1000 * sum(r[k] for r in sel) / len(sel) for k in parts}
        print(f"{name:17s} n={len(sel):4d} " + " ".join(f"{k} {v:.1f}" for k, v in means.items())
              + f" ms  -> {1000 / means['total']:.1f} agent steps/s")
    print(f"route: {row['status']}, {row['steps_per_s']} closed-loop steps/s (World + sensors + agent)")


if __name__ == "__main__":
    main()
