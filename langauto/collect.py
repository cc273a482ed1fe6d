"""The dataset recorder: the expert drives training routes and every 10 Hz frame is written.

Layout of a dataset folder (file names, encodings and dtypes are those of :mod:`langauto.dataset`,
the contract the training datasets and the agents read through)::

    DIR/index.json                       episodes finished (route id, frames, split)
    DIR/<route>/episode.json             written last: the episode is complete
    DIR/<route>/clips.json               instruction clips and notices
    DIR/<route>/frames/000042/           one folder per frame, renamed into place when complete
        rgb_front.jpg rgb_left.jpg rgb_right.jpg rgb_rear.jpg   (JPEG quality 90: dataset.encode_frame)
        depth_front.png ... (uint16, centimetres)   semantic_front.png ... (CARLA class ids)
        lidar.npy (float16, P x 4: x, y, z, intensity, ego frame)   lidar_semantic.npy (uint8)
        birdview.png  detection.npy (float16, 20 x 20 x 7)
        measurements.json  actors.json

``measurements.json`` uses LMDrive's keys where they apply (x, y, theta, speed, target_speed,
command, steer, throttle, brake, weather_id, is_junction, is_vehicle_present, ...). Each frame also
has ``future_waypoints``: the ego's next 50 positions (0.1 s ... 5.0 s later) in THAT frame's ego
frame (x forward, y left, m), ``future_known``: how many of them were driven (at the episode's end
the last position is repeated), ``light_state``: the renderer's light label (red, yellow,
green, off or none), and the route's centreline beside them: ``route_s_m`` (the frame's position
projected on the route's centreline, arc length m), ``route_offset_m`` (its signed distance from
it, m, left positive), ``route_heading_rad`` (its heading less the centreline's, left positive) and
``route_waypoints``: each of the 50 future positions moved onto the
centreline at its own arc length (same frame and layout as ``future_waypoints``: where the expert
went, without the disturbances' and the controller's lateral error), and ``plan_waypoints``: the 50
positions the expert's own plan gives at that frame (``langauto.agents.expert.plan_positions``: along
its centreline at its target speed, never past the point it means to stop short of, so they collapse
onto the car where it stops for a light, a stop line, a walker or a leader; same frame and layout);
``target_speed`` is the speed the expert asked for at that frame. The expert drives
with small steering disturbances (``disturbed`` on the frames they are applied to: the data shows
recoveries); the recorded controls are the expert's own. An interrupted collection resumes:
finished episodes are kept, a half-written one is redone.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from langauto import dataset as D
from langauto.agents import RouteInfo
from langauto.instructions import Instructor
from langauto.metrics import deviated
from langauto.pool import Task, run_pool
from langauto.rollout import Course, Rollout, Tick, start_course
from langauto.routes import Route
from langauto.runner import RunConfig, scenario_for
from sumo_scenarios.ego import Control
from sumo_scenarios.sensors.labels import to_ego
from sumo_scenarios.weather import weather_id

FORMAT = 4  # episode.json's "format": 2 adds future_known and light_state to measurements.json, 3 route_s_m,
#   route_offset_m, route_heading_rad, route_waypoints and disturbed, 4 plan_waypoints and the expert's own
#   target_speed (before: its cruise speed)
FUTURE = D.FUTURE_STEPS  # future positions per frame (5 s at 10 Hz)


@dataclass(frozen=True)
class CollectConfig:
    rig: str = "default"
    disturb_every_s: float = 8.0  # a steering disturbance about this often
    disturb_s: float = 0.8  # lasting this long
    disturb_steer: float = 0.12  # of this size (CARLA steer units)
    disturb_min_fraction: float = 1.0  # < 1: each disturbance's size drawn from this fraction of it up to it
    min_clip_frames: int = 20  # 2 s
    max_clip_frames: int = 200  # 20 s
    misleading_clip_frames: tuple[int, int] = (32, 160)
    max_frames: int = 3000  # per episode
    max_stopped_s: float = 60.0  # an episode ends after standing this long (a jam teaches nothing more)
    # on-policy distillation (DAgger): a student drives, the expert labels every frame and takes over
    student: str = ""  # an agent (--agent's names) that drives instead of the disturbed expert; "": none
    student_options: dict = dataclasses.field(default_factory=dict)  # its keyword arguments
    beta: float = 0.0  # each step the expert drives with this probability (DAgger's mixing)
    takeover_m: float = 2.0  # the expert drives while the car is this far off the centreline, until 0.5 m

    def __post_init__(self):
        if not 0.0 <= self.beta <= 1.0 or not self.takeover_m > 0.5:
            raise ValueError("CollectConfig: beta in [0, 1] and takeover_m > 0.5")
        if self.student_options and not self.student:
            raise ValueError("CollectConfig: student_options without a student")

    def to_dict(self) -> dict:
        """Plain data (a pool task's arguments); ``from_dict`` gives the same config back."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "CollectConfig":
        return cls(**{**d, "misleading_clip_frames": tuple(d["misleading_clip_frames"])})


def _road_option(route: Route, s: float) -> str:
    return next((m.option for m in route.manoeuvres if m.start_s_m <= s < m.end_s_m), "LANEFOLLOW")


def _measurements(st, control: Control, expert: Control, route: Route, progress_s: float, frame, target_mps: float
                  ) -> dict:
    e = st.ego
    light = next((lt for lt in st.lights if lt.distance_m <= 40.0), None)
    near = [a for a in st.actors if math.hypot(a.x_m - e.x_m, a.y_m - e.y_m) < 20.0]
    return {
        "x": e.x_m, "y": e.y_m, "theta": e.yaw_rad, "speed": e.speed_mps, "target_speed": target_mps,
        "command": _road_option(route, progress_s), "steer": expert.steer, "throttle": expert.throttle,
        "brake": expert.brake, "applied_steer": control.steer, "applied_throttle": control.throttle,
        "applied_brake": control.brake, "weather_id": weather_id(route.weather), "is_junction": e.edge_id.startswith(":"),
        "is_vehicle_present": any(a.kind == "vehicle" for a in near),
        "is_bike_present": any(a.kind == "cyclist" for a in near),
        "is_pedestrian_present": any(a.kind == "pedestrian" for a in near),
        "is_red_light_present": bool(light and light.state == "red"),
        "is_stop_sign_present": bool(frame.labels.stop_sign),
        "should_slow": bool(light and light.state in ("red", "yellow")) or any(
            a.kind == "pedestrian" for a in near),
        "should_brake": bool(expert.brake > 0.3), "affected_light": light.tls_id if light else "",
        "affected_light_state": light.state if light else "none", "light_state": frame.labels.light_state,
        "route_progress_m": progress_s,
        "step": st.step, "time_s": st.time_s,
    }


def _actors(st) -> dict:
    e = st.ego
    out = {"vehicles": [], "walkers": [], "lights": []}
    for a in st.actors:
        if math.hypot(a.x_m - e.x_m, a.y_m - e.y_m) > 50.0:
            continue
        fx, fy = to_ego(e, a.x_m, a.y_m)
        item = {"id": a.id, "kind": a.kind, "x": a.x_m, "y": a.y_m, "ego_x": fx, "ego_y": fy, "yaw": a.yaw_rad,
                "speed": a.speed_mps, "vx": a.speed_mps * math.cos(a.yaw_rad), "vy": a.speed_mps * math.sin(a.yaw_rad),
                "length": a.length_m, "width": a.width_m}
        out["walkers" if a.kind == "pedestrian" else "vehicles"].append(item)
    for lt in st.lights:
        if lt.distance_m <= 70.0:
            out["lights"].append({"id": lt.tls_id, "state": lt.state, "distance": lt.distance_m})
    return out


def write_frame_record(folder: Path, frame, meas: dict, actors: dict) -> None:
    """Write one frame folder (atomically) from a SensorFrame, its measurements and actors."""
    cams = frame.cameras
    files = D.encode_frame({c: cams[c].rgb for c in D.CAMERAS}, frame.lidar)
    files |= D.encode_labels({c: cams[c].depth_m for c in D.LABEL_CAMERAS},
                             {c: cams[c].semantic for c in D.LABEL_CAMERAS}, frame.lidar_semantic,
                             frame.labels.detection, frame.labels.bev)
    files[D.MEASUREMENTS_FILE] = json.dumps(meas).encode()
    files[D.ACTORS_FILE] = json.dumps(actors).encode()
    D.write_frame(folder, files)


class _ExpertLabelled:
    """What the collector's drivers share: the expert beside them, whose answer (``intended``) and plan
    label each frame; ``who`` drove the last step."""

    access, needs_sensors = "privileged", False
    who, disturbed, last_waypoints, last_notes = "expert", False, None, None

    @property
    def plan(self):
        """The expert's ExpertPlan of the last step."""
        return self.expert.agent.last_plan

    def planned_positions(self):
        """(50, 2) world xy of the expert's plan at the last step (``ExpertAgent.planned_positions``)."""
        return self.expert.agent.planned_positions()

    def close(self) -> None:
        pass


class DisturbedExpert(_ExpertLabelled):
    """The collector's driver: the privileged expert, with a steering disturbance added now and then.

    ``intended`` is the expert's own answer for the last step (what the dataset records as the
    control); ``disturbed`` says whether a disturbance was added to it. The disturbances are drawn
    from their own seeded stream (``{seed}:disturbances``).
    """

    name = "expert"

    def __init__(self, cfg: CollectConfig, seed: int):
        from langauto.agents.process import InProcessAgent
        from sumo_scenarios.sim import DT_S

        self.expert, self.cfg, self.dt_s = InProcessAgent("expert"), cfg, DT_S
        self.rng = random.Random(f"{seed}:disturbances")
        self.next_at = max(1, int(self.rng.uniform(0.5, 1.5) * cfg.disturb_every_s / DT_S))
        self.until, self.size = -1, 0.0
        self.intended: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def reset(self, info) -> None:
        self.expert.reset(info)

    def act(self, obs) -> tuple[float, float, float]:
        self.intended = self.expert.act(obs)
        step, cfg = obs.step, self.cfg
        if step == self.next_at:
            self.until = step + int(cfg.disturb_s / self.dt_s)
            self.size = self.rng.choice([-1.0, 1.0]) * cfg.disturb_steer
            if cfg.disturb_min_fraction < 1.0:  # (the default draws nothing more)
                self.size *= self.rng.uniform(cfg.disturb_min_fraction, 1.0)
            self.next_at = step + max(1, int(self.rng.uniform(0.5, 1.5) * cfg.disturb_every_s / self.dt_s))
        on = step < self.until
        self.disturbed = on and self.size != 0.0
        steer, throttle, brake = self.intended
        return (steer + self.size, throttle, brake) if on else self.intended


class StudentWithExpert(_ExpertLabelled):
    """The distillation collector's driver (DAgger, Ross et al. 2011): the student drives; the privileged
    expert, beside it on the same state, answers every step (the frame's label: ``intended``, its
    ``plan``) and drives instead where it takes over:

    - with probability ``beta`` at each step (the mixing of DAgger's rounds);
    - while the car is more than ``takeover_m`` off the route's centreline, until it is back within 0.5 m;
    - for 1 s where the expert brakes hard (>= 0.5) and the student does not (a contact to come);
    - for 2 s where the student has stood 2 s while the expert would drive on (stopped for no reason).

    ``who`` says who drove the last step (every frame records it). The student is told what its access
    level is told (``RouteInfo.for_level``; its observation is cut to its level's fields).
    """

    needs_sensors, name = True, "student+expert"

    def __init__(self, cfg: CollectConfig, seed: int):
        from langauto.agents.process import InProcessAgent, start_agent

        self.expert, self.cfg = InProcessAgent("expert"), cfg
        self.student = start_agent(cfg.student, cfg.student_options)
        self.rng = random.Random(f"{seed}:takeover")
        self.intended: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.who = "student"
        self.off_route, self.expert_steps, self.stood = False, 0, 0

    def reset(self, info: RouteInfo) -> None:
        from langauto.agents.expert import Progress

        self.expert.reset(info)
        self.student.reset(RouteInfo.for_level(self.student.access, info.town, info.weather, info.episode_token,
                                               info.plan))
        self.progress = Progress(info.plan.centreline, info.plan.start_s_m)
        self.line = info.plan.centreline

    def act(self, obs) -> tuple[float, float, float]:
        self.intended = self.expert.act(obs)
        mine = obs.for_level(self.student.access)
        if not self.student.needs_sensors:
            mine = dataclasses.replace(mine, cameras=None, lidar=None)
        answer = self.student.act(mine)
        self.last_waypoints, self.last_notes = self.student.last_waypoints, self.student.last_notes
        e = obs.state.ego
        x, y, _ = self.line.pose_at(self.progress.update(e.x_m, e.y_m))
        offset_m = math.hypot(e.x_m - x, e.y_m - y)
        self.off_route = offset_m > self.cfg.takeover_m or (self.off_route and offset_m > 0.5)
        if self.intended[2] >= 0.5 and answer[2] < 0.5 and e.speed_mps > 1.0:
            self.expert_steps = max(self.expert_steps, 10)  # it sees a contact coming that the student does not
        self.stood = self.stood + 1 if e.speed_mps < 0.1 and self.intended[1] > 0.3 else 0
        if self.stood > 20:
            self.expert_steps, self.stood = max(self.expert_steps, 20), 0
        mixed = self.rng.random() < self.cfg.beta
        expert = self.off_route or self.expert_steps > 0 or mixed
        self.expert_steps = max(0, self.expert_steps - 1)
        self.who = "expert" if expert else "student"
        return self.intended if expert else answer

    def close(self) -> None:
        self.student.close()


def collection_end(max_stopped_s: float):
    """The collector's route-end rule: the route's end reached, standing ``max_stopped_s``, or off the route."""
    from sumo_scenarios.sim import DT_S

    def ends(waypoints: np.ndarray, passed: int, rec, slow_steps: int) -> str:
        if passed >= len(waypoints) - 2:
            return "completed"
        if slow_steps * DT_S > max_stopped_s:
            return "stopped"
        if deviated(waypoints, passed, np.array([rec.x_m, rec.y_m])):
            return "route_deviation"
        return ""

    return ends


class FrameWriter:
    """The rollout hook that writes each frame folder once its 50 future positions are known."""

    def __init__(self, ep_dir: Path, course: Course, world, driver: DisturbedExpert):
        self.ep_dir, self.route, self.path, self.driver = ep_dir, course.route, world.route_path, driver
        self.wp_s = course.framed.waypoint_s_m
        self.route_s, self.passed = course.route.start_s_m, 0  # the centreline position and progress so far
        self.pending: list[tuple] = []  # frames waiting for their future waypoints
        self.shown: list = []  # what each frame showed (the clips come from it)
        self.drivers: list[str] = []  # who drove each frame (student | expert)

    def __call__(self, t: Tick) -> None:
        self.shown.append(t.shown)
        self.drivers.append(self.driver.who)
        progress = float(self.wp_s[min(self.passed, len(self.wp_s) - 1)])  # where the step started
        plan = self.driver.plan
        meas = _measurements(t.state, Control(*t.sent), Control(*self.driver.intended), self.route, progress,
                             t.frame, plan.target_mps)
        meas["events"] = [ev.kind for ev in t.state.events]  # scenario events fired as this frame's state began
        meas["disturbed"] = self.driver.disturbed
        meas["driver"] = self.driver.who
        meas["plan_waypoints"] = [_to_ego_xy(meas["theta"], x - meas["x"], y - meas["y"])
                                  for x, y in self.driver.planned_positions()]
        self.route_s = on_route(meas, self.path.xy, self.path.s_m, self.route_s)
        self.pending.append((t.step, t.frame, meas, _actors(t.state)))
        self.passed = t.passed
        _flush(self.pending, self.ep_dir, self.path, final=False)

    def close(self) -> None:
        _flush(self.pending, self.ep_dir, self.path, final=True)


def collect_route(route: Route, out_dir: Path, cfg: CollectConfig = CollectConfig(),
                  run_cfg: RunConfig = RunConfig(), split: str = "train") -> dict:
    """Drive and record one route; returns its episode summary. Skips a route already complete."""
    from sumo_scenarios.sensors.render import Sensors
    from sumo_scenarios.sensors.rig import PRESETS
    from sumo_scenarios.sim import World

    ep_dir = Path(out_dir) / route.id
    done = ep_dir / "episode.json"
    if done.exists():
        return _episode_record(done)
    if ep_dir.exists():
        shutil.rmtree(ep_dir)  # a half-written episode is collected again from the start
    (ep_dir / D.FRAMES_DIR).mkdir(parents=True)
    sc = scenario_for(route, 0, run_cfg)
    t0 = time.perf_counter()
    with World(sc, route=route.edges, start_s_m=route.start_s_m) as world:
        st = world.start()
        course = start_course(world, route, 0, sc.seed, run_cfg.instructions)
        driver = StudentWithExpert(cfg, sc.seed) if cfg.student else DisturbedExpert(cfg, sc.seed)
        writer = FrameWriter(ep_dir, course, world, driver)
        ro = Rollout(world, st, course, sensors=Sensors(world.files, PRESETS[cfg.rig], sc.weather, sc.seed),
                     hooks=[writer], ends=collection_end(cfg.max_stopped_s), max_steps=cfg.max_frames)
        try:
            trace = ro.run(driver, RouteInfo(route.town, route.weather, "", course.framed.plan))
        finally:
            driver.close()
        if course.log.termination not in ("completed", "stopped", "route_deviation", "timeout"):
            raise RuntimeError(f"{route.id}: {course.log.termination}: {course.log.crash}\n{trace}")
    n_frames = len(course.log.steps)
    completed = ro.passed >= len(course.framed.waypoints) - 2
    clips = _clips(course.instructor, writer.shown, cfg, route_done=completed)
    (ep_dir / "clips.json").write_text(json.dumps(clips, indent=1))
    summary = {"route_id": route.id, "town": route.town, "weather": route.weather, "split": split,
               "frames": n_frames, "clips": len(clips["clips"]), "seconds": round(time.perf_counter() - t0, 2),
               "completed": completed, "format": FORMAT, "disturbances": disturbances(cfg), "rig": cfg.rig,
               "distillation": distillation(cfg),
               "student_frames": sum(1 for sh in writer.drivers if sh == "student")}
    done.write_text(json.dumps(summary, indent=1))
    return summary


def _flush(pending: list, ep_dir: Path, path, final: bool) -> None:
    """Write every pending frame whose 50 future positions are known (all of them at the end)."""
    while pending and (final or len(pending) > FUTURE):
        step, frame, meas, actors = pending.pop(0)
        later = [m for _s, _f, m, _a in pending]
        meas["future_waypoints"], meas["future_known"] = future_positions(meas, later)
        meas["route_waypoints"] = route_positions(meas, later, path.xy, path.s_m)
        write_frame_record(D.frame_dir(ep_dir, step), frame, meas, actors)


def on_route(meas: dict, path_xy: np.ndarray, path_s_m: np.ndarray, last_s_m: float) -> float:
    """Project a frame's position (``x``, ``y``) on the route's centreline; sets ``route_s_m``,
    ``route_offset_m`` (left of the centreline positive) and ``route_heading_rad`` (the heading
    ``theta`` less the centreline's there, turned left positive) in ``meas``; returns the arc length.

    Only the centreline from 5 m behind to 20 m ahead of ``last_s_m`` (the previous frame's) is
    searched, so a path that passes near itself (a loop, a return leg) is not jumped onto.
    ``path_xy`` (N, 2) world m, ``path_s_m`` (N,) its arc length.
    """
    lo = min(max(int(np.searchsorted(path_s_m, last_s_m - 5.0)) - 1, 0), len(path_s_m) - 2)
    hi = min(int(np.searchsorted(path_s_m, last_s_m + 20.0)) + 1, len(path_s_m) - 1)
    a, b = path_xy[lo:hi], path_xy[lo + 1:hi + 1]  # (M, 2) segment starts and ends
    p = np.array([meas["x"], meas["y"]])
    d = b - a  # (M, 2)
    seg2 = np.maximum((d * d).sum(1), 1e-12)  # (M,)
    u = np.clip(((p - a) * d).sum(1) / seg2, 0.0, 1.0)  # (M,) where on each segment the nearest point lies
    near = a + u[:, None] * d  # (M, 2)
    k = int(np.argmin(((p - near) ** 2).sum(1)))
    s = float(path_s_m[lo + k] + u[k] * (path_s_m[lo + k + 1] - path_s_m[lo + k]))
    side = float(d[k, 0] * (p[1] - a[k, 1]) - d[k, 1] * (p[0] - a[k, 0]))  # > 0: left of the direction of travel
    meas["route_s_m"] = s
    meas["route_offset_m"] = math.copysign(float(np.hypot(*(p - near[k]))), side)
    heading = meas["theta"] - math.atan2(d[k, 1], d[k, 0])
    meas["route_heading_rad"] = math.atan2(math.sin(heading), math.cos(heading))  # (-pi, pi], left of the lane +
    return s


def route_positions(meas: dict, later: list[dict], path_xy: np.ndarray, path_s_m: np.ndarray
                    ) -> list[tuple[float, float]]:
    """The next 50 positions after a frame moved onto the route's centreline, in the frame's ego frame.

    Entry k is the centreline point at the arc length (``route_s_m``) of where the ego is k + 1
    frames later (past the last known frame, the last one's, as ``future_positions``).
    """
    out = []
    for k in range(FUTURE):
        s = (later[min(k, len(later) - 1)] if later else meas)["route_s_m"]
        x, y = float(np.interp(s, path_s_m, path_xy[:, 0])), float(np.interp(s, path_s_m, path_xy[:, 1]))
        out.append(_to_ego_xy(meas["theta"], x - meas["x"], y - meas["y"]))
    return out


def future_positions(meas: dict, later: list[dict]) -> tuple[list[tuple[float, float]], int]:
    """The next 50 positions after a frame, in its ego frame, and how many were driven.

    ``later`` are the following frames' measurements (x, y world); entry k of the result is where
    the ego is k + 1 frames later. Past the last known frame its position is repeated (the frame's
    own position when there is none).
    """
    future = []
    for k in range(FUTURE):
        src = later[min(k, len(later) - 1)] if later else meas
        future.append(_to_ego_xy(meas["theta"], src["x"] - meas["x"], src["y"] - meas["y"]))
    return future, min(FUTURE, len(later))


def _to_ego_xy(theta: float, dx: float, dy: float) -> tuple[float, float]:
    c, s = math.cos(theta), math.sin(theta)
    return c * dx + s * dy, -s * dx + c * dy


def _clips(instructor: Instructor, shown_log: list, cfg: CollectConfig, route_done: bool) -> dict:
    """Instruction clips (2-20 s, one instruction each) and notices, from what was shown.

    A navigation clip runs from the frame its instruction first shows to the frame before the next
    one takes over; ``completed`` says whether it ended because the instruction was done (the next
    one came, or the route was finished) rather than by the 20 s cap or the episode's end;
    ``shown_end``: the last frame the instruction was shown (past ``end`` when the cap cut the clip),
    so training windows can cover every frame an agent would see with that instruction.
    """
    clips, notices = [], []
    n = len(shown_log)
    spans: list[list[int]] = []  # [nav index, first frame, first frame of the next]
    for k, sh in enumerate(shown_log):
        if sh.notice and (k == 0 or shown_log[k - 1].notice != sh.notice):
            notices.append({"frame": k, "id": sh.notice_id, "text": sh.notice})
        if sh.misleading and spans:
            continue  # a misleading window interrupts the instruction in force; it does not end it
        if not spans or sh.nav_index != spans[-1][0]:
            if spans:
                spans[-1][2] = k
            spans.append([sh.nav_index, k, n])
    for idx, k0, k1 in spans:
        ended = k1 < n or route_done
        cap = k0 + cfg.max_clip_frames
        end = min(k1, cap)
        if end - k0 < cfg.min_clip_frames:
            continue
        if idx < 0:
            text, iid, family = instructor.start_text, instructor.start_id, "Other"
        else:
            inst = instructor.timeline[idx]
            text, iid, family = inst.text, inst.id, inst.family
        clips.append({"start": k0, "end": end - 1, "text": text, "id": iid, "family": family, "misleading": False,
                      "completed": ended and k1 <= cap, "shown_end": k1 - 1})
    k = 0
    lo, hi = cfg.misleading_clip_frames
    while k < n:
        sh = shown_log[k]
        if sh.misleading:
            m = instructor.misleading[sh.misleading_index]  # ordinary expert driving: the target is "ignore it"
            length = min(max(lo, sum(1 for x in shown_log[k:k + hi] if x.misleading_index == sh.misleading_index)), hi)
            if min(n, k + length) - k >= lo:
                clips.append({"start": k, "end": min(n, k + length) - 1, "text": m.text, "id": m.id,
                              "family": m.family, "misleading": True, "reason": m.reason, "completed": True})
            while k < n and shown_log[k].misleading:
                k += 1
        k += 1
    clips.sort(key=lambda c: (c["start"], c["misleading"]))
    return {"clips": clips, "notices": notices, "frames": n}


def distillation(cfg: CollectConfig) -> dict:
    """The distillation settings an episode was collected with (in its episode.json; no student: {})."""
    if not cfg.student:
        return {}
    return {"student": cfg.student, "student_options": cfg.student_options, "beta": cfg.beta,
            "takeover_m": cfg.takeover_m}


def disturbances(cfg: CollectConfig) -> dict:
    """The disturbance settings an episode was collected with (in its episode.json)."""
    return {k: getattr(cfg, k) for k in ("disturb_every_s", "disturb_s", "disturb_steer", "disturb_min_fraction")}


def _episode_record(path: Path) -> dict:
    """A finished episode's episode.json (a ValueError naming it where it is not one)."""
    ep = D.read_json(path)
    if not isinstance(ep.get("route_id"), str) or not isinstance(ep.get("frames"), int):
        raise ValueError(f"{path}: expected an episode record with 'route_id' and 'frames' (delete the folder to "
                         "collect it again)")
    return ep


def write_index(out_dir: Path) -> list[dict]:
    eps = [_episode_record(p) for p in sorted(Path(out_dir).glob("*/episode.json"))]
    (Path(out_dir) / "index.json").write_text(json.dumps(eps, indent=1))
    return eps


def _collect_child(route_d: dict, out_dir: str, cfg_d: dict, split: str) -> dict:
    route = Route.from_dict(route_d)
    cfg = CollectConfig.from_dict(cfg_d)
    try:
        return collect_route(route, Path(out_dir), cfg, split=split)
    except Exception as exc:  # one route's failure does not stop the collection
        return {"route_id": route.id, "failed": f"{type(exc).__name__}: {exc}"}


def collect(routes: list[Route], out_dir: Path, cfg: CollectConfig = CollectConfig(), workers: int = 1,
            split: str = "train", progress: bool = True, wall_timeout_s: float = 3600.0) -> list[dict]:
    """Collect every route not yet complete in ``out_dir``, each in a fresh process of the pool (one
    that dies or runs past ``wall_timeout_s`` is that route's failure, in ``failed.json``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for done in sorted(out_dir.glob("*/episode.json")):  # a resumed collection must not mix two recorders' data
        ep = _episode_record(done)
        if ep.get("format") != FORMAT:
            raise ValueError(f"{out_dir} holds episodes of another recorder format ({done}: "
                             f"{ep.get('format')!r}, this one writes {FORMAT}): use a new --out folder")
        if ep.get("distillation", {}) != distillation(cfg):
            raise ValueError(f"{out_dir} holds episodes collected with another student or mixing ({done}: "
                             f"{ep.get('distillation', {})}, asked for {distillation(cfg)}): use a new --out folder")
        if D.episode_rig(ep) != cfg.rig:
            raise ValueError(f"{out_dir} holds episodes rendered with another rig ({done}: {D.episode_rig(ep)!r}, "
                             f"asked for {cfg.rig!r}): use a new --out folder")
        if ep.get("disturbances", disturbances(cfg)) != disturbances(cfg):
            raise ValueError(f"{out_dir} holds episodes collected with other disturbances ({done}: "
                             f"{ep['disturbances']}, asked for {disturbances(cfg)}): use a new --out folder")
    todo = [r for r in routes if not (out_dir / r.id / "episode.json").exists()]
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="collect", unit="route")
    failures = []

    def done(_task: Task, res: dict) -> None:
        if "failed" in res:
            failures.append(res)
        if bar is not None:
            bar.update(1)

    cfg_d = cfg.to_dict()
    run_pool([Task((r.id,), _collect_child, (r.as_dict(), str(out_dir), cfg_d, split)) for r in todo], workers,
             wall_timeout_s, done, lambda task, why, _wall_s: {"route_id": task.key[0], "failed": why})
    if bar is not None:
        bar.close()
    if failures:
        (out_dir / "failed.json").write_text(json.dumps(failures, indent=1))
    return write_index(out_dir)
