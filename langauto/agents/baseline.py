"""A blind baseline: keeps to the route at a constant speed, ignoring lights, stops and traffic."""

from __future__ import annotations

from dataclasses import dataclass, field

from langauto.agents.base import Agent, Observation, RouteInfo
from langauto.agents.expert import Progress
from langauto.control import pure_pursuit, speed_control
from sumo_scenarios.ego import Control, EgoParams


@dataclass
class BaselineAgent(Agent):
    """Keeps to the route at a constant 5 m/s: no instructions, lights, stops or obstacles."""

    name = "baseline"
    access = "privileged"
    speed_mps: float = 5.0
    params: EgoParams = field(default_factory=EgoParams)

    def reset(self, info: RouteInfo) -> None:
        self.info = info.plan
        self.progress = Progress(self.info.centreline, self.info.start_s_m)

    def act(self, obs: Observation) -> Control:
        e = obs.state.ego
        s = self.progress.update(e.x_m, e.y_m)
        steer = pure_pursuit(e, self.info.centreline.xy, self.info.centreline.s_m, s, max(4.0, 0.9 * e.speed_mps + 3.0),
                             self.params)
        throttle, brake = speed_control(self.speed_mps, e.speed_mps, self.params)
        return Control(steer, throttle, brake)
