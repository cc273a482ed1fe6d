"""The expert's own plan driven by BEVDriver's controller: what a waypoint-predicting agent scores when its
waypoints are perfect (the controller's share of its mistakes).

Each step the privileged expert plans as it would drive (``ExpertAgent.planned_positions``); its positions
at 0.5, 1.0, ... 2.5 s, in the ego frame, are the five waypoints a BEVDriver checkpoint predicts, and
:class:`~langauto.control.WaypointController` turns them into the control, with the committed
checkpoint's settings (``CHECKPOINT_PID``) unless ``pid`` says otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from langauto.agents.base import Agent, Observation, RouteInfo
from langauto.agents.expert import ExpertAgent
from langauto.control import PIDConfig, WaypointController
from sumo_scenarios.ego import Control

WAYPOINT_STEPS = (4, 9, 14, 19, 24)  # of the plan's 0.1 s positions: 0.5 s apart, as the model's five
CHECKPOINT_PID = {"max_speed_mps": 4.0}  # bevdriver/checkpoints/tiny's controller: the defaults and its cap


class PlanFollowerAgent(Agent):
    name = "plan-follower"
    access = "privileged"

    def __init__(self, pid: dict | None = None):
        if pid is not None and not isinstance(pid, dict):
            raise ValueError(f"pid: expected a dict of PIDConfig fields, got {pid!r}")
        self.expert = ExpertAgent()
        self.controller = WaypointController(PIDConfig.from_dict({**CHECKPOINT_PID, **(pid or {})}))
        self.last_waypoints: np.ndarray | None = None

    def reset(self, info: RouteInfo) -> None:
        self.expert.reset(info)
        self.controller.reset()

    def waypoints(self, obs: Observation) -> np.ndarray:
        """(5, 2) the expert's plan at 0.5 s steps, ego frame (x forward, y left), after its step on ``obs``."""
        self.expert.act(obs)
        e = obs.state.ego
        d = self.expert.planned_positions()[list(WAYPOINT_STEPS)] - np.array([e.x_m, e.y_m])  # (5, 2) world
        c, s = math.cos(e.yaw_rad), math.sin(e.yaw_rad)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def act(self, obs: Observation) -> Control:
        self.last_waypoints = self.waypoints(obs)
        return self.controller.step(self.last_waypoints, obs.speed_mps)
