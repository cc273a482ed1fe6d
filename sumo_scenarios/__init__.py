"""Scenario files and the co-simulation runtime (libsumo world, externally driven ego)."""

from sumo_scenarios.ego import Control, EgoParams
from sumo_scenarios.scenario import Scenario, ScenarioError, load_scenario, loads_scenario

__all__ = ["Control", "EgoParams", "Scenario", "ScenarioError", "load_scenario", "loads_scenario"]
