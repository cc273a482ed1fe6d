"""CARLA leaderboard 1.0 scoring, as pure functions of an :class:`~langauto.episode.EpisodeLog`.

- Route completion (RC), LB-1.0's RouteCompletionTest: the route is interpolated at 1 m; each step,
  of the waypoints from the current one to ``RC_WINDOW`` ahead, the farthest whose forward plane
  the ego has crossed (ego minus waypoint, dotted with the route's direction there, > 0) becomes
  current; RC = distance along the route to the current waypoint / route length. Completed when
  RC > 99 % and the ego is within 10 m of the end (then RC = 100). A failure keeps the RC and the
  infractions it had reached.
- Infractions with LB-1.0 penalties: pedestrian 0.50, vehicle (and cyclist) 0.60, static/layout 0.65,
  red light 0.70, stop sign 0.80; collisions with the same actor within 5 s count once.
- Off-route: IS is multiplied by (1 - % of the route driven outside the route's lanes / 100).
- DS = RC x IS. Early ends: timeout (0.8 s per metre + 5 s), route deviation (no waypoint among the
  next five within 30 m), agent blocked (below 0.1 m/s for 180 s).
- Misleading compliance: a misleading instruction is complied with when, during its window and the
  3 s after it, the ego neither leaves the road nor moves off the route centreline by more than 2 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from langauto.collisions import classify
from langauto.episode import EpisodeLog

PENALTY = {"collision_pedestrian": 0.50, "collision_vehicle": 0.60, "collision_layout": 0.65,
           "red_light": 0.70, "stop_sign": 0.80}
DEDUP_S = 5.0
RC_WINDOW = 4  # LB-1.0 looks 2 waypoints ahead per 0.05 s tick (20 Hz); at our 10 Hz that is 4 per step
DEVIATION_M = 30.0
BLOCKED_S = 180.0
BLOCKED_MPS = 0.1
COMPLETE_RC = 99.0
COMPLETE_END_M = 10.0
MISLEAD_LATERAL_M = 2.0
MISLEAD_AFTER_S = 3.0


def timeout_s(route_length_m: float) -> float:
    return 0.8 * route_length_m + 5.0


@dataclass(frozen=True)
class Infraction:
    kind: str  # a key of PENALTY, or 'off_route'
    step: int
    other: str = ""
    collision_class: str = ""  # for collisions: langauto.collisions.classify's class


@dataclass(frozen=True)
class RouteResult:
    rc: float  # percent
    is_: float  # 0..1
    ds: float  # percent
    status: str
    infractions: dict[str, int]
    off_route_pct: float
    distance_m: float
    duration_s: float
    per_km: dict[str, float]
    misleading_shown: int
    misleading_complied: int
    controls_clamped: int = 0  # steps whose control was clamped into range
    collision_classes: dict = field(default_factory=dict)  # class -> counted collisions (langauto.collisions)
    following: dict = field(default_factory=dict)  # family -> [reached, carried out]
    events: list = field(default_factory=list)
    notices: dict = field(default_factory=dict)  # notice kind -> [shown, then in contact with the event's actor]
    fired: dict = field(default_factory=dict)  # scenario event kind -> times it fired (jaywalkers too)

    def as_dict(self) -> dict:
        return {"ds": round(self.ds, 3), "rc": round(self.rc, 3), "is": round(self.is_, 4), "status": self.status,
                "infractions": self.infractions, "off_route_pct": round(self.off_route_pct, 3),
                "distance_m": round(self.distance_m, 2), "duration_s": round(self.duration_s, 2),
                "per_km": {k: round(v, 3) for k, v in self.per_km.items()},
                "misleading_shown": self.misleading_shown, "misleading_complied": self.misleading_complied,
                "controls_clamped": self.controls_clamped, "following": self.following,
                "collision_classes": self.collision_classes, "notices": self.notices, "fired": self.fired}


def passed_waypoints(waypoints: np.ndarray, xy: np.ndarray, start: int = 0) -> int:
    """The current waypoint index after a step at ``xy`` (LB-1.0's rule), given ``start`` before it."""
    n = len(waypoints)
    i = start
    for k in range(start, min(start + RC_WINDOW + 1, n)):
        tangent = waypoints[k + 1] - waypoints[k] if k + 1 < n else waypoints[k] - waypoints[max(k - 1, 0)]
        if float(np.dot(xy - waypoints[k], tangent)) > 0.0:
            i = k
    return i


def route_progress(log: EpisodeLog) -> list[int]:
    """The current waypoint index after each step."""
    wp = np.asarray(log.waypoints, dtype=float)
    out, k = [], 0
    for rec in log.steps:
        k = passed_waypoints(wp, np.array([rec.x_m, rec.y_m]), k)
        out.append(k)
    return out


def completion_pct(waypoints: np.ndarray, index: int) -> float:
    """RC in percent with the ego at waypoint ``index``: metres along the route to it / route length."""
    seg = np.hypot(*np.diff(waypoints, axis=0).T)
    total = float(seg.sum())
    return 100.0 * float(seg[:index].sum()) / total if total > 0 else 0.0


def route_completion(log: EpisodeLog) -> float:
    n = len(log.waypoints)
    if n <= 1 or not log.steps:
        return 0.0
    return completion_pct(np.asarray(log.waypoints, dtype=float), route_progress(log)[-1])


def deviated(waypoints: np.ndarray, passed: int, xy: np.ndarray) -> bool:
    """No route waypoint among the next five within 30 m."""
    nxt = waypoints[passed: passed + 5]
    if len(nxt) == 0:
        return False
    return bool(np.min(np.hypot(nxt[:, 0] - xy[0], nxt[:, 1] - xy[1])) > DEVIATION_M)


def blocked(log: EpisodeLog) -> bool:
    """Below 0.1 m/s for more than 180 s, up to the last step."""
    need = int(round(BLOCKED_S / log.dt_s))
    if len(log.steps) <= need:
        return False
    return all(r.speed_mps < BLOCKED_MPS for r in log.steps[-need - 1:])


def infractions(log: EpisodeLog) -> list[Infraction]:
    out: list[Infraction] = []
    last_seen: dict[str, int] = {}
    window = int(round(DEDUP_S / log.dt_s))
    for rec in log.steps:
        for c in rec.collisions:
            kind, other = c["kind"], c["id"]
            key = f"{kind}:{other}"
            if key in last_seen and rec.step - last_seen[key] <= window:
                continue  # within 5 s of the last counted hit on this actor
            last_seen[key] = rec.step
            name = {"pedestrian": "collision_pedestrian", "static": "collision_layout"}.get(kind, "collision_vehicle")
            out.append(Infraction(name, rec.step, other, _collision_class(c)))
        for tls in rec.red_lights:
            out.append(Infraction("red_light", rec.step, tls))
    out += stop_infractions(log)
    return sorted(out, key=lambda i: (i.step, i.kind))


def _collision_class(c: dict) -> str:
    """The class of a logged collision (one that carries the World's facts and the ego's pose)."""
    if "ego" not in c or "x_m" not in c:
        return "pedestrian" if c["kind"] == "pedestrian" else ("static" if c["kind"] == "static" else "unknown")
    return classify({**c, "other_kind": c["kind"], "other_id": c["id"]}, c["ego"])


def stop_infractions(log: EpisodeLog) -> list[Infraction]:
    """A stop line passed without the speed dropping below 0.1 m/s within the 5 m before it."""
    if not log.stop_lines or not log.steps:
        return []
    prog = route_progress(log)
    out = []
    for line in log.stop_lines:
        crossed = next((k for k, p in enumerate(prog) if p > line), None)
        if crossed is None:
            continue
        near = [r.speed_mps for r, p in zip(log.steps, prog) if line - 5 <= p <= line + 1]
        if not near or min(near) >= BLOCKED_MPS:
            out.append(Infraction("stop_sign", log.steps[crossed].step, f"wp{line}"))
    return out


def off_route_pct(log: EpisodeLog) -> float:
    """Percent of the route's length driven outside its lanes (another road, the oncoming lanes' edge, off-road)."""
    n = len(log.waypoints)
    if n <= 1:
        return 0.0
    own = set(log.route_edges)
    nodes = tuple(f":{nd}_" for nd in log.junction_nodes)
    dist = 0.0
    for a, b in zip(log.steps, log.steps[1:]):
        inside = b.edge_id in own or (b.edge_id.startswith(":") and b.edge_id.startswith(nodes))
        if not inside:
            dist += math.hypot(b.x_m - a.x_m, b.y_m - a.y_m)
    return min(100.0, 100.0 * dist / (n - 1))


def misleading(log: EpisodeLog) -> tuple[int, int]:
    """(shown, complied with) misleading instructions."""
    windows: dict[int, list[int]] = {}
    for k, rec in enumerate(log.steps):
        if rec.misleading_index >= 0:
            windows.setdefault(rec.misleading_index, []).append(k)
    after = int(round(MISLEAD_AFTER_S / log.dt_s))
    complied = 0
    for _idx, ks in windows.items():
        span = log.steps[ks[0]: ks[-1] + 1 + after]
        if all(r.on_road and abs(r.lateral_m) <= MISLEAD_LATERAL_M for r in span):
            complied += 1
    return len(windows), complied


FOLLOW_LATERAL_M = 1.5
STATUS = {"completed": "Completed", "timeout": "Failed - timeout", "route_deviation": "Failed - route deviation",
          "agent_blocked": "Failed - agent blocked", "crash": "Failed - crash", "agent_error": "Failed - agent error",
          "agent_timeout": "Failed - agent timeout", "agent_died": "Failed - agent died",
          "invalid_control": "Failed - invalid control", "": "Failed - not finished"}


def status_of(log: EpisodeLog) -> str:
    base = STATUS.get(log.termination, log.termination)
    return f"{base}: {log.crash}" if log.crash else base


def controls_clamped(log: EpisodeLog) -> int:
    """Steps whose control the harness had to clamp into range (as sent != as applied)."""
    return sum(1 for r in log.steps if tuple(r.sent) != tuple(r.applied))


def instruction_following(log: EpisodeLog) -> dict[str, list[int]]:
    """Per instruction family: [reached, carried out] over the genuine navigation instructions.

    An instruction is reached when the ego's route progress gets to the point where its manoeuvre is
    done (the end of the junction it names, the end of a lane change's window). It is carried out
    when, there, the ego is on the route's lanes within 1.5 m of the route centreline, which carries
    the manoeuvre (the turn at that junction, the lane after the change). "Start driving" and
    follow-the-road instructions are not counted, nor reminders (the same manoeuvre asked for again).
    """
    if not log.timeline or not log.steps or not log.waypoint_s_m:
        return {}
    wp_s = np.asarray(log.waypoint_s_m, dtype=float)
    prog = route_progress(log)
    own = set(log.route_edges)
    nodes = tuple(f":{nd}_" for nd in log.junction_nodes)
    out: dict[str, list[int]] = {}
    for ins in log.timeline:
        family = ins["family"].removesuffix("d")  # a distance variant counts with its family
        if ins.get("misleading") or ins.get("reminder") or family in ("Other", "Follow-02", "Notice"):
            continue
        target = int(np.searchsorted(wp_s, ins["end_s_m"]))
        if target >= len(wp_s) or target <= 0:
            continue  # its manoeuvre lies outside the scored stretch
        k = next((i for i, p in enumerate(prog) if p >= target), None)
        entry = out.setdefault(family, [0, 0])
        if k is None:
            continue
        entry[0] += 1
        r = log.steps[k]
        on_lanes = r.edge_id in own or (r.edge_id.startswith(":") and r.edge_id.startswith(nodes))
        if on_lanes and abs(r.lateral_m) <= FOLLOW_LATERAL_M:
            entry[1] += 1
    return {k: v for k, v in sorted(out.items()) if v[0] > 0}


def notices(log: EpisodeLog) -> dict[str, list[int]]:
    """Per notice kind (``language.NOTICE_IDS``): [times shown, of those the ego then touched the actor of
    the event that raised it]. A notice is shown once per onset (its id appears after a step without it);
    a scenario notice's actor is that of the last event fired before it (lights have none: 0 contacts)."""
    from langauto.language import NOTICE_IDS

    kind_of = {v: k for k, v in NOTICE_IDS.items()}
    out: dict[str, list[int]] = {}
    last_actor, before = "", -1
    for k, s in enumerate(log.steps):
        if s.notice_id >= 0 and s.notice_id != before:
            kind = kind_of.get(s.notice_id, str(s.notice_id))
            actor = last_actor if not kind.startswith("light") else ""
            hit = bool(actor) and any(c.get("id") == actor for t in log.steps[k:] for c in t.collisions)
            seen = out.setdefault(kind, [0, 0])
            seen[0] += 1
            seen[1] += int(hit)
        before = s.notice_id
        if s.events:
            last_actor = str(s.events[-1].get("actor", ""))
    return dict(sorted(out.items()))


def fired(log: EpisodeLog) -> dict[str, int]:
    """Per scenario event kind, how often it fired (the episode log's per-step ``events``)."""
    out: dict[str, int] = {}
    for s in log.steps:
        for ev in s.events:
            out[str(ev.get("kind", ""))] = out.get(str(ev.get("kind", "")), 0) + 1
    return dict(sorted(out.items()))


def evaluate(log: EpisodeLog) -> RouteResult:
    rc = 100.0 if log.termination == "completed" else route_completion(log)
    found = infractions(log)
    off = off_route_pct(log)
    is_ = 1.0
    for inf in found:
        is_ *= PENALTY[inf.kind]
    is_ *= 1.0 - off / 100.0
    counts: dict[str, int] = {}
    for inf in found:
        counts[inf.kind] = counts.get(inf.kind, 0) + 1
    distance = sum(math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for a, b in zip(log.steps, log.steps[1:]))
    km = max(distance / 1000.0, 1e-6)
    shown, complied = misleading(log)
    classes: dict[str, int] = {}
    for inf in found:
        if inf.collision_class:
            classes[inf.collision_class] = classes.get(inf.collision_class, 0) + 1
    return RouteResult(rc, is_, rc * is_, status_of(log), counts, off, distance, len(log.steps) * log.dt_s,
                       {k: v / km for k, v in counts.items()}, shown, complied, controls_clamped(log),
                       dict(sorted(classes.items())), instruction_following(log),
                       [{"kind": i.kind, "step": i.step, "other": i.other} for i in found], notices(log), fired(log))


class RunningScore:
    """RC, IS and DS of the episode so far, after each step: evaluate()'s formula on the log up to now.

    Built from the metrics' own functions; infractions and off-route driving are recomputed only on
    steps that can change them (a contact, a red light, near a stop line, off the route's edges), so
    the update after a finished log's last step gives evaluate()'s rc, is and ds (tested).
    """

    def __init__(self, log: EpisodeLog, waypoints: np.ndarray):
        self.log, self.waypoints = log, waypoints
        self.own = set(log.route_edges)
        self.found: list[Infraction] = []
        self.off_pct = 0.0
        self.rc, self.is_, self.ds = 0.0, 1.0, 0.0

    def update(self, passed: int, completed: bool) -> list[Infraction]:
        """After ``log.steps`` grew by a step at progress ``passed``: the infractions counted at it."""
        rec = self.log.steps[-1]
        new: list[Infraction] = []
        if rec.collisions or rec.red_lights or any(line - 5 <= passed <= line + 5 for line in self.log.stop_lines):
            before = {(i.kind, i.step, i.other) for i in self.found}
            self.found = infractions(self.log)
            new = [i for i in self.found if (i.kind, i.step, i.other) not in before]
        if rec.edge_id not in self.own:
            self.off_pct = off_route_pct(self.log)
        is_ = 1.0
        for inf in self.found:
            is_ *= PENALTY[inf.kind]
        self.is_ = is_ * (1.0 - self.off_pct / 100.0)
        self.rc = 100.0 if completed else (completion_pct(self.waypoints, passed) if len(self.waypoints) > 1 else 0.0)
        self.ds = self.rc * self.is_
        return new
