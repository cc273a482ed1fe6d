"""``langauto render``: drive a scenario with the baseline to a moment and draw its contact sheet.

Also drives a whole run with sensors on and records it (``--record run.rrd``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from langauto.agents import RouteInfo
from langauto.agents.process import InProcessAgent
from langauto.rollout import Rollout, scenario_course
from sumo_scenarios.scenario import Scenario, ScenarioError, load_scenario, loads_scenario
from sumo_scenarios.sensors.render import SensorFrame, Sensors
from sumo_scenarios.sensors.rig import PRESETS
from sumo_scenarios.sim import DT_S, World

DEFAULT_SCENE = """
{map_line}
seed = 0
duration_s = 30
[traffic]
vehicles = 60
[pedestrians]
count = 40
"""


def _same_map(a: str, b: str) -> bool:
    from towns import is_map_file

    if is_map_file(a) and is_map_file(b):
        return Path(a).resolve() == Path(b).resolve()
    return a == b


def scenario_for(town: str | None, scenario: str | None, weather: str | None) -> Scenario:
    """The scenario to drive: the file's (checked against its network), or a default scene in ``town``
    (a town name or a .net.xml/.xodr map; no pedestrians on a map without sidewalks)."""
    import json

    from towns import is_map_file

    if scenario:
        sc = load_scenario(scenario)
        if town and not _same_map(sc.map_ref, town):
            raise ScenarioError(str(scenario), "town", f"the town given with --town ({town})", sc.map_ref)
    else:
        ref = town or "Town01"
        key = "net" if is_map_file(ref) else "town"
        if key == "net":
            ref = str(Path(ref).resolve())
        sc = loads_scenario(DEFAULT_SCENE.format(map_line=f"{key} = {json.dumps(ref)}"), "<render>")
        from towns import resolve_net
        from sumo_scenarios.scenario import check_network
        from towns.netfile import edge_infos

        net = resolve_net(sc.map_ref).net
        if not any(e.has_sidewalk for e in edge_infos(net)):
            print(f"note: {ref} has no sidewalks: the scene has no pedestrians")
            sc = sc.replace(pedestrians=dataclasses.replace(sc.pedestrians, count=0))
        sc = check_network(sc, net)
    return sc.replace(weather=weather) if weather else sc


def drive(sc: Scenario, steps: int, rig: str = "default", record: Path | None = None) -> SensorFrame:
    """Run ``steps`` steps with the baseline (with ``record``, every state rendered and recorded, the last one
    too); the sensor frame of the state they lead to."""
    recorder = None
    if record is not None:
        from sumo_scenarios.sensors.record import Recorder

        recorder = Recorder(record, name=sc.name)
    try:
        with World(sc) as world:
            st = world.start()
            course = scenario_course(world)
            sensors = Sensors(world.files, PRESETS[rig], sc.weather, sc.seed)
            hooks = [lambda t: recorder.log(t.state, t.frame)] if recorder is not None else []
            ro = Rollout(world, st, course, sensors=sensors if recorder is not None else None, hooks=hooks,
                         ends=lambda *_: "", max_steps=max(steps, 1))  # exactly ``steps`` steps
            if steps > 0:
                trace = ro.run(InProcessAgent("baseline"), RouteInfo(sc.map_ref, sc.weather, "render",
                                                                     course.framed.plan))
                if course.log.termination == "crash":
                    raise RuntimeError(f"{sc.source}: {course.log.crash}\n{trace}")
            frame = sensors.render(ro.state, world.signal_states())
            if recorder is not None:
                recorder.log(ro.state, frame)
            return frame
    finally:
        if recorder is not None:
            recorder.close()


def main(town: str | None, scenario: str | None, weather: str | None, out: Path, step: int, rig: str,
         record: Path | None) -> Path:
    from sumo_scenarios.sensors.sheet import save_sheet

    sc = scenario_for(town, scenario, weather)
    if step * DT_S > sc.duration_s:
        raise ValueError(f"--step {step} ({step * DT_S:g} s) is past the end of {sc.source} "
                         f"(duration_s = {sc.duration_s:g} s)")
    frame = drive(sc, step, rig, record)
    path = save_sheet(frame, out, f"{sc.name} {sc.map_ref} t={step * DT_S:.1f}s")
    print(f"wrote {path}" + (f" and {record}" if record else ""))
    return path
