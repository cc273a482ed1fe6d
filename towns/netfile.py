"""Reading built ``.net.xml`` files, and the network's statistics: the only module of ``towns`` that
imports sumolib (``towns.lanes`` and ``towns.routing`` read through :func:`read_net`).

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


def approaches(path: Path, node_id: str) -> tuple[tuple[str, float], ...]:
    """The normal edges with a driving lane that end at ``node_id``: (edge id, heading of their last
    metres in radians, world frame), sorted by id."""
    import math

    out = []
    for e in read_net(path).getNode(node_id).getIncoming():
        if e.getFunction() != "" or not any(ln.allows("passenger") for ln in e.getLanes()):
            continue
        shape = e.getLanes()[0].getShape()
        (ax, ay), (bx, by) = shape[-2][:2], shape[-1][:2]
        out.append((e.getID(), math.atan2(by - ay, bx - ax)))
    return tuple(sorted(out))


def edge_kind(path: Path, edge_id: str) -> str:
    return read_net(path).getEdge(edge_id).getType() or ""


def end_node_xy(path: Path, edge_id: str) -> tuple[float, float]:
    """Position of the junction an edge ends at (world frame, metres)."""
    x, y = read_net(path).getEdge(edge_id).getToNode().getCoord()[:2]
    return float(x), float(y)
