"""``langauto render``: drive a scenario with the lane follower to a moment and draw its contact sheet.

Also drives a whole run with sensors on and records it (``--record run.rrd``).
"""

from __future__ import annotations

from pathlib import Path

from langauto.demo import LaneFollower
from sumo_scenarios.scenario import Scenario, ScenarioError, load_scenario, loads_scenario
from sumo_scenarios.sensors.render import SensorFrame, Sensors
from sumo_scenarios.sensors.rig import PRESETS
from sumo_scenarios.sim import DT_S, World

DEFAULT_SCENE = """
town = "{town}"
seed = 0
duration_s = 30
[traffic]
vehicles = 60
[pedestrians]
count = 40
"""


def scenario_for(town: str | None, scenario: str | None, weather: str | None) -> Scenario:
    if scenario:
        sc = load_scenario(scenario)
        if town and sc.map_ref != town:
            raise ScenarioError(str(scenario), "town", f"the town given with --town ({town})", sc.map_ref)
    else:
        sc = loads_scenario(DEFAULT_SCENE.format(town=town or "Town01"), "<render>")
    return sc.replace(weather=weather) if weather else sc


def drive(sc: Scenario, steps: int, rig: str = "default", record: Path | None = None,
          every: int = 1) -> SensorFrame:
    """Run ``steps`` steps with the lane follower; render (and record) every ``every`` steps; last frame."""
    recorder = None
    if record is not None:
        from sumo_scenarios.sensors.record import Recorder

        recorder = Recorder(record, name=sc.name)
    try:
        with World(sc) as world:
            st = world.start()
            sensors = Sensors(world.files, PRESETS[rig], sc.weather, sc.seed)
            driver = LaneFollower(world.route_path)
            frame = None
            for i in range(steps + 1):
                last = i == steps
                if recorder is not None or last:
                    if last or i % every == 0:
                        frame = sensors.render(st, world.signal_states())
                        if recorder is not None:
                            recorder.log(st, frame)
                if last:
                    break
                st = world.step(driver.act(st))
            return frame
    finally:
        if recorder is not None:
            recorder.close()


def main(town: str | None, scenario: str | None, weather: str | None, out: Path, step: int, rig: str,
         record: Path | None) -> Path:
    from sumo_scenarios.sensors.sheet import save_sheet

    sc = scenario_for(town, scenario, weather)
    frame = drive(sc, step, rig, record)
    path = save_sheet(frame, out, f"{sc.name} {sc.map_ref} t={step * DT_S:.1f}s")
    print(f"wrote {path}" + (f" and {record}" if record else ""))
    return path
