"""What the World hands out: frozen dataclasses in SI units, world frame.

World frame: SUMO's x (east) / y (north) in metres, yaw in radians counter-clockwise
from +x. Positions are box centres. No SUMO here: these are plain data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EgoState:
    x_m: float  # box centre
    y_m: float
    yaw_rad: float
    speed_mps: float
    accel_mps2: float
    steer_rad: float  # front wheel angle, + left
    length_m: float
    width_m: float
    edge_id: str  # SUMO's edge under the ego ('' when off the drivable area; ':...' inside a junction)
    lane_index: int
    lane_pos_m: float
    on_road: bool  # centre inside the drivable area (lanes + junctions)
    z_m: float = 0.0  # height of the road under the ego (tunnels, bridges); 0 off the network


@dataclass(frozen=True)
class Actor:
    id: str
    kind: str  # vehicle | cyclist | pedestrian
    x_m: float  # box centre
    y_m: float
    yaw_rad: float
    speed_mps: float
    length_m: float
    width_m: float
    z_m: float = 0.0  # height of the road under it


@dataclass(frozen=True)
class TrafficLight:
    tls_id: str
    state: str  # red | yellow | green | off
    distance_m: float  # from the ego's front to the stop line


@dataclass(frozen=True)
class Collision:
    other_id: str
    other_kind: str  # vehicle | cyclist | pedestrian | static
    source: str  # sumo | box | road_edge | building


@dataclass(frozen=True)
class LightPassed:
    tls_id: str
    state: str  # the state when the ego crossed the stop line


@dataclass(frozen=True)
class EventFired:
    kind: str  # the scenario event kind
    index: int  # position in scenario.events (-1: jaywalker)
    actor_id: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class WorldState:
    step: int
    time_s: float
    ego: EgoState
    actors: tuple[Actor, ...]  # within actor_radius_m of the ego, nearest first
    lights: tuple[TrafficLight, ...]  # next lights on the ego's route within 150 m, nearest first
    collisions: tuple[Collision, ...]  # contacts that began this step
    lights_passed: tuple[LightPassed, ...]  # stop lines crossed this step (red ones are infractions)
    events: tuple[EventFired, ...]  # scenario events that fired this step
    route_edges: tuple[str, ...]  # the ego's SUMO route from its current edge on

    @property
    def red_lights_crossed(self) -> tuple[LightPassed, ...]:
        return tuple(lp for lp in self.lights_passed if lp.state == "red")


@dataclass(frozen=True)
class RoutePath:
    """Centreline of the ego's route through lanes and junctions: (N, 2) points about 1 m apart, arc length (N,)."""

    xy: np.ndarray
    s_m: np.ndarray
    edges: tuple[str, ...]

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        s = min(max(s_m, 0.0), self.length_m)
        x, y = np.interp(s, self.s_m, self.xy[:, 0]), np.interp(s, self.s_m, self.xy[:, 1])
        i = int(np.clip(np.searchsorted(self.s_m, s), 1, len(self.s_m) - 1))
        d = self.xy[i] - self.xy[i - 1]
        return float(x), float(y), math.atan2(d[1], d[0])
