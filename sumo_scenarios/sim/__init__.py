"""The co-simulation runtime: the only package that imports libsumo.

``World`` (``world.py``) runs a scenario with an externally driven ego; ``Traffic``
(``traffic.py``) keeps background vehicles and pedestrians topped up; ``events.py``
drives the scenario events. The frozen dataclasses it hands out are plain data in
``sumo_scenarios.state`` (re-exported here), the route's centreline a ``towns.routing.Centreline``.
"""

from towns.compile import sumo_home

sumo_home()  # SUMO_HOME from the eclipse-sumo wheel, before libsumo loads

from sumo_scenarios.sim.common import DT_S, EGO_ID, STEPS_PER_S, sumo_angle  # noqa: E402
from sumo_scenarios.state import (Actor, Collision, EgoState, EventFired, LightPassed,  # noqa: E402
                                  TrafficLight, WorldState)
from sumo_scenarios.sim.traffic import Traffic  # noqa: E402
from sumo_scenarios.sim.world import World, WorldError  # noqa: E402

__all__ = ["DT_S", "EGO_ID", "STEPS_PER_S", "Actor", "Collision", "EgoState", "EventFired", "LightPassed",
           "Traffic", "TrafficLight", "World", "WorldError", "WorldState", "sumo_angle"]
