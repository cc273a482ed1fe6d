"""The process boundary's cost: a closed-loop step with the agent in-process vs in its own process.

One tiny route (Town10) is driven for ``--steps`` steps twice per rig, with the same seed and the
same trivial sensors agent (it reads nothing and answers a constant control): once called directly
in the route's process, once through :class:`langauto.agents.process.AgentProcess` (observation
pickled over a socket pair, three doubles back). Each step is the rollout's (``langauto.rollout``):
it renders the rig, builds the observation, asks the agent, checks the control and steps the World.

Prints per rig the per-step times, ``totals=`` (process step / in-process step) and ``ratio=``
(the in-process step plus the boundary's extra time per agent call, over the in-process step: the
same figure, less sensitive to other work on the machine); target ratio <= 1.10 at the lmdrive rig
(4 x 224x224 cameras, 64 x 900 LiDAR). Also the bare round trip of one observation. Where bubblewrap
runs here, the same through the sandbox (``--sandbox bwrap``: ``sandbox_ratio=``, target <= 1.10) and
the agent's start time with and without it.
"""

from __future__ import annotations

import argparse
import os
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from langauto.agents.base import Agent  # noqa: E402


class ConstantAgent(Agent):
    """Sees the sensors, answers a constant gentle throttle."""

    name = "constant"
    access = "sensors"
    needs_sensors = True

    def act(self, obs):
        return (0.0, 0.3, 0.0)


def drive(route, rig: str, steps: int, boundary: bool, sandbox: str = "none") -> tuple[float, float]:
    """(mean seconds per step, mean seconds of the agent call alone) over ``steps`` steps: the rollout's two
    halves (``observe``: instruction and rendering; ``advance``: control check, World step, log) around the call."""
    from langauto.agents.base import RouteInfo
    from langauto.agents.process import AgentProcess, InProcessAgent
    from langauto.rollout import Rollout, start_course
    from langauto.runner import RunConfig, open_sensors, scenario_for
    from sumo_scenarios.sim import World

    cfg = RunConfig()
    sc = scenario_for(route, 0, cfg)
    name = "agent_boundary:ConstantAgent"
    if boundary:
        agent = AgentProcess(name, sandbox=sandbox)
    else:
        agent = InProcessAgent.__new__(InProcessAgent)  # ours, in-process, without the registry's name check
        agent.agent, agent.access, agent.needs_sensors, agent.name = ConstantAgent(), "sensors", True, "constant"
        agent.last_waypoints = None
    with World(sc, route=route.edges, start_s_m=route.start_s_m) as world:
        st = world.start()
        course = start_course(world, route, 0, sc.seed, cfg.instructions)
        ro = Rollout(world, st, course, sensors=open_sensors(world, sc, rig), ends=lambda *_: "",
                     max_steps=steps + 1)
        agent.reset(RouteInfo(route.town, route.weather, "bench"))
        ro.advance(agent.act(ro.observe("sensors")))  # the first step is not timed
        act = 0.0
        t0 = time.perf_counter()
        for _ in range(steps):
            obs = ro.observe("sensors")
            t1 = time.perf_counter()
            sent = agent.act(obs)
            act += time.perf_counter() - t1
            ro.advance(sent)
        total = time.perf_counter() - t0
    agent.close()
    return total / steps, act / steps


def round_trip(rig: str, n: int = 200) -> float:
    """Seconds for one observation of ``rig``'s size out and a control back, nothing else."""
    import numpy as np

    from langauto.agents.base import Observation, RouteInfo
    from langauto.agents.process import AgentProcess
    from sumo_scenarios.sensors.rig import PRESETS

    r = PRESETS[rig]
    cams = {c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in r.cameras}
    lidar = np.zeros((r.lidar.channels * r.lidar.azimuth_steps, 4), np.float32)
    agent = AgentProcess("agent_boundary:ConstantAgent")
    agent.reset(RouteInfo("Town10", "ClearNoon", "bench"))
    obs = Observation(0, 0.0, 0.0, "Turn left.", "", cams, lidar)
    agent.act(obs)
    t0 = time.perf_counter()
    for _ in range(n):
        agent.act(obs)
    agent.close()
    return (time.perf_counter() - t0) / n


def start_s(sandbox: str, n: int = 5) -> float:
    """Seconds from starting the agent's process to its hello (the mean of ``n``)."""
    from langauto.agents.process import AgentProcess

    total = 0.0
    for _ in range(n):
        t0 = time.perf_counter()
        AgentProcess("agent_boundary:ConstantAgent", sandbox=sandbox).close()
        total += time.perf_counter() - t0
    return total / n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=150)
    args = p.parse_args()
    from langauto.agents.sandbox import bwrap_problem
    from langauto.routes import default_route_file, load_routes

    route = next(r for r in load_routes(default_route_file("tiny")) if r.town == "Town10")
    for rig in ("default", "lmdrive"):
        inproc, inproc_act = drive(route, rig, args.steps, boundary=False)
        proc, proc_act = drive(route, rig, args.steps, boundary=True)
        rt = round_trip(rig)
        # the step's other work is the same on both sides: the call's extra time over the in-process step
        # is the boundary's cost, and it is less noisy than the two totals when other work shares the cores
        calls = (inproc + proc_act - inproc_act) / inproc
        print(f"{rig:8s} in-process {1000 * inproc:6.1f} ms/step (agent call {1000 * inproc_act:.2f} ms)  "
              f"process {1000 * proc:6.1f} ms/step (agent call {1000 * proc_act:.2f} ms)  "
              f"bare round trip {1000 * rt:.2f} ms  totals={proc / inproc:.2f}  ratio={calls:.2f}")
        if not bwrap_problem():
            boxed, boxed_act = drive(route, rig, args.steps, boundary=True, sandbox="bwrap")
            print(f"{rig:8s} sandboxed {1000 * boxed:6.1f} ms/step (agent call {1000 * boxed_act:.2f} ms)  "
                  f"totals={boxed / inproc:.2f}  sandbox_ratio={(inproc + boxed_act - inproc_act) / inproc:.2f}")
    if bwrap_problem():
        print(f"no sandbox figures: {bwrap_problem()}")
    else:
        print(f"agent start: {1000 * start_s('none'):.0f} ms plain, {1000 * start_s('bwrap'):.0f} ms in bwrap")


if __name__ == "__main__":
    main()
