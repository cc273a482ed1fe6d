"""Routes through a built network: shortest paths, connectivity, and the planned centreline of a route
(its lanes, lane changes and junctions) as one :class:`Centreline`, the type the World, the expert
and the privileged route plan share."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from towns.lanes import point_on
from towns.netfile import edge_infos, read_net


@dataclass(frozen=True)
class Centreline:
    """A route's centreline through lanes and junctions: ``xy`` (N, 2) points about 1 m apart, world frame
    (m), and ``s_m`` (N,) their arc length from the route's first point."""

    xy: np.ndarray
    s_m: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """(x, y, yaw) at arc length ``s_m`` (clamped to the ends), yaw of the segment there."""
        s = min(max(s_m, 0.0), self.length_m)
        x, y = np.interp(s, self.s_m, self.xy[:, 0]), np.interp(s, self.s_m, self.xy[:, 1])
        i = int(np.clip(np.searchsorted(self.s_m, s), 1, len(self.s_m) - 1))
        d = self.xy[i] - self.xy[i - 1]
        return float(x), float(y), math.atan2(d[1], d[0])


def shortest_path(path: Path, src: str, dst: str, vclass: str = "passenger") -> tuple[tuple[str, ...], float] | None:
    """Edge ids and length (m) of the shortest route for ``vclass``, or None if unreachable."""
    net = read_net(path)
    edges, _cost = net.getShortestPath(net.getEdge(src), net.getEdge(dst), vClass=vclass)
    if not edges:
        return None
    return tuple(e.getID() for e in edges), float(sum(e.getLength() for e in edges))


def first_gap(path: Path, edges: tuple[str, ...], vclass: str = "passenger") -> int | None:
    """Index i of the first pair (edges[i], edges[i+1]) with no connection for ``vclass``; None if connected."""
    net = read_net(path)
    for i, (a, b) in enumerate(zip(edges, edges[1:])):
        outgoing = net.getEdge(a).getAllowedOutgoing(vclass)
        if net.getEdge(b) not in outgoing:
            return i
    return None


@dataclass(frozen=True)
class PlanStep:
    """One piece of a planned route, in route metres ``[start_s_m, end_s_m)``.

    kind: 'lane' (driving along ``edge_id`` in lane ``lane_index``), 'change' (moving to lane
    ``lane_index`` of ``edge_id``, ``direction`` 'left'/'right'), or 'junction' (crossing ``node_id``
    along a connection of SUMO direction ``direction``: s, l, r, t, L, R).
    """

    kind: str
    edge_id: str
    lane_index: int
    start_s_m: float
    end_s_m: float
    node_id: str = ""
    direction: str = ""


@dataclass(frozen=True)
class LanePlan:
    """A planned route: its edges, its centreline and the pieces along it (lanes, lane changes, junctions)."""

    edges: tuple[str, ...]
    centreline: Centreline
    steps: tuple[PlanStep, ...]

    @property
    def length_m(self) -> float:
        return self.centreline.length_m


LANE_CHANGE_M = 25.0  # a lane change takes this long along the road (shorter on short edges)


def plan_route(path: Path, edges: tuple[str, ...], vclass: str = "passenger") -> LanePlan:
    """The drivable centreline of ``edges`` and its pieces: lanes, lane changes, junctions.

    On each edge the car keeps the lane it arrived in as long as possible, then changes lanes
    (over up to 25 m) to the lane whose connection reaches the next edge, choosing the connection
    that needs the fewest changes (the rightmost among equals).
    """
    import math

    net = read_net(path)
    es = [net.getEdge(e) for e in edges]
    # choose the connections: fewest lane changes from where the car arrives
    arrive = min((ln for ln in es[0].getLanes() if ln.allows(vclass)), key=lambda ln: ln.getIndex()).getIndex()
    conns = []
    for e, nxt in zip(es, es[1:]):
        cands = [c for c in e.getOutgoing().get(nxt, []) if c.getFromLane().allows(vclass)
                 and c.getToLane().allows(vclass)]
        if not cands:
            raise ValueError(f"{path}: no connection from {e.getID()} to {nxt.getID()} for {vclass}")
        c = min(cands, key=lambda c: (abs(c.getFromLane().getIndex() - arrive), c.getFromLane().getIndex()))
        conns.append(c)
        arrive = c.getToLane().getIndex()
    pts: list[tuple[float, float]] = []
    marks: list[tuple] = []  # (kind, edge, lane, first point index, node, direction); s comes from the points

    def mark(kind, edge, lane, node="", direction=""):
        marks.append((kind, edge, lane, len(pts), node, direction))

    arrive = min((ln for ln in es[0].getLanes() if ln.allows(vclass)), key=lambda ln: ln.getIndex()).getIndex()
    for i, e in enumerate(es):
        need = conns[i].getFromLane().getIndex() if i < len(conns) else arrive
        lane_a, lane_b = e.getLanes()[arrive], e.getLanes()[need]
        length = min(lane_a.getLength(), lane_b.getLength())
        if need == arrive:
            mark("lane", e.getID(), arrive)
            pts.extend(_lane_slice(lane_a.getShape(), 0.0, length))
        else:
            change = min(LANE_CHANGE_M * abs(need - arrive), 0.6 * length)
            start = max(0.0, (length - change) / 2) if length < 2 * change + 10 else length - change - 10.0
            mark("lane", e.getID(), arrive)
            pts.extend(_lane_slice(lane_a.getShape(), 0.0, start))
            mark("change", e.getID(), need, direction="left" if need > arrive else "right")
            n = max(2, int(change))
            for k in range(1, n + 1):  # a smooth blend across the lanes (cosine profile)
                p = start + change * k / n
                w = 0.5 - 0.5 * math.cos(math.pi * k / n)
                (ax, ay), (bx, by) = _offset_point(lane_a.getShape(), p), _offset_point(lane_b.getShape(), p)
                pts.append((ax + (bx - ax) * w, ay + (by - ay) * w))
            mark("lane", e.getID(), need)
            pts.extend(_lane_slice(lane_b.getShape(), start + change, length)[1:])
        if i < len(conns):
            c = conns[i]
            mark("junction", e.getID(), need, e.getToNode().getID(), c.getDirection())
            if c.getViaLaneID():  # the internal lane; its continuation joins the next edge's lane start
                pts.extend(p[:2] for p in net.getLane(c.getViaLaneID()).getShape())
            arrive = c.getToLane().getIndex()
    import numpy as np

    raw = np.asarray(pts, dtype=float)[:, :2]
    raw_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))])
    bounds = [m[3] for m in marks] + [len(pts)]
    steps, start = [], 0.0
    for (kind, edge, lane, _first, node, direction), nxt in zip(marks, bounds[1:]):
        # a junction runs up to the first point of the next edge's lane (covering internal pieces)
        end = float(raw_s[nxt] if kind == "junction" and nxt < len(pts) else raw_s[max(nxt - 1, 0)])
        steps.append(PlanStep(kind, edge, lane, start, max(start, end), node, direction))
        start = max(start, end)
    xy, dense = _resample(pts)
    return LanePlan(tuple(edges), Centreline(xy, dense), tuple(steps))


def passing_spans(path: Path, plan: LanePlan, vclass: str = "passenger") -> tuple[tuple[float, float, float], ...]:
    """The stretches of ``plan`` driven in a lane with a lane of the same direction beside it:
    (start_s_m, end_s_m, lateral offset in m from the planned lane's centre to that lane's, + left).
    Where there is one on each side, the left one (overtaking side on right-hand traffic)."""
    net = read_net(path)
    out = []
    for st in plan.steps:
        if st.kind != "lane" or st.end_s_m - st.start_s_m < 1.0:
            continue
        lanes = net.getEdge(st.edge_id).getLanes()
        own = lanes[st.lane_index]
        for k in (st.lane_index + 1, st.lane_index - 1):  # left first
            if 0 <= k < len(lanes) and lanes[k].allows(vclass):
                off = (own.getWidth() + lanes[k].getWidth()) / 2
                out.append((st.start_s_m, st.end_s_m, off if k > st.lane_index else -off))
                break
    return tuple(out)


def directions_from(path: Path, edge_id: str, vclass: str = "passenger") -> set[str]:
    """SUMO directions (s, l, r, t, ...) a car can take at the end of ``edge_id``."""
    e = read_net(path).getEdge(edge_id)
    return {c.getDirection() for conns in e.getOutgoing().values() for c in conns
            if c.getFromLane().allows(vclass) and c.getToLane().allows(vclass)}


def seeded_route(path: Path, seed: int, min_route_m: float, tries: int = 200) -> tuple[tuple[str, ...], float]:
    """The ego route a scenario without ``ego.route`` gets: edges and length (m).

    Random pairs of driving edges (longer than 30 m) from the stream ``"{seed}:ego_route"``, joined by
    their shortest path; the first at least ``min_route_m`` long, else the longest of ``tries`` draws
    (the same draw as ``sumo_scenarios.sim.World``). ((), 0.0) when the network has no such route.
    """
    import random

    rng = random.Random(f"{seed}:ego_route")
    pool = [e for e in edge_infos(path) if e.driving_lanes > 0 and e.length_m > 30]
    best: tuple[tuple[str, ...], float] = ((), 0.0)
    if not pool:
        return best
    for _ in range(tries):
        a, b = rng.choice(pool), rng.choice(pool)
        found = shortest_path(path, a.id, b.id)
        if found and found[1] >= min_route_m:
            return found
        if found and found[1] > best[1]:
            best = found
    return best


def _resample(pts: list[tuple[float, float]], step_m: float = 1.0):
    import numpy as np

    xy = np.asarray(pts, dtype=float)[:, :2]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-3])
    xy = xy[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    n = max(2, int(np.ceil(s[-1] / step_m)) + 1)
    dense = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(dense, s, xy[:, 0]), np.interp(dense, s, xy[:, 1])], axis=1), dense


def _offset_point(shape, pos_m: float) -> tuple[float, float]:
    return point_on(shape, pos_m)[:2]


def _lane_slice(shape, a_m: float, b_m: float, step_m: float = 1.0) -> list[tuple[float, float]]:
    """Points of a lane shape between lane positions a and b."""
    import numpy as np

    if b_m <= a_m:
        return [_offset_point(shape, a_m)]
    n = max(2, int(np.ceil((b_m - a_m) / step_m)) + 1)
    return [_offset_point(shape, p) for p in np.linspace(a_m, b_m, n)]
