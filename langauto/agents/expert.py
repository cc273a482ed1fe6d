"""The privileged expert (and the controllers it shares with the baseline).

The expert reads the route plan and the world state (access level ``privileged``); its
controllers are plain numpy (pure pursuit and a speed loop), separate from its planning.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from langauto.agents.base import Agent, Observation, RouteInfo
from langauto.control import pure_pursuit, speed_control
from sumo_scenarios.ego import Control, EgoParams
from sumo_scenarios.sensors.labels import to_ego
from towns.routing import Centreline


def _reaches(o, seg: np.ndarray, reach_m: float, horizon_s: float, step_s: float, along: tuple[float, ...]) -> bool:
    """Whether actor ``o``, driving straight on at its speed, comes within ``reach_m`` of the path points
    ``seg`` (K, 2) within ``horizon_s`` (checked every ``step_s``), at any of the points ``along`` its
    length (fractions: -0.5 its rear, 0 its centre, 0.5 its front)."""
    vx, vy = o.speed_mps * math.cos(o.yaw_rad), o.speed_mps * math.sin(o.yaw_rad)
    for t in np.arange(0.0, horizon_s + 0.01, step_s):
        for f in along:
            px = o.x_m + vx * t + f * o.length_m * math.cos(o.yaw_rad)
            py = o.y_m + vy * t + f * o.length_m * math.sin(o.yaw_rad)
            if np.min(np.hypot(seg[:, 0] - px, seg[:, 1] - py)) < reach_m:
                return True
    return False


# the path the expert steers along is its centreline averaged over +-this many points (1 m apart), and over more
# where the path turns tighter than the car can: a wider window everywhere would cut the inside of right turns
# onto the kerb and move the car inside a roundabout's ring, into the next lane
SMOOTH_HALF_WINDOW = 2
SMOOTH_HALF_WINDOW_TIGHT = 4


def _tighter_than(path_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """(K,) bool: points within 4 m of where the path (points 1 m apart) turns by more than 4 m / ``radius_m``
    over 4 m (a kink the car cannot follow)."""
    if len(path_xy) < 6:
        return np.zeros(len(path_xy), bool)
    head = np.unwrap(np.arctan2(np.diff(path_xy[:, 1]), np.diff(path_xy[:, 0])))  # (K-1,)
    turn = np.abs(head[4:] - head[:-4])  # (K-5,) over 4 m
    hot = np.zeros(len(path_xy), bool)
    hot[2:2 + len(turn)] = turn > 4.0 / radius_m
    return np.convolve(hot, np.ones(9), mode="same") > 0  # +-4 m around


def _smoothed(path_xy: np.ndarray, half_window: int = SMOOTH_HALF_WINDOW) -> np.ndarray:
    """The path (K, 2), points 1 m apart, averaged over +-``half_window`` points (the ends held): a
    junction's centreline is a few chords whose kinks (65 deg at one point on Town04's north terminal)
    the car cannot follow within its 4.1 m turning circle; followed raw, it overshoots them onto the kerb."""
    if half_window <= 0 or len(path_xy) < 2 * half_window + 1:
        return path_xy
    padded = np.concatenate([np.repeat(path_xy[:1], half_window, 0), path_xy, np.repeat(path_xy[-1:], half_window, 0)])
    kernel = np.ones(2 * half_window + 1) / (2 * half_window + 1)
    return np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in (0, 1)], axis=1)  # (K, 2)


WALKER_NEAR_M = 1.0  # a walker this close to the ego's corridor ahead is passed at WALKER_PASS_MPS
WALKER_PASS_MPS = 2.0
CURVE_ARC_M = 4.0  # the expert's curvature estimate: heading change over this much path
# the bend speed holds until the box is out of the bend: looking only ahead of the centre, the limit rose
# mid-turn (3.1 -> 6 m/s in Town02's tight corners), the car sped up with its heading 30 deg behind the path
# and its front swung into the oncoming lane at the exit
CURVE_BEHIND_M = 6.0  # about the car's length past it
LEVEL_M = 3.0  # actors whose road is this much above or below ours are on another level
# the car runs wide of pure pursuit's arc in bends (the steering's 3 rad/s, the slip of the box-centre model):
# its aim point moves into the bend by this x lookahead^2 x curvature / 2 (measured on five long routes:
# 0.7 halves the 99th-percentile lateral error's excess; 1.2 overshoots)
LEAD_GAIN = 0.7


# a vehicle standing this long in the lane ahead, away from any junction, where a lane of the same direction runs
# beside ours, is passed in that lane: out over PASS_RAMP_M, PASS_CLEAR_M past it, back over PASS_RAMP_M
PASS_AFTER_S = 5.0  # (a braking leader of a scenario stands 3 s before it drives on)
PASS_RAMP_M = 15.0
PASS_CLEAR_M = 6.0
PASS_LOOK_M = 30.0  # blockers this far ahead are considered
PASS_JUNCTION_M = 15.0  # a vehicle standing this close before a junction is queueing, not blocking


def _ramp(s: np.ndarray, a: float, b: float, c: float, d: float) -> np.ndarray:
    """0 before ``a``, rising (cosine) to 1 at ``b``, 1 to ``c``, falling to 0 at ``d``."""
    up = 0.5 - 0.5 * np.cos(np.pi * np.clip((s - a) / max(b - a, 1e-6), 0.0, 1.0))
    down = 0.5 + 0.5 * np.cos(np.pi * np.clip((s - c) / max(d - c, 1e-6), 0.0, 1.0))
    return np.where(s < c, up, down)


def _shifted(xy: np.ndarray, s_m: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Points (K, 2) moved by ``offset`` (K,) metres along the path's left normal."""
    d = np.gradient(xy, axis=0)  # (K, 2)
    n = np.stack([-d[:, 1], d[:, 0]], 1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return xy + n * offset[:, None]


@dataclass(frozen=True)
class ExpertPlan:
    """What the expert meant to do at a step: its target speed and why (route metres along its centreline)."""

    s_m: float  # where it was along the centreline
    speed_mps: float  # its speed then
    target_mps: float  # the speed it asked its controller for
    free_mps: float  # the limit before any stop: cruise, turns, bends, walkers near the corridor
    stop_ahead_m: float  # the nearest point it planned to stop short of (a light, a stop line, a leader, ...); inf


PLAN_ACCEL_MPS2 = 1.5  # how fast a plan speeds up (about the speed loop's pull at cruise)
PLAN_BRAKE_MPS2 = 4.0  # how fast a plan slows down where its limit drops


def plan_positions(plan: ExpertPlan, centreline: Centreline, decel_mps2: float, steps: int = 50,
                   dt_s: float = 0.1, free_at=None) -> np.ndarray:
    """(steps, 2) world xy: where the expert's plan puts the car 0.1 s ... ``steps`` x 0.1 s later, along
    its centreline. The speed moves toward the plan's limit (at most PLAN_ACCEL_MPS2 up, PLAN_BRAKE_MPS2
    down), the limit being the free speed where the car then is (``free_at(s_m)``; the plan's own
    ``free_mps`` everywhere without it), capped to stop short of ``stop_ahead_m`` at ``decel_mps2``:
    where the expert stops (a red light, a stop line, a walker, a leader) the positions collapse onto the
    car; they never pass the stop point."""
    stop_s = plan.s_m + plan.stop_ahead_m
    v, s, out = plan.speed_mps, plan.s_m, []
    for _ in range(steps):
        free = plan.free_mps if free_at is None else free_at(s)
        cap = min(free, math.sqrt(2.0 * decel_mps2 * max(stop_s - s, 0.0)))
        v = min(v + PLAN_ACCEL_MPS2 * dt_s, cap) if cap >= v else max(v - PLAN_BRAKE_MPS2 * dt_s, cap)
        s = min(s + v * dt_s, stop_s)
        out.append(centreline.pose_at(s)[:2])
    return np.asarray(out)


@dataclass
class Progress:
    """How far along a centreline the ego is (m): the nearest point from 3 m behind to 25 m ahead of the
    last answer, never going back."""

    centreline: Centreline
    s_m: float

    def update(self, x: float, y: float) -> float:
        path_s, path_xy = self.centreline.s_m, self.centreline.xy
        window = np.flatnonzero((path_s >= self.s_m - 3.0) & (path_s <= self.s_m + 25.0))
        if len(window) == 0:
            return self.s_m
        d = np.hypot(path_xy[window, 0] - x, path_xy[window, 1] - y)
        self.s_m = max(self.s_m, float(path_s[window[int(np.argmin(d))]]))
        return self.s_m


@dataclass
class ExpertAgent(Agent):
    """Privileged autopilot: follows the route, keeps its lane (changes where the plan does), stops for
    red and yellow lights and at stop lines, yields to whatever will be in its path, keeps its distance;
    cruise 6.5 m/s, 4.0 m/s through junctions and turns (LMDrive's expert speeds)."""

    name = "expert"
    access = "privileged"
    cruise_mps: float = 6.5
    turn_mps: float = 4.0
    decel_mps2: float = 2.5  # comfortable braking used to plan stops
    params: EgoParams = field(default_factory=EgoParams)

    def reset(self, info: RouteInfo) -> None:
        self.info = info.plan
        self.progress = Progress(self.info.centreline, self.info.start_s_m)
        # what it steers along (its progress is on the path itself): the path smoothed, more where it is too tight
        tight = _tighter_than(self.info.centreline.xy, self.params.wheelbase_m / math.tan(self.params.max_steer_rad))
        self.steer_xy = np.where(tight[:, None], _smoothed(self.info.centreline.xy, SMOOTH_HALF_WINDOW_TIGHT),
                                 _smoothed(self.info.centreline.xy, SMOOTH_HALF_WINDOW))
        self.base_steer_xy = self.steer_xy
        self.path = self.info.centreline  # what it drives along: the centreline, or a pass in the next lane
        self.passing: tuple[str, float] | None = None  # (the vehicle being passed, where the pass ends, route m)
        self.standing_s: dict[str, float] = {}  # vehicle id -> seconds seen standing
        self.stopped_at: dict[float, int] = {}  # stop line -> steps spent stopped there
        self.done_stops: set[float] = set()
        self.waited_s: dict[float, float] = {}  # junction start -> seconds spent waiting at its entry

    def act(self, obs: Observation) -> Control:
        st = obs.state
        e = st.ego
        # actors above the tunnel or below the bridge it is on are on another level (off the network the ego's
        # height is not known: its z_m is 0, and every actor counts)
        if e.edge_id and any(abs(a.z_m - e.z_m) > LEVEL_M for a in st.actors):
            st = dataclasses.replace(st, actors=tuple(a for a in st.actors if abs(a.z_m - e.z_m) <= LEVEL_M))
        s = self.progress.update(e.x_m, e.y_m)
        path_s = self.info.centreline.s_m
        self._stop_ahead_m = math.inf  # _stop_for keeps the nearest stop of this step
        target = self.cruise_mps
        if any(a - 12.0 <= s <= b + 2.0 for a, b in self.info.junction_spans_m):
            target = min(target, self.turn_mps)
        bend = self._curve_limit(s)
        target = min(target, bend)
        free = target  # the limit before any stop: cruise, turns, bends (what _free_at computes)
        # in bends it looks less far ahead and aims a little into the bend, so the box stays in its lane (a
        # 5 m lookahead on pure pursuit alone left it 0.5-0.9 m off the centreline, into the oncoming lane)
        lookahead = max(2.5, 0.35 * e.speed_mps + 1.5) if bend < self.cruise_mps else max(3.5, 0.6 * e.speed_mps + 2.5)
        kappa = self._signed_curvature(s + lookahead)  # + left
        offset = max(-1.0, min(1.0, LEAD_GAIN * lookahead ** 2 * kappa / 2))  # into the bend
        steer = pure_pursuit(e, self.steer_xy, path_s, s, lookahead, self.params, offset)
        for light in st.lights[:1]:
            if light.state in ("red", "yellow") and light.distance_m > -1.0:
                if light.state == "red" or light.distance_m > e.speed_mps ** 2 / (2 * 4.0):
                    target = min(target, self._stop_for(light.distance_m - 1.5))
        for line in self.info.stop_lines_s_m:
            if line in self.done_stops or not -2.0 < line - s < 30.0:
                continue
            target = min(target, self._stop_for(line - s - 2.5))
            if e.speed_mps < 0.1 and line - s < 6.0:
                self.stopped_at[line] = self.stopped_at.get(line, 0) + 1
                if self.stopped_at[line] > 15:  # a full stop held for 1.5 s
                    self.done_stops.add(line)
        self._update_pass(st, s)
        changing = any(a <= s <= b for a, b in self.info.lane_change_spans_m) or self.passing is not None
        inside = self._in_junction(s)
        gap = self._gap(st, s, committed=inside or changing)
        if gap is not None:
            target = min(target, self._stop_for(gap - 4.0))
        if self._walker_near(st, s):  # SUMO's walkers do not look: pass them at a speed that can stop short
            target = min(target, WALKER_PASS_MPS)
            free = min(free, WALKER_PASS_MPS)
        for a, b in self.info.junction_spans_m:  # do not block the box: enter only when it can be crossed
            front = s + self.params.length_m / 2
            if not (0.0 < a - front < 10.0):
                continue
            waited = self.waited_s.get(a, 0.0)
            clear_s = (b - front + self.params.length_m + 2.0) / max(e.speed_mps, 2.5)  # time to be through
            horizon = clear_s + 1.5 if waited < 20.0 else 2.0  # patience: a long wait takes smaller gaps
            if not (self._walkers_clear(st, a - 3.0, b + 6.0, max(5.0, horizon) if waited < 20.0 else 2.0)
                    and self._crossing_clear(st, s, a, b, horizon, 0.5 if waited < 20.0 else 2.0)
                    and self._exit_clear(st, s, b)):
                target = min(target, self._stop_for(a - front - 1.5))  # short of the crossing at its mouth
                if e.speed_mps < 0.3:
                    self.waited_s[a] = waited + 0.1
            break
        for a, b in self.info.lane_change_spans_m:  # start a lane change only into a free lane: never stop
            if not (0.0 < a - s < 15.0):             # half-way across it, where neither lane's drivers see us
                continue
            waited = self.waited_s.get(a, 0.0)
            if not self._change_clear(st, a, b, 3.0 if waited < 20.0 else 1.5):
                target = min(target, self._stop_for(a - s - 1.0))
                if e.speed_mps < 0.3:
                    self.waited_s[a] = waited + 0.1
            break
        throttle, brake = speed_control(target, e.speed_mps, self.params)
        self.last_plan = ExpertPlan(s, e.speed_mps, target, free, self._stop_ahead_m)
        return Control(steer, throttle, brake)

    def planned_positions(self, steps: int = 50, dt_s: float = 0.1) -> np.ndarray:
        """(steps, 2) world xy of its last step's plan (``plan_positions``), with its own free speed along the
        path: cruise, the turn speed from 12 m before a junction to 2 m past it, the bend limits; a walker's
        limit of that step holds for its 12 m corridor."""
        plan = self.last_plan
        walker = plan.free_mps < self._free_at(plan.s_m)

        def free_at(s: float) -> float:
            own = self._free_at(s)
            return min(own, WALKER_PASS_MPS) if walker and s <= plan.s_m + 12.0 else own

        return plan_positions(plan, self.path, self.decel_mps2, steps, dt_s, free_at)

    def _free_at(self, s: float) -> float:
        """Its speed limit at ``s`` before any stop: cruise, turns, bends (as ``act`` computes them)."""
        turn = self.turn_mps if any(a - 12.0 <= s <= b + 2.0 for a, b in self.info.junction_spans_m) else math.inf
        return min(self.cruise_mps, turn, self._curve_limit(s))

    def _update_pass(self, st, s: float) -> None:
        """Start a pass of a vehicle standing in our lane ahead (``PASS_*``) where the lane beside is free, or
        end the one under way once the car is back in its lane."""
        for a in st.actors:
            if a.kind == "vehicle":
                self.standing_s[a.id] = self.standing_s.get(a.id, 0.0) + 0.1 if a.speed_mps < 0.1 else 0.0
        if self.passing is not None:
            if s > self.passing[1]:
                self.passing, self.path, self.steer_xy = None, self.info.centreline, self.base_steer_xy
            return
        if not self.info.passing_spans_m:
            return
        c = self.info.centreline
        ahead = np.flatnonzero((c.s_m > s + 3.0) & (c.s_m < s + PASS_LOOK_M))
        if len(ahead) == 0:
            return
        e = st.ego
        for a in sorted(st.actors, key=lambda o: math.hypot(o.x_m - e.x_m, o.y_m - e.y_m)):
            if a.kind != "vehicle" or self.standing_s.get(a.id, 0.0) < PASS_AFTER_S:
                continue
            d = np.hypot(c.xy[ahead, 0] - a.x_m, c.xy[ahead, 1] - a.y_m)
            k = int(np.argmin(d))
            if d[k] > e.width_m / 2 + a.width_m / 2:
                continue  # not in our lane
            at = float(c.s_m[ahead[k]])
            out0, out1 = max(s + 2.0, at - a.length_m / 2 - PASS_CLEAR_M - PASS_RAMP_M), at - a.length_m / 2 - PASS_CLEAR_M
            back0 = at + a.length_m / 2 + PASS_CLEAR_M
            back1 = back0 + PASS_RAMP_M
            span = next((p for p in self.info.passing_spans_m if p[0] <= out0 and back1 <= p[1]), None)
            near_junction = any(at - PASS_JUNCTION_M < j0 < back1 + 5.0 for j0, _j1 in self.info.junction_spans_m)
            if span is None or near_junction or at > self.info.end_s_m:
                return  # the nearest blocker cannot be passed: wait behind it
            offset = span[2] * _ramp(c.s_m, out0, out1, back0, back1)
            path_xy = _shifted(c.xy, c.s_m, offset)
            seg = path_xy[(c.s_m >= out0) & (c.s_m <= back1)]
            for o in st.actors:  # the lane beside must be free, now and for the next 5 s
                if o.id == a.id or o.kind == "pedestrian" or math.hypot(o.x_m - e.x_m, o.y_m - e.y_m) > 70.0:
                    continue
                if _reaches(o, seg, e.width_m / 2 + o.width_m / 2 + 0.5, 5.0, 0.5, (-0.5, 0.5)):
                    return
            self.path = Centreline(path_xy, c.s_m)
            self.steer_xy = _shifted(self.base_steer_xy, c.s_m, offset)
            self.passing = (a.id, back1)
            return

    def _change_clear(self, st, a: float, b: float, horizon_s: float) -> bool:
        """No vehicle is, or within ``horizon_s`` will be (straight-line prediction), on the target lane's
        part of a lane change [a, b]: its second half and 10 m on."""
        path_xy, path_s = self.info.centreline.xy, self.info.centreline.s_m
        seg = path_xy[(path_s >= (a + b) / 2) & (path_s <= b + 10.0)]
        if len(seg) == 0:
            return True
        e = st.ego
        for o in st.actors:
            if o.kind == "pedestrian" or math.hypot(o.x_m - e.x_m, o.y_m - e.y_m) > 60.0:
                continue
            if _reaches(o, seg, e.width_m / 2 + o.width_m / 2 + 0.5, horizon_s, 0.5, (-0.5, 0.5)):
                return False  # its rear or front
        return True

    def _stop_for(self, distance_m: float) -> float:
        """The speed from which we can still stop within ``distance_m`` at the comfortable deceleration (the
        nearest such stop of a step is its plan's ``stop_ahead_m``)."""
        self._stop_ahead_m = min(self._stop_ahead_m, max(distance_m, 0.0))
        return math.sqrt(2.0 * self.decel_mps2 * max(distance_m, 0.0))

    def _curve_limit(self, s: float) -> float:
        """The speed for 2.2 m/s^2 of lateral acceleration on the sharpest bend from ``CURVE_BEHIND_M``
        behind ``s`` to 18 m ahead.

        Curvature is the heading change over ``CURVE_ARC_M`` of path: a junction's centreline is a chain
        of chords whose single kinks (20-30 degrees at a 1 m step) are not a 2 m radius."""
        path_xy, path_s = self.info.centreline.xy, self.info.centreline.s_m
        ahead = (path_s > s - CURVE_BEHIND_M) & (path_s < s + 18.0 + CURVE_ARC_M)
        pts, ps = path_xy[ahead], path_s[ahead]
        if len(pts) < 4:
            return math.inf
        head = np.unwrap(np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0])))  # (K-1,) of each segment
        mid = (ps[1:] + ps[:-1]) / 2
        j = np.searchsorted(mid, mid + CURVE_ARC_M)  # the segment an arc further on
        ok = j < len(mid)
        if not ok.any():
            return math.inf
        k = float(np.max(np.abs(head[j[ok]] - head[ok]) / np.maximum(mid[j[ok]] - mid[ok], 0.5)))
        return math.sqrt(2.2 / k) if k > 1e-3 else math.inf

    def _signed_curvature(self, s: float) -> float:
        """The path's curvature (1/m, + left) around ``s``: heading change over ``CURVE_ARC_M``."""
        path_xy, path_s = self.info.centreline.xy, self.info.centreline.s_m
        a, b = s - CURVE_ARC_M / 2, s + CURVE_ARC_M / 2
        if a < path_s[0] or b > path_s[-1]:
            return 0.0

        def heading(u: float) -> float:
            dx = np.interp(u + 0.5, path_s, path_xy[:, 0]) - np.interp(u - 0.5, path_s, path_xy[:, 0])
            dy = np.interp(u + 0.5, path_s, path_xy[:, 1]) - np.interp(u - 0.5, path_s, path_xy[:, 1])
            return math.atan2(dy, dx)

        return math.remainder(heading(b) - heading(a), 2 * math.pi) / CURVE_ARC_M

    def _walkers_clear(self, st, s0: float, s1: float, horizon_s: float = 5.0) -> bool:
        """No pedestrian or cyclist on, or within ``horizon_s`` of walking onto, the path from s0 to s1."""
        path_xy, path_s = self.info.centreline.xy, self.info.centreline.s_m
        seg = path_xy[(path_s >= s0) & (path_s <= s1)]
        if len(seg) == 0:
            return True
        for a in st.actors:
            if a.kind == "vehicle":
                continue
            vx, vy = a.speed_mps * math.cos(a.yaw_rad), a.speed_mps * math.sin(a.yaw_rad)
            moving = a.speed_mps >= 0.2
            for t in np.arange(0.0, horizon_s + 0.01, 0.5) if moving else (0.0,):
                d = np.hypot(seg[:, 0] - (a.x_m + vx * t), seg[:, 1] - (a.y_m + vy * t))
                # someone waiting at the kerb waits for us: only a walker on our path stops us there
                if d.min() < st.ego.width_m / 2 + (0.8 if moving else 0.2):
                    return False
        return True

    def _walker_near(self, st, s: float) -> bool:
        """A pedestrian within ``WALKER_NEAR_M`` of the corridor (the ego's half width each side of the path)
        along the next 12 m."""
        path_xy, path_s = self.path.xy, self.path.s_m
        seg = path_xy[(path_s >= s) & (path_s <= s + 12.0)]
        if len(seg) == 0:
            return False
        for a in st.actors:
            if a.kind != "pedestrian" or math.hypot(a.x_m - st.ego.x_m, a.y_m - st.ego.y_m) > 20.0:
                continue
            if np.min(np.hypot(seg[:, 0] - a.x_m, seg[:, 1] - a.y_m)) < st.ego.width_m / 2 + WALKER_NEAR_M:
                return True
        return False

    def _in_junction(self, s: float) -> bool:
        """The ego's box is (partly) inside a junction of the route: committed, it clears the box."""
        half = self.params.length_m / 2
        return any(a < s + half and s - half < b for a, b in self.info.junction_spans_m)

    def _crossing_clear(self, st, s: float, a: float, b: float, horizon_s: float, moving_mps: float = 0.5) -> bool:
        """No vehicle moving at ``moving_mps`` or more will cross the route's stretch through the junction
        [a, b] within ``horizon_s`` (straight-line prediction); vehicles driving along the route (leaders,
        followers) do not count. After a long wait ``moving_mps`` rises: a car creeping up to its own stop
        line is waiting for us."""
        path_xy, path_s = self.info.centreline.xy, self.info.centreline.s_m
        keep = (path_s >= a - 1.0) & (path_s <= b + self.params.length_m / 2)
        seg = path_xy[keep]
        if len(seg) < 2:
            return True
        e = st.ego
        for o in st.actors:
            if o.kind == "pedestrian" or o.speed_mps < moving_mps or math.hypot(o.x_m - e.x_m, o.y_m - e.y_m) > 45.0:
                continue
            d0 = np.hypot(seg[:, 0] - o.x_m, seg[:, 1] - o.y_m)
            k0 = int(np.argmin(d0))
            tangent = seg[min(k0 + 1, len(seg) - 1)] - seg[max(k0 - 1, 0)]
            along_route = abs(math.remainder(o.yaw_rad - math.atan2(tangent[1], tangent[0]), 2 * math.pi)) < 0.5
            if d0[k0] < 1.5 and along_route:
                continue  # on the route with our heading: a leader or a follower (the gap handles those)
            if _reaches(o, seg, e.width_m / 2 + o.width_m / 2 + 0.6, horizon_s, 0.25, (-0.5, 0.0, 0.5)):
                return False  # its rear, centre or front
        return True

    def _exit_clear(self, st, s: float, b: float) -> bool:
        """Room for the whole ego past the junction's end ``b``: no slow actor on the route there."""
        path_xy, path_s = self.info.centreline.xy, self.info.centreline.s_m
        keep = (path_s > b - 2.0) & (path_s < b + self.params.length_m + 3.0)
        seg = path_xy[keep]
        if len(seg) == 0:
            return True
        for o in st.actors:
            if o.kind == "pedestrian" or o.speed_mps > 2.0:
                continue
            if np.min(np.hypot(seg[:, 0] - o.x_m, seg[:, 1] - o.y_m)) < st.ego.width_m / 2 + o.width_m / 2:
                return False
        return True

    def _gap(self, st, s: float, committed: bool = False) -> float | None:
        """Path distance to the nearest actor that is, or will soon be, in the ego's corridor.

        Actors behind the ego's centre are followers: stopping for them helps nobody. Once ``committed``
        (inside a junction, or half-way through a lane change) only actors in the corridor now count,
        walkers too: it clears the box (standing in it for walkers still to come, the expert was walked
        into on the crossings)."""
        path_xy, path_s = self.path.xy, self.path.s_m
        ahead = np.flatnonzero((path_s > s - 1.0) & (path_s < s + 35.0))
        if len(ahead) == 0:
            return None
        pts = path_xy[ahead]
        e = st.ego
        best = None
        for a in st.actors:
            if math.hypot(a.x_m - e.x_m, a.y_m - e.y_m) > 45.0:
                continue
            if a.kind == "pedestrian":  # a walker inside our footprint walked into us: it waits for us to go
                lon, lat = to_ego(e, a.x_m, a.y_m)
                if abs(lon) < e.length_m / 2 + 0.2 and abs(lat) < e.width_m / 2 + 0.2:
                    continue
            vx, vy = a.speed_mps * math.cos(a.yaw_rad), a.speed_mps * math.sin(a.yaw_rad)
            d0 = np.hypot(pts[:, 0] - a.x_m, pts[:, 1] - a.y_m)
            if path_s[ahead[int(np.argmin(d0))]] < s and d0.min() < 4.0:
                continue  # beside or behind the ego: a follower
            predict = a.speed_mps > 0.3 and not committed
            for t in (0.0, 0.7, 1.4, 2.1) if predict else (0.0,):
                px, py = a.x_m + vx * t, a.y_m + vy * t
                d = np.hypot(pts[:, 0] - px, pts[:, 1] - py)
                k = int(np.argmin(d))
                # a margin for what moves; standing actors only block when we would touch them
                margin = 0.4 if a.speed_mps > 0.3 or t > 0 else 0.15
                if d[k] > e.width_m / 2 + a.width_m / 2 + margin:
                    continue
                along = float(path_s[ahead[k]] - s)
                if t > 0 and along > max(e.speed_mps, 2.0) * (t + 1.5) + 6.0:
                    continue  # it will have passed long before we get there
                gap = along - e.length_m / 2 - a.length_m / 2
                best = gap if best is None else min(best, gap)
                break
        return best
