"""Constants and conversions shared by the libsumo-facing modules of :mod:`sumo_scenarios.sim`."""

from __future__ import annotations

import math

DT_S = 0.1
STEPS_PER_S = 10  # time_s = step / STEPS_PER_S, exact in decimal
EGO_ID = "ego"
LIGHT_RANGE_M = 150.0  # lights further ahead on the route are not reported
STOP_LINE_SLACK_M = 0.3  # the ego's front this close to a stop line has crossed it (SUMO's mapping aside)
STOP_LINE_DROP_M = 20.0  # a light held short of its stop line is forgotten once the ego is this far from it
GRADE_SEPARATION_M = 3.0  # actors whose road lies this much above or below the ego's cannot touch it
SUMO_CONTACT_TOLERANCE_M = 1.0  # a collision SUMO reports counts only where our boxes come this close
MAP_TOLERANCE_M = 1.5  # SUMO's mapped ego position may differ this much from ours before it is re-mapped freely
JUNCTION_MAP_TOLERANCE_M = 4.0  # ... inside a junction on its route (internal lanes are chords of the turn)
PEDESTRIAN_BOX_M = (0.5, 0.6)  # length, width of a walking person's footprint
# libsumo variable ids used in subscriptions (pos is VAR_POSITION3D: x, y, z)
VAR = dict(pos=0x39, angle=0x43, speed=0x40, length=0x44, width=0x4D, vclass=0x49, road=0x50, lane=0x52,
           lane_pos=0x56, route_index=0x69, edges=0x54)
LIGHT_STATES = {"r": "red", "R": "red", "y": "yellow", "Y": "yellow", "g": "green", "G": "green"}


def actor_kind(vclass: str) -> str:
    return "cyclist" if vclass == "bicycle" else "vehicle"


def sumo_angle(yaw_rad: float) -> float:
    """Our yaw (ccw from +x, rad) -> SUMO's heading (degrees clockwise from north)."""
    return (90.0 - math.degrees(yaw_rad)) % 360.0


def yaw_of(sumo_deg: float) -> float:
    """SUMO's heading (degrees clockwise from north) -> our yaw (ccw from +x, rad)."""
    return math.radians(90.0 - sumo_deg)
