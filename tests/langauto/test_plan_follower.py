"""The expert's plan through BEVDriver's controller, on hand-made states (no SUMO)."""

import numpy as np
import pytest

from langauto.agents import RouteInfo
from langauto.agents.plan_follower import PlanFollowerAgent
from tests.langauto.test_expert import PLAN, act, car, ego_at


def follower(x: float) -> PlanFollowerAgent:
    agent = PlanFollowerAgent()
    agent.reset(RouteInfo("Town01", "ClearNoon", "", PLAN))
    agent.expert.progress.s_m = x
    return agent


def test_its_waypoints_are_the_plan_ahead_in_the_ego_frame_and_it_drives_them():
    agent = follower(10.0)
    c = act(agent, ego_at(10.0, 2.0))  # below the 4 m/s the controller caps the plan's speed at
    wp = agent.last_waypoints
    assert wp.shape == (5, 2) and np.all(np.diff(wp[:, 0]) > 0) and np.allclose(wp[:, 1], 0.0, atol=1e-6)
    assert 1.0 < wp[0, 0] < 2.5  # 0.5 s from 2 m/s, speeding up
    assert c.throttle > 0.0 and c.brake == 0.0 and abs(c.steer) < 1e-6


def test_a_standing_car_ahead_collapses_the_plan_and_it_brakes():
    agent = follower(20.0)
    c = act(agent, ego_at(20.0, 4.0), car(27.0, 0.0, 0.0, 0.0))
    assert np.linalg.norm(agent.last_waypoints[0] - agent.last_waypoints[1]) < 1.0  # under 2 m/s asked
    assert c.brake == 1.0
    with pytest.raises(ValueError, match="pid"):
        PlanFollowerAgent(pid="fast")
