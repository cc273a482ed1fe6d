"""The one loop that steps a World and asks a driver (Waymax's ``rollout``), and the parts it reads.

A :class:`Course` is what a started World's route gives the loop: the scored waypoints, the
instruction timeline and the empty episode log. A *driver* is anything with ``access``,
``needs_sensors``, ``reset(route_info)`` and ``act(observation) -> (steer, throttle, brake)``
(``langauto.agents.process``'s in-process agent and agent process are two). Each step:

1. the instruction shown at the ego's progress, then the sensor frame (when sensors are open);
2. the driver's answer to the observation of its access level (and a labeller's, if one rides along:
   it sees the privileged observation of the same state and never drives);
3. the harness's control from that answer (checked, clamped), the World stepped with it;
4. the episode log's line, then every hook called with the step's :class:`Tick`;
5. the route-end rule (completed, deviated, blocked; the course's timeout).

``Rollout.observe`` / ``Rollout.advance`` are the two halves of a step, for the Gymnasium env that
gets its control from outside; ``Rollout.run`` is the whole loop. Nothing else in the project steps
a World (tested). ``timings`` sums the wall seconds of each part of the loop, for the benches.
"""

from __future__ import annotations

import dataclasses
import math
import time
import traceback
from dataclasses import dataclass

import numpy as np

from langauto.agents import GroundTruth, InvalidControl, Observation, RouteInfo, RoutePlan, check_control
from langauto.agents.process import AgentFailure
from langauto.episode import EpisodeLog, StepRecord
from langauto.instructions import InstructionConfig, Instructor, Shown
from langauto.metrics import BLOCKED_S, COMPLETE_END_M, COMPLETE_RC, completion_pct, deviated, passed_waypoints, timeout_s
from langauto.routes import Route, scenario_route
from sumo_scenarios.ego import Control
from sumo_scenarios.sim import DT_S, World, WorldState
from towns.lanes import net_geometry
from towns.netfile import edge_infos
from towns.routing import directions_from, passing_spans

PARTS = ("instruction", "render", "agent", "labeller", "world", "log")  # the keys of Rollout.timings


def instruction_context(world: World) -> dict:
    """Questions the instruction timeline asks about the network at a route position."""
    plan = world.plan
    infos = {e.id: e for e in edge_infos(world.files.net)}

    def step_at(s):
        return next((st for st in plan.steps if st.start_s_m <= s < st.end_s_m), plan.steps[-1])

    def lane_at(s):
        st = step_at(s)
        lanes = infos[st.edge_id].driving_lane_indices
        return (lanes.index(st.lane_index) if st.lane_index in lanes else 0, len(lanes), 1)

    def on_highway(s):
        return infos[step_at(s).edge_id].kind in ("highway", "ramp")

    def road_word(s):
        return "highway" if on_highway(s) else "road"

    def t_missing(s):
        nxt = next((st for st in plan.steps if st.kind == "junction" and 0 <= st.start_s_m - s < 60.0), None)
        if nxt is None:
            return None
        dirs = directions_from(world.files.net, nxt.edge_id)
        if len({d for d in dirs if d in "slrLR"}) != 2:
            return None  # not a T seen from here
        for option, chars in (("STRAIGHT", "s"), ("LEFT", "lL"), ("RIGHT", "rR")):
            if not any(c in dirs for c in chars):
                return option
        return None

    return {"lane_at": lane_at, "on_highway": on_highway, "road_word": road_word, "t_missing": t_missing}


def stop_lines(world: World, waypoints: np.ndarray) -> list[int]:
    """Waypoint indices of the stop lines the route crosses (stop-controlled approaches)."""
    out = []
    for sign in net_geometry(world.files.net).stop_signs:
        d = np.hypot(waypoints[:, 0] - sign.xy[0], waypoints[:, 1] - sign.xy[1])
        k = int(np.argmin(d))
        if d[k] < 2.0:
            t = waypoints[min(k + 1, len(waypoints) - 1)] - waypoints[max(k - 1, 0)]
            if math.cos(math.atan2(t[1], t[0]) - sign.heading_rad) > 0.8:  # same direction as the route
                out.append(k)
    return sorted(set(out))


@dataclass(frozen=True)
class RouteFrame:
    """The scored stretch of a started World's route and what agents get told about it."""

    waypoints: np.ndarray  # (N, 2) from the route's start to its end, 1 m apart, world frame
    waypoint_s_m: np.ndarray  # (N,) their positions along the planned centreline
    stop_lines: list[int]  # waypoint indices of stop lines
    plan: RoutePlan  # the route as privileged agents are told it


def route_frame(world: World, route: Route) -> RouteFrame:
    path = world.route_path
    keep = (path.s_m >= route.start_s_m) & (path.s_m <= route.end_s_m)
    waypoints, wp_s = path.xy[keep], path.s_m[keep]
    lines = stop_lines(world, waypoints)
    spans = tuple((s.start_s_m, s.end_s_m) for s in world.plan.steps if s.kind == "junction")
    changes = tuple((s.start_s_m, s.end_s_m) for s in world.plan.steps if s.kind == "change")
    plan = RoutePlan(route.id, route.length_m, path, route.start_s_m, route.end_s_m, spans,
                     tuple(float(wp_s[k]) for k in lines), changes, passing_spans(world.files.net, world.plan))
    return RouteFrame(waypoints, wp_s, lines, plan)


@dataclass
class Course:
    """A started route's fixed parts: what the loop reads each step."""

    route: Route
    framed: RouteFrame
    instructor: Instructor
    log: EpisodeLog  # empty steps; the loop appends to it
    max_steps: int  # the route's timeout in steps


def start_course(world: World, route: Route, rep: int, seed: int, instructions: InstructionConfig) -> Course:
    """After ``world.start()``: the scored waypoints, the instruction timeline and the empty episode log."""
    framed = route_frame(world, route)
    nodes = sorted({s.node_id for s in world.plan.steps if s.kind == "junction"})
    instructor = Instructor(route, instructions, seed, instruction_context(world))
    timeline = [{"id": t.id, "family": t.family, "start_s_m": t.start_s_m, "end_s_m": t.end_s_m,
                 "misleading": t.misleading, **({"reminder": True} if t.reminder else {})}
                for t in instructor.timeline]
    log = EpisodeLog(route.id, route.town, route.tier, rep, seed, DT_S,
                     [tuple(w) for w in framed.waypoints.tolist()], list(route.edges), nodes, framed.stop_lines,
                     timeline=timeline, waypoint_s_m=[float(v) for v in framed.waypoint_s_m])
    return Course(route, framed, instructor, log, int(math.ceil(timeout_s(route.length_m) / DT_S)))


def scenario_course(world: World, instructions: InstructionConfig = InstructionConfig(),
                    end_margin_m: float = 3.0, route_timeout: bool = False) -> Course:
    """The course of a started World's own ego route (a scenario file's): from where the ego stands to
    ``end_margin_m`` short of the route's end, scored and instructed as a benchmark route; its timeout
    is the scenario's ``duration_s`` (``route_timeout``: a benchmark route's, by its length, where
    that is longer: ``langauto run --scenario`` drives the route to its end)."""
    sc = world.scenario
    route = scenario_route(sc.name, sc.map_ref, sc.weather, world.route, world.ego_start_s_m,
                           max(world.ego_start_s_m + 1.0, world.route_path.length_m - end_margin_m))
    course = start_course(world, route, 0, sc.seed, instructions)
    steps = int(round(sc.duration_s / DT_S))
    return dataclasses.replace(course, max_steps=max(steps, course.max_steps) if route_timeout else steps)


def observation(access: str, step: int, st: WorldState, shown: Shown, frame) -> Observation:
    """What an agent of ``access`` level is told this step: exactly that level's fields."""
    cameras = lidar = labels = None
    if frame is not None:
        cameras = {name: cam.rgb for name, cam in frame.cameras.items()}
        lidar = frame.lidar
        if access != "sensors":  # (a sensors frame may be rendered without labels)
            lb = frame.labels
            labels = GroundTruth(lb.detection, lb.light_state, lb.stop_sign, lb.junction, lb.bev,
                                 {n: c.depth_m for n, c in frame.cameras.items() if c.depth_m is not None},
                                 {n: c.semantic for n, c in frame.cameras.items() if c.semantic is not None},
                                 frame.lidar_semantic)
    return Observation(step, st.time_s, st.ego.speed_mps, shown.text, shown.notice, cameras, lidar, labels, shown.id,
                       st).for_level(access)


def checked_control(sent) -> Control:
    """The harness's Control from what the driver sent; AgentFailure('invalid_control') if it cannot be one."""
    try:
        control, _clamped = check_control(*sent)
    except InvalidControl as exc:
        raise AgentFailure("invalid_control", str(exc)) from None
    return control


def step_record(st: WorldState, shown: Shown, sent, control: Control, waypoints: np.ndarray, passed: int,
                notes: dict | None = None, earlier_events=()) -> StepRecord:
    """The episode log's line for a step: ``st`` the state after it, ``passed`` the progress there;
    ``earlier_events`` fired before the step (the start state's, in the first line: a blocked lane stands
    from the start)."""
    xy = np.array([st.ego.x_m, st.ego.y_m])
    return StepRecord(
        st.step, st.ego.x_m, st.ego.y_m, st.ego.speed_mps, st.ego.edge_id, st.ego.on_road,
        tuple({"kind": c.other_kind, "id": c.other_id, **_collision_facts(c, st)} for c in st.collisions),
        tuple(lp.tls_id for lp in st.red_lights_crossed), shown.id, shown.misleading_index,
        _lateral(waypoints, passed, xy), st.ego.yaw_rad, tuple(sent), (control.steer, control.throttle, control.brake),
        shown.text, shown.notice, shown.nav_index, st.time_s, dict(notes or {}), shown.notice_id,
        tuple({"kind": ev.kind, "actor": ev.actor_id} for ev in (*earlier_events, *st.events)))


def route_end(waypoints: np.ndarray, passed: int, rec: StepRecord, slow_steps: int) -> str:
    """Why the route ends after this step ('' if it goes on): completed, route_deviation, agent_blocked."""
    xy = np.array([rec.x_m, rec.y_m])
    if completion_pct(waypoints, passed) > COMPLETE_RC and math.hypot(*(xy - waypoints[-1])) < COMPLETE_END_M:
        return "completed"
    if deviated(waypoints, passed, xy):
        return "route_deviation"
    if slow_steps * DT_S > BLOCKED_S:
        return "agent_blocked"
    return ""


@dataclass(frozen=True)
class Tick:
    """One step as the hooks see it."""

    step: int
    state: WorldState  # before the step: what the driver saw
    shown: Shown  # the instruction and notice shown
    frame: object  # the SensorFrame rendered for it (None when sensors are closed)
    sent: tuple[float, float, float]  # the driver's answer
    control: Control  # what the World applied (checked, clamped)
    after: WorldState  # the state the step led to
    passed: int  # waypoints passed after it
    record: StepRecord  # the episode log's line
    end: str  # why the route ends after it ('' goes on; 'timeout' at the course's last step)
    driver_waypoints: np.ndarray | None = None  # (K, 2) ego frame: what the driver planned, if it says
    label: tuple[float, float, float] | None = None  # the labeller's answer for the same state


class Rollout:
    """The loop over a started World and its course; ``hooks`` are called with each step's Tick.

    ``ends(waypoints, passed, record, slow_steps) -> str`` is the route-end rule (the benchmark's by
    default); ``max_steps`` defaults to the course's timeout; ``sensors`` (a ``Sensors``) renders a
    frame before each step, for the driver, the hooks or both: with ``labels`` (depth, semantic images,
    birdview, the label grids) or, without, only the RGB and LiDAR a ``sensors`` agent reads.
    """

    def __init__(self, world: World, state: WorldState, course: Course, *, sensors=None, hooks=(),
                 ends=route_end, max_steps: int | None = None, labels: bool = True):
        self.world, self.state, self.course = world, state, course
        self.sensors, self.hooks, self.ends, self.labels = sensors, list(hooks), ends, labels
        self.max_steps = course.max_steps if max_steps is None else max_steps
        self.step_index, self.passed, self.slow = 0, 0, 0
        self.shown: Shown | None = None
        self.frame = None
        self.timings = dict.fromkeys(PARTS, 0.0)

    @property
    def log(self) -> EpisodeLog:
        return self.course.log

    def observe(self, access: str, with_frame: bool = True) -> Observation:
        """The first half of a step: the instruction shown and the frame rendered; the observation of ``access``."""
        t0 = time.perf_counter()
        wp_s = self.course.framed.waypoint_s_m
        self.shown = self.course.instructor.step(self.step_index, float(wp_s[min(self.passed, len(wp_s) - 1)]),
                                                 self.state)
        t1 = time.perf_counter()
        self.frame = (self.sensors.render(self.state, self.world.signal_states(), self.labels)
                      if self.sensors is not None else None)
        self.timings["instruction"] += t1 - t0
        self.timings["render"] += time.perf_counter() - t1
        return self.observation(access, with_frame)

    def observation(self, access: str, with_frame: bool = True) -> Observation:
        """The observation of ``access`` for the step observed last (another level of the same state)."""
        return observation(access, self.step_index, self.state, self.shown, self.frame if with_frame else None)

    def advance(self, sent, driver_waypoints=None, label=None, notes: dict | None = None) -> Tick:
        """The second half: the driver's answer ``sent`` applied, the World stepped, logged (with the
        driver's ``notes`` of the step), hooks called.
        Raises AgentFailure('invalid_control') for an answer that is not a control (nothing is stepped)."""
        control = checked_control(sent)
        t0 = time.perf_counter()
        before, self.state = self.state, self.world.step(control)
        t1 = time.perf_counter()
        wp = self.course.framed.waypoints
        self.passed = passed_waypoints(wp, np.array([self.state.ego.x_m, self.state.ego.y_m]), self.passed)
        rec = step_record(self.state, self.shown, sent, control, wp, self.passed, notes,
                          before.events if self.step_index == 0 else ())
        self.log.steps.append(rec)
        self.slow = self.slow + 1 if self.state.ego.speed_mps < 0.1 else 0
        end = self.ends(wp, self.passed, rec, self.slow)
        if not end and len(self.log.steps) >= self.max_steps:
            end = "timeout"
        tick = Tick(self.step_index, before, self.shown, self.frame, tuple(sent), control, self.state, self.passed,
                    rec, end, driver_waypoints, label)
        for hook in self.hooks:
            hook(tick)
        if end:
            self.log.termination = end
        self.step_index += 1
        self.timings["world"] += t1 - t0
        self.timings["log"] += time.perf_counter() - t1
        return tick

    def run(self, driver, info: RouteInfo, labeller=None, labeller_info: RouteInfo | None = None) -> str:
        """Drive until the route ends: reset, then observe / act / advance each step. A failure of the driver
        (AgentFailure) or of anything else ends the route there, recorded in the log as its termination;
        returns the failure's traceback ('' if none). The log keeps every step driven."""
        trace = ""
        try:
            driver.reset(info)
            if labeller is not None:
                labeller.reset(labeller_info)
            while not self.log.termination:
                obs = self.observe(driver.access, driver.needs_sensors)
                t0 = time.perf_counter()
                sent = driver.act(obs)
                t1 = time.perf_counter()
                label = labeller.act(self.observation("privileged", False)) if labeller is not None else None
                self.timings["agent"] += t1 - t0
                self.timings["labeller"] += time.perf_counter() - t1
                self.advance(sent, getattr(driver, "last_waypoints", None), label, getattr(driver, "last_notes", None))
        except AgentFailure as exc:  # the agent failed: the route ends here, keeping what it did
            self.log.termination, self.log.crash = exc.kind, exc.detail.splitlines()[0][:300] if exc.detail else ""
            trace = "\n".join(exc.detail.splitlines()[1:])[-2000:]
        except Exception as exc:  # the simulator or the harness failed: the same, as a crash
            self.log.termination, self.log.crash = "crash", f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
            trace = traceback.format_exc()[-2000:]
        finally:
            for hook in self.hooks:
                close = getattr(hook, "close", None)
                if close is not None:
                    close()
        return trace


def _collision_facts(c, st: WorldState) -> dict:
    """A collision as logged: the World's own fields (JSON-able) and the ego's pose at that step."""
    facts = {k: v for k, v in dataclasses.asdict(c).items() if k not in ("other_id", "other_kind")}
    e = st.ego
    facts["ego"] = {"x_m": e.x_m, "y_m": e.y_m, "yaw_rad": e.yaw_rad, "speed_mps": e.speed_mps, "edge_id": e.edge_id}
    return facts


def _lateral(waypoints: np.ndarray, passed: int, xy: np.ndarray) -> float:
    lo, hi = max(passed - 3, 0), min(passed + 8, len(waypoints))
    seg = waypoints[lo:hi]
    k = int(np.argmin(np.hypot(seg[:, 0] - xy[0], seg[:, 1] - xy[1])))
    a = seg[max(k - 1, 0)]
    b = seg[min(k + 1, len(seg) - 1)]
    t = b - a
    norm = float(np.hypot(*t)) or 1.0
    d = xy - seg[k]
    return float((t[0] * d[1] - t[1] * d[0]) / norm)
