"""What the agent is told, and when: decided by the harness, never by the agent.

:func:`make_timeline` turns a route's manoeuvres into navigation instructions placed along the
route (metres), each possibly preceded by a misleading instruction that cannot or must not be
followed at that place. :class:`Instructor` plays the timeline during a run: it tracks the
ego's progress, shows misleading instructions for their window, and raises notices from the
scenario's events and from traffic-light changes. Everything is drawn from seeded streams.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import ClassVar

from langauto import language as L
from langauto.routes import Manoeuvre, Route
from sumo_scenarios.configs import from_known


@dataclass(frozen=True)
class InstructionConfig:
    distance_prob: float = 0.5  # LMDrive: a distance variant with probability 0.5 (never right after a turn)
    misleading_prob: float = 0.2  # at each instruction change
    misleading_steps: int = 20  # how long a misleading instruction is shown (2 s)
    light_form_prob: float = 0.7  # a turn at a signalised junction takes the "at the traffic light" form
    lead_m: float = 35.0  # a manoeuvre's instruction is given this far before it
    combine_gap_m: float = 25.0  # two manoeuvres this close are given as one two-step instruction
    follow_min_m: float = 60.0  # plain stretches at least this long get a "follow the road" instruction
    frequency: float = 1.0  # instructions per manoeuvre (ablation): below 1 a share of them get one at all; above 1
    #   each is given again as reminders (make_timeline), x2 twice
    max_frequency: ClassVar[float] = 4.0
    start_steps: int = 64  # "start driving" for the first 64 steps (unless a manoeuvre's instruction is due)
    notice_steps: int = 80  # how long a notice stays
    light_notice_m: float = 40.0  # light changes within this distance give a notice

    def __post_init__(self):
        for name in ("distance_prob", "misleading_prob", "light_form_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"InstructionConfig.{name} must lie in [0, 1]")
        if not 0.0 <= self.frequency <= self.max_frequency:
            raise ValueError(f"InstructionConfig.frequency must lie in [0, {self.max_frequency:g}]")

    @classmethod
    def from_dict(cls, d: dict) -> "InstructionConfig":
        return from_known(cls, d, "instruction")


PRESETS = {"langauto": InstructionConfig(), "no_mislead": InstructionConfig(misleading_prob=0.0)}
FOLLOW_ROAD = ("Follow-02", "Follow-02d")  # "follow the road": asks for no manoeuvre


@dataclass(frozen=True)
class TimedInstruction:
    id: int  # LMDrive instruction id (0-64)
    family: str
    text: str
    start_s_m: float  # given when the ego passes this route position
    end_s_m: float  # the manoeuvre it asks for is done here
    misleading: bool = False
    reason: str = ""  # for misleading ones: why it cannot be followed here
    reminder: bool = False  # the same manoeuvre asked for again (frequency above 1)


def _distance(rng: random.Random, room_m: float) -> int | None:
    """LMDrive's rule for how far ahead a distance instruction is given: min(8 + 12u, max(room - 5, 2)) m,
    used only when at least 8 m. The instruction is then placed exactly that far before its manoeuvre,
    so the number it says is the true distance."""
    x = min(8.0 + 12.0 * rng.random(), max(room_m - 5.0, 2.0))
    return int(round(x)) if x >= 8.0 else None


def _nav(m: Manoeuvre, nxt: Manoeuvre | None, dist: int | None, rng: random.Random, cfg: InstructionConfig
         ) -> tuple[int, str, str]:
    suffix = "d" if dist is not None else ""
    slots = {"x": dist} if dist is not None else {}
    if m.option in ("CHANGELANELEFT", "CHANGELANERIGHT"):
        fam = "Follow-01" + suffix
        return (*L.phrase(fam, rng, dir="left" if m.option.endswith("LEFT") else "right", **slots), fam)
    if m.junction == "roundabout":
        return (*L.phrase("Turn-05", rng, n=L.ORDINAL.get(m.exit_number, str(m.exit_number)), k=m.exit_number),
                "Turn-05")
    if m.junction in ("highway_entry", "highway_exit"):
        fam = "Follow-04" + suffix
        return (*L.phrase(fam, rng, hw="enter" if m.junction == "highway_entry" else "leave", **slots), fam)
    if nxt is not None and nxt.is_turn and nxt.start_s_m - m.end_s_m < cfg.combine_gap_m and m.is_turn:
        return (*L.phrase("Turn-06", rng, act=L.ACT[m.option], act2=L.ACT[nxt.option], option=m.option,
                          option2=nxt.option), "Turn-06")
    if m.junction == "traffic_light" and rng.random() < cfg.light_form_prob:
        fam = "Turn-03"
    elif m.junction == "t_junction":
        fam = "Turn-04"
    else:
        fam = "Turn-02"
    fam += suffix
    return (*L.phrase(fam, rng, act=L.ACT[m.option], option=m.option, **slots), fam)


def _misleading(route: Route, at_s: float, rng: random.Random, context: dict) -> tuple[int, str, str, str] | None:
    """An instruction that cannot or must not be followed at route position ``at_s``."""
    options = []
    lane = context.get("lane_at", lambda s: (0, 1, 1))(at_s)  # (index among driving lanes, count, opposite)
    idx, count, _ = lane
    if idx == count - 1:
        options.append(("Follow-01", {"dir": "left"}, "no lane to the left (oncoming traffic or kerb)"))
    if idx == 0:
        options.append(("Follow-01", {"dir": "right"}, "no lane to the right (kerb)"))
    next_turn = min((m.start_s_m for m in route.manoeuvres if m.is_turn and m.start_s_m >= at_s), default=math.inf)
    if next_turn - at_s > 60.0:
        side = rng.choice(["left", "right"])
        options.append(("Turn-01", {"dir": side}, "no junction within 60 m"))
    if not any(m.junction == "roundabout" and abs(m.start_s_m - at_s) < 100 for m in route.manoeuvres):
        options.append(("Turn-05", {"n": "second", "k": 2}, "no roundabout here"))
    if not context.get("on_highway", lambda s: False)(at_s):
        options.append(("Follow-04", {"hw": "leave"}, "not on a highway"))
    missing = context.get("t_missing", lambda s: None)(at_s)
    if missing:
        options.append(("Turn-04", {"act": L.ACT[missing], "option": missing}, "the T-junction has no such leg"))
    if not options:
        return None
    fam, slots, reason = rng.choice(options)
    iid, text = L.phrase(fam, rng, **slots)
    return iid, text, fam, reason


def make_timeline(route: Route, cfg: InstructionConfig, seed: int, context: dict | None = None
                  ) -> tuple[tuple[TimedInstruction, ...], dict[int, TimedInstruction]]:
    """Navigation instructions along the route and, per instruction index, a misleading one shown
    just before it (when drawn). ``context`` answers questions about the network at a route
    position: ``lane_at(s)``, ``on_highway(s)``, ``t_missing(s)`` (see runner).

    ``cfg.frequency`` above 1 gives each instruction again as reminders (``frequency - 1`` of them, the
    fraction drawn), evenly between where it is given and its manoeuvre (a "follow the road" along its
    stretch; one given as its manoeuvre begins, along the manoeuvre), each a fresh paraphrase, with the true distance where LMDrive's distance form fits
    (8 m or more); misleading instructions are drawn at the first of each, so their number stays."""
    rng = random.Random(f"{seed}:{route.id}:instructions")
    context = context or {}
    nav: list[TimedInstruction] = []
    mans = [m for m in route.manoeuvres if m.end_s_m > route.start_s_m]
    s = route.start_s_m
    last_turn_end = -math.inf
    asked = []  # (its instruction, manoeuvre or None for a stretch, next manoeuvre, given at, manoeuvre's start)
    i = 0
    while i < len(mans):
        m = mans[i]
        nxt = next((n for n in mans[i + 1:] if n.option != "LANEFOLLOW"), None)  # the next real manoeuvre
        after_turn = max(s, m.start_s_m - cfg.lead_m) - last_turn_end < 15.0  # just out of a turn
        if m.option == "LANEFOLLOW":
            begin = max(s, m.start_s_m)
            length = m.end_s_m - cfg.lead_m - begin  # up to where the next manoeuvre is announced
            if length >= cfg.follow_min_m and rng.random() < cfg.frequency:
                dist = int(round(length / 10.0) * 10) if rng.random() < cfg.distance_prob and not after_turn else None
                fam = "Follow-02d" if dist else "Follow-02"
                iid, text = L.phrase(fam, rng, road=context.get("road_word", lambda s: "road")(begin),
                                     **({"x": dist} if dist else {}))
                nav.append(TimedInstruction(iid, fam, text, begin, begin + length))
                asked.append((nav[-1], None, None, begin, begin + length))
            i += 1
            continue
        at = max(s, m.start_s_m - cfg.lead_m, route.start_s_m)
        if rng.random() < cfg.frequency:
            m0 = m
            dist = _distance(rng, m.start_s_m - at) if not after_turn and rng.random() < cfg.distance_prob else None
            if dist is not None:
                at = m.start_s_m - dist  # said exactly this far before the manoeuvre
            iid, text, fam = _nav(m, nxt, dist, rng, cfg)
            if fam == "Turn-06":  # one instruction for both turns: skip past the second
                m = nxt
                i = mans.index(nxt)
            nav.append(TimedInstruction(iid, fam, text, at, m.end_s_m))
            asked.append((nav[-1], m0, nxt, at, m0.start_s_m))
        if m.is_turn:
            last_turn_end = m.end_s_m
        s = m.end_s_m
        i += 1
    nav += _reminders(asked, cfg, random.Random(f"{seed}:{route.id}:reminders"), context)
    nav.sort(key=lambda t: t.start_s_m)
    misleading: dict[int, TimedInstruction] = {}
    for k, inst in enumerate(nav):
        if inst.reminder:
            continue
        if rng.random() < cfg.misleading_prob:
            got = _misleading(route, inst.start_s_m, rng, context)
            if got is not None:
                iid, text, fam, reason = got
                misleading[k] = TimedInstruction(iid, fam, text, inst.start_s_m, inst.start_s_m, True, reason)
    return tuple(nav), misleading


def _reminders(asked: list, cfg: InstructionConfig, rng: random.Random,
               context: dict) -> list[TimedInstruction]:
    """The reminders of ``cfg.frequency`` above 1 for the instructions ``asked`` (make_timeline's: each with
    what it asks for and where)."""
    if cfg.frequency <= 1.0:
        return []
    out = []
    for first, m, nxt, at, until in asked:
        extra = int(cfg.frequency) - 1 + (rng.random() < cfg.frequency - int(cfg.frequency))
        along = until - at < 5.0  # given as its manoeuvre begins (or in it, as a route begins): spread along it
        if along:
            until = first.end_s_m
        for j in range(1, extra + 1):
            pos = at + (until - at) * j / (extra + 1)
            if m is None:  # a "follow the road" stretch
                iid, text = L.phrase("Follow-02", rng, road=context.get("road_word", lambda s: "road")(pos))
                out.append(TimedInstruction(iid, "Follow-02", text, pos, first.end_s_m, reminder=True))
                continue
            dist = int(round(until - pos)) if until - pos >= 8.0 and not along else None
            iid, text, fam = _nav(m, nxt, dist, rng, cfg)
            out.append(TimedInstruction(iid, fam, text, pos, first.end_s_m, reminder=True))
    return out


@dataclass(frozen=True)
class Shown:
    """What the agent is told at one step."""

    text: str
    id: int
    misleading: bool
    notice: str = ""
    notice_id: int = -1
    nav_index: int = -1  # index of the navigation instruction in force (-1: the start)
    misleading_index: int = -1  # which misleading window is open (its nav index), -1 when none


class Instructor:
    """Plays a route's timeline during a run (the harness's side of the conversation)."""

    def __init__(self, route: Route, cfg: InstructionConfig, seed: int, context: dict | None = None):
        self.cfg = cfg
        self.timeline, self.misleading = make_timeline(route, cfg, seed, context)
        self.rng = random.Random(f"{seed}:{route.id}:notices")
        self.start_id, self.start_text = L.other("start", random.Random(f"{seed}:{route.id}:start"))
        self._nav = -1
        self._mislead_until = -1
        self._mislead_index = -1
        self._notice = ("", -1, -1)  # text, id, until step
        self._light = None  # (tls id, state) of the nearest light last step

    def step(self, step: int, progress_s_m: float, state) -> Shown:
        """What to show at ``step`` with the ego at ``progress_s_m`` along the route (``state``: WorldState)."""
        while self._nav + 1 < len(self.timeline) and self.timeline[self._nav + 1].start_s_m <= progress_s_m:
            self._nav += 1
            if self._nav in self.misleading:  # an instruction change: the misleading one comes first
                self._mislead_until = step + self.cfg.misleading_steps
                self._mislead_index = self._nav
        self._notices(step, state)
        text, nid, until = self._notice
        notice, notice_id = (text, nid) if step < until else ("", -1)
        if step < self._mislead_until:
            m = self.misleading[self._mislead_index]
            return Shown(m.text, m.id, True, notice, notice_id, self._nav, self._mislead_index)
        # "start driving" for the first steps, but never over a manoeuvre's instruction that is due: on a route
        # that starts within lead_m of its first junction that instruction is due at once, and LMDrive's 64
        # frames would hide it until the car is in (or through) the junction
        if self._nav < 0 or (step < self.cfg.start_steps and self.timeline[self._nav].family in FOLLOW_ROAD):
            return Shown(self.start_text, self.start_id, False, notice, notice_id, -1)
        inst = self.timeline[self._nav]
        return Shown(inst.text, inst.id, False, notice, notice_id, self._nav)

    def _notices(self, step: int, state) -> None:
        if state is None:
            return
        for ev in state.events:
            kind = {"sudden_crossing": "pedestrian", "jaywalker": "pedestrian", "leader_brake": "abrupt_stop",
                    "red_light_runner": "runner_ahead"}.get(ev.kind)
            if ev.kind == "sudden_crossing" and ev.actor_id.startswith("cross_c"):
                kind = "bicycle"
            if ev.kind == "red_light_runner":
                e = state.ego
                cross = math.cos(e.yaw_rad) * (ev.y_m - e.y_m) - math.sin(e.yaw_rad) * (ev.x_m - e.x_m)
                kind = "runner_left" if cross > 5.0 else "runner_ahead"
            if ev.kind == "jaywalker" and math.hypot(ev.x_m - state.ego.x_m, ev.y_m - state.ego.y_m) > 30.0:
                continue
            if kind:
                nid, text = L.notice(kind, self.rng)
                self._notice = (text, nid, step + self.cfg.notice_steps)
        light = next((lt for lt in state.lights if lt.distance_m <= self.cfg.light_notice_m), None)
        now = (light.tls_id, light.state) if light else None
        if now and self._light and now[0] == self._light[0] and now[1] != self._light[1] and now[1] != "off":
            nid, text = L.notice(f"light_{now[1]}", self.rng)
            self._notice = (text, nid, step + self.cfg.notice_steps)
        self._light = now
