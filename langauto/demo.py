"""The foundation demo: the blind baseline drives a scenario's ego route; a summary of what happened.

The baseline (``langauto.agents.baseline``: pure pursuit on the route's centreline at a constant
speed, blind to lights and traffic) drives through the rollout, as every agent does; the summary
says what the World did around it (collisions, lights, scripted events).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from langauto.agents import RouteInfo
from langauto.agents.process import InProcessAgent
from langauto.rollout import Rollout, Tick, scenario_course
from sumo_scenarios.scenario import Scenario, load_scenario
from sumo_scenarios.sim import DT_S, World

DEMO_SCENARIO = Path(__file__).resolve().parent.parent / "sumo_scenarios" / "library" / "demo_town01.toml"


@dataclass
class DemoSummary:
    scenario: str
    town: str
    duration_s: float = 0.0
    distance_m: float = 0.0
    route_m: float = 0.0
    route_progress_m: float = 0.0
    collisions: dict[str, int] = field(default_factory=dict)
    lights_passed: int = 0
    red_lights: int = 0
    events: dict[str, int] = field(default_factory=dict)
    max_actors_near: int = 0
    off_road_s: float = 0.0

    def table(self) -> str:
        rows = [("scenario", self.scenario), ("town", self.town), ("simulated", f"{self.duration_s:.1f} s"),
                ("distance driven", f"{self.distance_m:.1f} m"),
                ("route progress", f"{self.route_progress_m:.1f} of {self.route_m:.1f} m"),
                ("collisions", ", ".join(f"{k} {v}" for k, v in sorted(self.collisions.items())) or "none"),
                ("lights passed", f"{self.lights_passed} (red: {self.red_lights})"),
                ("events fired", ", ".join(f"{k} {v}" for k, v in sorted(self.events.items())) or "none"),
                ("most actors within 50 m", str(self.max_actors_near)), ("time off road", f"{self.off_road_s:.1f} s")]
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


class _Summarise:
    """The rollout hook that fills a DemoSummary from each step's state."""

    def __init__(self, summary: DemoSummary, wp_s):
        self.summary, self.wp_s = summary, wp_s

    def __call__(self, t: Tick) -> None:
        summary, st = self.summary, t.after
        summary.distance_m += st.ego.speed_mps * DT_S
        for c in st.collisions:
            summary.collisions[c.other_kind] = summary.collisions.get(c.other_kind, 0) + 1
        summary.lights_passed += len(st.lights_passed)
        summary.red_lights += len(st.red_lights_crossed)
        for ev in st.events:
            summary.events[ev.kind] = summary.events.get(ev.kind, 0) + 1
        summary.max_actors_near = max(summary.max_actors_near, len(st.actors))
        summary.off_road_s += 0.0 if st.ego.on_road else DT_S
        summary.duration_s = st.time_s
        summary.route_progress_m = float(self.wp_s[min(t.passed, len(self.wp_s) - 1)])


def run_demo(scenario: Scenario, record: Path | None = None, agent: str = "baseline") -> DemoSummary:
    """Drive the scenario with ``agent`` (baseline or expert: ours, in this process); with ``record``, render the
    sensors and log each step."""
    from langauto.runner import RecorderHook, open_sensors

    summary = DemoSummary(scenario.name, scenario.map_ref)
    with World(scenario) as world:
        st = world.start()
        course = scenario_course(world)
        summary.route_m = world.route_path.length_m
        summary.route_progress_m = course.route.start_s_m
        hooks, sensors = [_Summarise(summary, course.framed.waypoint_s_m)], None
        if record is not None:
            sensors = open_sensors(world, scenario, "default")
            hooks.append(RecorderHook(record, scenario.name))
        ro = Rollout(world, st, course, sensors=sensors, hooks=hooks)
        trace = ro.run(InProcessAgent(agent), RouteInfo(scenario.map_ref, scenario.weather, "demo",
                                                             course.framed.plan))
        if course.log.termination == "crash":
            raise RuntimeError(f"{scenario.source}: {course.log.crash}\n{trace}")
    return summary


def main(scenario_path: Path | None = None, record: Path | None = None, agent: str = "baseline") -> DemoSummary:
    sc = load_scenario(scenario_path or DEMO_SCENARIO)
    summary = run_demo(sc, record, agent)
    print(summary.table())
    if record is not None:
        print(f"recorded {record} (open it with: rerun {record})")
    return summary
