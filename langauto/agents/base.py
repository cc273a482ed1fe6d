"""The agent interface: access levels, what an agent is told, and what it may answer.

An agent is anything with ``reset(route_info)`` and ``act(observation) -> control``. It declares
one access level, and the harness builds its :class:`Observation` with exactly that level's fields:

- ``sensors``: cameras (RGB), LiDAR, speed, the instruction text and the notice text;
- ``labels``: sensors plus the ground-truth labels (detection grid, light state, stop sign, junction,
  birdview, depth and semantic images, LiDAR classes) and the instruction id: for studies, never for
  leaderboard rows;
- ``privileged``: labels plus the world state and the route (centreline, junctions, stop lines).

A ``sensors`` agent's :class:`RouteInfo` holds an opaque episode token only (the town and the
weather from the ``labels`` level up: together they name a route of the committed files): the route
reaches such an agent only through the instructions and its sensors. Whatever ``act`` returns, the harness
reads three numbers from it (:func:`control_numbers`) and builds its own Control
(:func:`check_control`): non-finite numbers end the route, out-of-range ones are clamped and counted.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

from sumo_scenarios.ego import Control
from sumo_scenarios.state import WorldState
from towns.routing import Centreline

ACCESS_LEVELS = ("sensors", "labels", "privileged")


@dataclass(frozen=True)
class RoutePlan:
    """The route, for privileged agents only. World frame, metres along the planned centreline."""

    route_id: str
    length_m: float
    centreline: Centreline  # the whole planned route's, 1 m apart (towns.routing); start_s_m / end_s_m along it
    start_s_m: float
    end_s_m: float
    junction_spans_m: tuple[tuple[float, float], ...] = ()  # route stretches inside junctions
    stop_lines_s_m: tuple[float, ...] = ()  # route positions of stop lines (stop-controlled approaches)
    lane_change_spans_m: tuple[tuple[float, float], ...] = ()  # route stretches moving into another lane
    passing_spans_m: tuple[tuple[float, float, float], ...] = ()  # stretches with a same-direction lane beside
    #   the planned one: (start, end, lateral offset to its centre in m, + left; towns.routing.passing_spans)


@dataclass(frozen=True)
class RouteInfo:
    town: str  # "" at the sensors level
    weather: str  # "" at the sensors level
    episode_token: str  # random per episode: names nothing an agent could look up
    plan: RoutePlan | None = None  # privileged only

    @classmethod
    def for_level(cls, access: str, town: str, weather: str, episode_token: str,
                  plan: RoutePlan | None = None) -> "RouteInfo":
        """What an agent of ``access`` level is told at the start of a route: a ``sensors`` agent the token
        only (a town and a weather name its route in the committed files), ``labels`` the names too,
        ``privileged`` the route plan as well."""
        if access not in ACCESS_LEVELS:
            raise ValueError(f"access {access!r}: expected one of {', '.join(ACCESS_LEVELS)}")
        if access == "sensors":
            return cls("", "", episode_token)
        return cls(town, weather, episode_token, plan if access == "privileged" else None)


@dataclass(frozen=True)
class GroundTruth:
    """The renderer's labels (``labels`` and ``privileged`` levels). Ego frame, as in the sensors."""

    detection: np.ndarray  # (20, 20, 7) float32 InterFuser grid
    light_state: str  # red | yellow | green | off | none
    stop_sign: bool
    junction: bool
    bev: np.ndarray  # (S, S) uint8 CARLA classes
    depth_m: dict  # camera name -> (H, W) float32
    semantic: dict  # camera name -> (H, W) uint8
    lidar_semantic: np.ndarray  # (P,) uint8


@dataclass(frozen=True)
class Observation:
    step: int
    time_s: float
    speed_mps: float
    instruction: str  # exactly as the harness shows it
    notice: str = ""
    cameras: dict | None = None  # name (front/left/right/rear) -> (H, W, 3) uint8 RGB, when the agent needs sensors
    lidar: np.ndarray | None = None  # (P, 4) float32: x, y, z (ego frame, m), intensity
    labels: GroundTruth | None = None  # labels / privileged only
    instruction_id: int = -1  # labels / privileged only (-1 otherwise)
    state: WorldState | None = None  # privileged only

    def for_level(self, access: str) -> "Observation":
        """This observation cut to what an agent of ``access`` level is told (module docstring)."""
        if access == "sensors":
            return dataclasses.replace(self, labels=None, instruction_id=-1, state=None)
        if access == "labels":
            return dataclasses.replace(self, state=None)
        if access == "privileged":
            return self
        raise ValueError(f"access {access!r}: expected one of {', '.join(ACCESS_LEVELS)}")


class Agent:
    name = "agent"
    access = "sensors"  # one of ACCESS_LEVELS
    needs_sensors = False  # render cameras and LiDAR for it every step
    rig: str | None = None  # the sensor rig preset it was trained on (langauto run renders that one); None: any

    def reset(self, info: RouteInfo) -> None:
        pass

    def act(self, obs: Observation) -> Control:
        raise NotImplementedError


class InvalidControl(ValueError):
    """What an agent answered cannot be read as three finite numbers."""


def control_numbers(answer) -> tuple[float, float, float]:
    """(steer, throttle, brake) from an agent's answer: an object with those attributes or a 3-sequence.

    Each must be a real number (bool is not); nothing of the answer's own methods is called.
    """
    if isinstance(answer, (tuple, list)) and len(answer) == 3:
        raw = tuple(answer)
    else:
        try:
            raw = (answer.steer, answer.throttle, answer.brake)
        except AttributeError:
            raise InvalidControl(f"expected a Control or (steer, throttle, brake), got {type(answer).__name__}") from None
    out = []
    for name, v in zip(("steer", "throttle", "brake"), raw):
        if isinstance(v, bool) or not isinstance(v, (numbers.Real, np.floating, np.integer)):
            raise InvalidControl(f"{name}: expected a real number, got {type(v).__name__}")
        out.append(float(v))
    return out[0], out[1], out[2]


def check_control(steer: float, throttle: float, brake: float) -> tuple[Control, int]:
    """The harness's own Control from three numbers, and how many of them were clamped into range.

    steer in [-1, 1] (+ right, CARLA's sign), throttle and brake in [0, 1]; non-finite raises.
    """
    vals = (steer, throttle, brake)
    if not all(type(v) is float and math.isfinite(v) for v in vals):
        raise InvalidControl(f"non-finite or non-float control {vals!r}")
    lo_hi = ((-1.0, 1.0), (0.0, 1.0), (0.0, 1.0))
    clamped = [min(hi, max(lo, v)) for v, (lo, hi) in zip(vals, lo_hi)]
    n = sum(1 for a, b in zip(vals, clamped) if a != b)
    return Control(*clamped), n
