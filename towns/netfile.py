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

    return sumolib.net.readNet(path, withInternal=True, withPedestrianConnections=True)


def read_net(path: Path):
    """A sumolib Net (cached per path and modification time). Stays inside ``towns``."""
    path = Path(path)
    return _read(str(path.resolve()), path.stat().st_mtime)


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
