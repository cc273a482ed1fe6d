"""The foundation demo: a lane-following ego drives a scenario; a summary of what happened.

:class:`LaneFollower` is deliberately simple (pure pursuit on the route's centreline,
a speed target that stops for red/yellow lights and keeps a gap to whatever is
ahead). The privileged expert of the benchmark replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sumo_scenarios.ego import Control, EgoParams
from sumo_scenarios.scenario import Scenario, load_scenario
from sumo_scenarios.sim import DT_S, RoutePath, World, WorldState

DEMO_SCENARIO = Path(__file__).resolve().parent.parent / "sumo_scenarios" / "library" / "demo_town01.toml"


@dataclass
class LaneFollower:
    path: RoutePath
    params: EgoParams = EgoParams()
    cruise_mps: float = 8.0
    lat_accel_mps2: float = 2.0  # comfort limit in curves
    s_m: float = 0.0  # progress along the path (m)

    def act(self, st: WorldState) -> Control:
        e = st.ego
        self.s_m = self._progress(e.x_m, e.y_m)
        lookahead = max(4.0, 0.8 * e.speed_mps + 3.0)
        tx, ty, _ = self.path.pose_at(self.s_m + lookahead)
        dx, dy = tx - e.x_m, ty - e.y_m
        c, s = math.cos(e.yaw_rad), math.sin(e.yaw_rad)
        lx, ly = c * dx + s * dy, -s * dx + c * dy  # lookahead point, ego frame (x fwd, y left)
        curvature = 2.0 * ly / max(lx * lx + ly * ly, 1e-3)
        wheel = math.atan(curvature * self.params.wheelbase_m)  # + left
        steer = -wheel / self.params.max_steer_rad  # CARLA sign: + right
        target = min(self.cruise_mps, self._curve_speed())
        for light in st.lights[:1]:
            if light.state in ("red", "yellow") and 0.0 <= light.distance_m < e.speed_mps**2 / 6.0 + 8.0:
                target = 0.0 if light.distance_m < 12.0 else min(target, 0.5 * light.distance_m / 4.0)
        gap = self._gap_ahead(st)
        if gap is not None:
            target = min(target, max(0.0, (gap - 4.0) / 1.5))
        accel = 1.2 * (target - e.speed_mps)
        if target == 0.0 and e.speed_mps < 0.5:
            return Control(steer, 0.0, 1.0)
        return Control(steer, min(0.8, max(0.0, accel / 3.5)), min(1.0, max(0.0, -accel / 6.0)))

    def _progress(self, x: float, y: float) -> float:
        window = (self.path.s_m >= self.s_m - 5.0) & (self.path.s_m <= self.s_m + 30.0)
        idx = np.nonzero(window)[0]
        d = np.hypot(self.path.xy[idx, 0] - x, self.path.xy[idx, 1] - y)
        return float(max(self.s_m, self.path.s_m[idx[int(np.argmin(d))]]))

    def _curve_speed(self) -> float:
        ahead = (self.path.s_m > self.s_m) & (self.path.s_m < self.s_m + 20.0)
        pts = self.path.xy[ahead]
        if len(pts) < 3:
            return math.inf
        head = np.unwrap(np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0])))
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        kappa = np.abs(np.diff(head)) / np.maximum(seg[1:], 0.5)
        k = float(kappa.max()) if len(kappa) else 0.0
        return math.sqrt(self.lat_accel_mps2 / k) if k > 1e-3 else math.inf

    def _gap_ahead(self, st: WorldState) -> float | None:
        e = st.ego
        c, s = math.cos(e.yaw_rad), math.sin(e.yaw_rad)
        best = None
        for a in st.actors:
            dx, dy = a.x_m - e.x_m, a.y_m - e.y_m
            fx, fy = c * dx + s * dy, -s * dx + c * dy
            if 0.0 < fx < 35.0 and abs(fy) < 1.6 + a.width_m / 2:
                gap = fx - e.length_m / 2 - a.length_m / 2
                best = gap if best is None else min(best, gap)
        return best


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


def run_demo(scenario: Scenario, record: Path | None = None) -> DemoSummary:
    """Drive the scenario with the lane follower; with ``record``, render the sensors and log each step."""
    summary = DemoSummary(scenario.name, scenario.map_ref)
    recorder = sensors = None
    with World(scenario) as world:
        st = world.start()
        driver = LaneFollower(world.route_path)
        summary.route_m = world.route_path.length_m
        if record is not None:
            from sumo_scenarios.sensors.record import Recorder
            from sumo_scenarios.sensors.render import Sensors

            recorder = Recorder(record, name=scenario.name)
            sensors = Sensors(world.files, weather=scenario.weather, seed=scenario.seed)
        for _ in range(int(round(scenario.duration_s / DT_S))):
            control = driver.act(st)
            if recorder is not None:
                recorder.log(st, sensors.render(st, world.signal_states()), control)
            st = world.step(control)
            summary.distance_m += st.ego.speed_mps * DT_S
            for c in st.collisions:
                summary.collisions[c.other_kind] = summary.collisions.get(c.other_kind, 0) + 1
            summary.lights_passed += len(st.lights_passed)
            summary.red_lights += len(st.red_lights_crossed)
            for ev in st.events:
                summary.events[ev.kind] = summary.events.get(ev.kind, 0) + 1
            summary.max_actors_near = max(summary.max_actors_near, len(st.actors))
            summary.off_road_s += 0.0 if st.ego.on_road else DT_S
            if driver.s_m >= world.route_path.length_m - 3.0:
                break
        summary.duration_s = st.time_s
        summary.route_progress_m = driver.s_m
    if recorder is not None:
        recorder.close()
    return summary


def main(scenario_path: Path | None = None, record: Path | None = None) -> DemoSummary:
    sc = load_scenario(scenario_path or DEMO_SCENARIO)
    summary = run_demo(sc, record)
    print(summary.table())
    if record is not None:
        print(f"recorded {record} (open it with: rerun {record})")
    return summary
