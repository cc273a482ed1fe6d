"""Reading built ``.net.xml`` files: the only module of ``towns`` that imports sumolib.

Everything here reads a static file and hands out plain data (world frame, metres).
The measures follow ``shared/reference/carla_towns.md``: internal edges left out,
driving lanes are lanes that allow ``passenger``.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from pathlib import Path


@functools.lru_cache(maxsize=16)
def _read(path: str, mtime: float):
    import sumolib

    from towns.compile import BuildError, check_map_file

    check_map_file(Path(path), "sumo")
    try:
        return sumolib.net.readNet(path, withInternal=True, withPedestrianConnections=True)
    except Exception as exc:  # sumolib raises whatever its SAX handlers hit (KeyError, IndexError, ...)
        raise BuildError(f"{path}: not a readable SUMO network ({type(exc).__name__}: {exc})") from None


def read_net(path: Path):
    """A sumolib Net (cached per path and modification time). Stays inside ``towns``.

    A file that is not a SUMO network, or one sumolib cannot read, raises :class:`towns.BuildError`.
    """
    from towns.compile import BuildError

    path = Path(path)
    try:
        mtime = path.stat().st_mtime
    except OSError:
        raise BuildError(f"{path}: no such network file") from None
    return _read(str(path.resolve()), mtime)


@dataclass(frozen=True)
class NetStats:
    extent_x_m: float
    extent_y_m: float
    intersections: int
    signalised: int
    driving_lanes: int
    lane_km: float
    max_lanes_per_direction: int
    crossings: int
    roundabouts: int
    stop_junctions: int

    def as_dict(self) -> dict:
        return asdict(self)


def net_stats(path: Path) -> NetStats:
    net = read_net(path)
    xmin, ymin, xmax, ymax = net.getBoundary()
    lanes, lane_m, max_lanes, crossings = 0, 0.0, 0, 0
    neighbours: dict[str, set[str]] = {}
    for e in net.getEdges(withInternal=True):
        if e.getFunction() == "crossing":
            crossings += 1
        if e.getFunction() != "":
            continue
        driving = [ln for ln in e.getLanes() if ln.allows("passenger")]
        if not driving:
            continue
        lanes += len(driving)
        lane_m += sum(ln.getLength() for ln in driving)
        max_lanes = max(max_lanes, len(driving))
        a, b = e.getFromNode().getID(), e.getToNode().getID()
        if a != b:
            neighbours.setdefault(a, set()).add(b)
            neighbours.setdefault(b, set()).add(a)
    stops = sum(1 for n in net.getNodes() if n.getType() in ("allway_stop", "priority_stop"))
    return NetStats(
        extent_x_m=round(xmax - xmin, 1), extent_y_m=round(ymax - ymin, 1),
        intersections=sum(1 for v in neighbours.values() if len(v) >= 3),
        signalised=len(net.getTrafficLights()), driving_lanes=lanes, lane_km=round(lane_m / 1000.0, 2),
        max_lanes_per_direction=max_lanes, crossings=crossings, roundabouts=len(net.getRoundabouts()),
        stop_junctions=stops)


def edge_ids(path: Path) -> frozenset[str]:
    """Ids of the normal (non-internal) edges."""
    return frozenset(e.getID() for e in read_net(path).getEdges(withInternal=False))


def boundary(path: Path) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the network, world frame, metres."""
    return tuple(read_net(path).getBoundary())


@dataclass(frozen=True)
class EdgeInfo:
    """A normal edge as the demand generator needs it (world frame, metres)."""

    id: str
    src: str
    dst: str
    length_m: float
    speed_mps: float
    driving_lanes: int
    allows_bicycle: bool
    has_sidewalk: bool
    start_xy: tuple[float, float]
    kind: str  # the plain-XML type: street, arterial, highway, ramp, roundabout, rural ('' if unknown)
    driving_lane_indices: tuple[int, ...] = ()  # lane indices that allow passenger cars (0 = rightmost)
    ends_at_signal: bool = False  # the edge ends at a traffic-light junction


def edge_infos(path: Path) -> tuple[EdgeInfo, ...]:
    out = []
    for e in read_net(path).getEdges(withInternal=False):
        lanes = e.getLanes()
        driving = [ln for ln in lanes if ln.allows("passenger")]
        out.append(EdgeInfo(e.getID(), e.getFromNode().getID(), e.getToNode().getID(), e.getLength(),
                            e.getSpeed(), len(driving), any(ln.allows("bicycle") for ln in lanes),
                            any(ln.allows("pedestrian") and not ln.allows("passenger") for ln in lanes),
                            tuple(lanes[0].getShape()[0][:2]), e.getType() or "",
                            tuple(ln.getIndex() for ln in driving), e.getToNode().getType() == "traffic_light"))
    return tuple(sorted(out, key=lambda x: x.id))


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
class LaneGeom:
    """One lane's centreline (K, 3) in the world frame and what it is."""

    id: str
    edge_id: str
    function: str  # '' normal | internal | crossing | walkingarea
    index: int  # 0 = rightmost
    width_m: float
    shape: tuple[tuple[float, float, float], ...]
    driving: bool  # allows passenger cars
    sidewalk: bool  # pedestrians only, on a normal edge
    left_neighbour_driving: bool  # the next lane to the left on the same edge is a driving lane
    right_neighbour_driving: bool
    opposite: bool  # the edge has a reverse edge between the same nodes (two-way road)
    tunnel: bool = False  # the edge carries the builder's tunnel=1 param


@dataclass(frozen=True)
class SignalHead:
    """Where a traffic light stands: at the stop line of the rightmost lane of an approach."""

    tls_id: str
    link_indices: tuple[int, ...]  # the links of this approach (all lanes)
    xy: tuple[float, float]  # stop-line point of the rightmost lane
    z_m: float
    heading_rad: float  # travel direction of the approach
    road_width_m: float  # width of the approach's driving lanes


@dataclass(frozen=True)
class StopSign:
    xy: tuple[float, float]  # stop-line point of the approach's rightmost lane
    z_m: float
    heading_rad: float
    road_width_m: float


@dataclass(frozen=True)
class NetGeometry:
    lanes: tuple[LaneGeom, ...]
    junctions: tuple[tuple[str, tuple[tuple[float, float, float], ...]], ...]  # (id, outline)
    signals: tuple[SignalHead, ...]
    stop_signs: tuple[StopSign, ...]
    boundary: tuple[float, float, float, float]


def _heading(shape) -> float:
    import math

    (x0, y0), (x1, y1) = shape[-2][:2], shape[-1][:2]
    return math.atan2(y1 - y0, x1 - x0)


def net_geometry(path: Path) -> NetGeometry:
    """Plain geometry of a network for building 3-D scenes (world frame, metres)."""
    net = read_net(path)
    lanes = []
    for e in net.getEdges(withInternal=True):
        fn = e.getFunction()
        elanes = e.getLanes()
        pair = (e.getFromNode().getID(), e.getToNode().getID())
        opposite = fn == "" and any(o.getToNode().getID() == pair[0] for o in e.getFromNode().getIncoming())
        for ln in elanes:
            i = ln.getIndex()
            driving = ln.allows("passenger")
            lanes.append(LaneGeom(
                ln.getID(), e.getID(), fn, i, ln.getWidth(), tuple(tuple(p) for p in ln.getShape3D()), driving,
                fn == "" and not driving and ln.allows("pedestrian"),
                i + 1 < len(elanes) and elanes[i + 1].allows("passenger"),
                i > 0 and elanes[i - 1].allows("passenger"), opposite, e.getParam("tunnel") == "1"))
    junctions = tuple((n.getID(), tuple(tuple(p) if len(p) == 3 else (p[0], p[1], 0.0) for p in n.getShape()))
                      for n in net.getNodes() if len(n.getShape()) >= 3)
    signals = []
    for tls in net.getTrafficLights():
        by_edge: dict[str, list] = {}
        for in_lane, _out, link in tls.getConnections():
            if in_lane.getEdge().getFunction() != "" or not in_lane.allows("passenger"):
                continue  # pedestrian crossings have their own links
            by_edge.setdefault(in_lane.getEdge().getID(), []).append((in_lane, link))
        for edge_id, items in sorted(by_edge.items()):
            lanes_in = sorted({ln for ln, _ in items}, key=lambda ln: ln.getIndex())
            right = lanes_in[0]
            shape = right.getShape3D()
            signals.append(SignalHead(tls.getID(), tuple(sorted({k for _, k in items})), tuple(shape[-1][:2]),
                                      shape[-1][2], _heading(shape), sum(ln.getWidth() for ln in lanes_in)))
    stops = []
    for node in net.getNodes():
        if node.getType() not in ("allway_stop", "priority_stop"):
            continue
        incoming = [e for e in node.getIncoming()
                    if e.getFunction() == "" and any(ln.allows("passenger") for ln in e.getLanes())]
        top = max((e.getPriority() for e in incoming), default=0)
        for e in incoming:
            if node.getType() == "priority_stop" and e.getPriority() >= top:
                continue
            drive = [ln for ln in e.getLanes() if ln.allows("passenger")]
            shape = drive[0].getShape3D()
            stops.append(StopSign(tuple(shape[-1][:2]), shape[-1][2], _heading(shape),
                                  sum(ln.getWidth() for ln in drive)))
    return NetGeometry(tuple(lanes), junctions, tuple(signals), tuple(stops), boundary(path))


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
class RoutePlan:
    edges: tuple[str, ...]
    xy: tuple[tuple[float, float], ...]  # centreline about 1 m apart, world frame
    s_m: tuple[float, ...]  # arc length of each point
    steps: tuple[PlanStep, ...]

    @property
    def length_m(self) -> float:
        return self.s_m[-1]


LANE_CHANGE_M = 25.0  # a lane change takes this long along the road (shorter on short edges)


def _resample(pts: list[tuple[float, float]], step_m: float = 1.0):
    import numpy as np

    xy = np.asarray(pts, dtype=float)[:, :2]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-3])
    xy = xy[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    n = max(2, int(np.ceil(s[-1] / step_m)) + 1)
    dense = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(dense, s, xy[:, 0]), np.interp(dense, s, xy[:, 1])], axis=1), dense


def point_on(shape, pos_m: float) -> tuple[float, float, float]:
    """(x, y, yaw) at ``pos_m`` along a lane shape [(x, y[, z]), ...], clamped to its ends."""
    import math

    import numpy as np

    xy = np.asarray(shape, dtype=float)[:, :2]  # (K, 2)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])  # (K,)
    pos = min(max(pos_m, 0.0), s[-1])
    i = int(np.clip(np.searchsorted(s, pos), 1, len(s) - 1))
    d = xy[i] - xy[i - 1]
    return float(np.interp(pos, s, xy[:, 0])), float(np.interp(pos, s, xy[:, 1])), math.atan2(d[1], d[0])


def _offset_point(shape, pos_m: float) -> tuple[float, float]:
    return point_on(shape, pos_m)[:2]


def _lane_slice(shape, a_m: float, b_m: float, step_m: float = 1.0) -> list[tuple[float, float]]:
    """Points of a lane shape between lane positions a and b."""
    import numpy as np

    if b_m <= a_m:
        return [_offset_point(shape, a_m)]
    n = max(2, int(np.ceil((b_m - a_m) / step_m)) + 1)
    return [_offset_point(shape, p) for p in np.linspace(a_m, b_m, n)]


def plan_route(path: Path, edges: tuple[str, ...], vclass: str = "passenger") -> RoutePlan:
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
    return RoutePlan(tuple(edges), tuple(map(tuple, xy.tolist())), tuple(dense.tolist()), tuple(steps))


def junction_info(path: Path, node_id: str) -> dict:
    """What a junction is: SUMO type, distinct neighbouring nodes over driving edges, roundabout ring (ordered)."""
    net = read_net(path)
    node = net.getNode(node_id)
    legs = set()
    for e in node.getIncoming() + node.getOutgoing():
        if e.getFunction() == "" and any(ln.allows("passenger") for ln in e.getLanes()):
            other = e.getFromNode() if e.getToNode() is node else e.getToNode()
            legs.add(other.getID())
    ring = next((tuple(r.getNodes()) for r in net.getRoundabouts() if node_id in r.getNodes()), ())
    return {"type": node.getType(), "legs": len(legs), "ring": ring}


def edge_kind(path: Path, edge_id: str) -> str:
    return read_net(path).getEdge(edge_id).getType() or ""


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


def point_on_edge(path: Path, edge_id: str, pos_m: float) -> tuple[float, float, float]:
    """(x, y, yaw) at ``pos_m`` along lane 0 of ``edge_id`` (world frame, metres, radians)."""
    return point_on(read_net(path).getEdge(edge_id).getLanes()[0].getShape(), pos_m)


def end_node_xy(path: Path, edge_id: str) -> tuple[float, float]:
    """Position of the junction an edge ends at (world frame, metres)."""
    x, y = read_net(path).getEdge(edge_id).getToNode().getCoord()[:2]
    return float(x), float(y)
