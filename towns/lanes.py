"""Lane geometry of a built network: lane, junction, signal and stop-line shapes for the 3-D scene,
and points along lane shapes (world frame, metres, radians)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from towns.netfile import boundary, read_net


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


def point_on_edge(path: Path, edge_id: str, pos_m: float) -> tuple[float, float, float]:
    """(x, y, yaw) at ``pos_m`` along lane 0 of ``edge_id`` (world frame, metres, radians)."""
    return point_on(read_net(path).getEdge(edge_id).getLanes()[0].getShape(), pos_m)


def crossing_midpoint(path: Path, edge_id: str, pos_m: float) -> tuple[float, float]:
    """The middle of the line a scripted crosser walks across ``edge_id`` at ``pos_m`` (the World's
    ``crossing_line``: from 1.5 m beyond the right kerb to beyond the far side), world frame, metres."""
    import math

    lanes = read_net(path).getEdge(edge_id).getLanes()
    width = sum(ln.getWidth() for ln in lanes)
    x, y, yaw = point_on(lanes[0].getShape(), pos_m)
    off = lanes[0].getWidth() / 2 - width  # from lane 0's centre, along its right-hand normal
    return x + math.sin(yaw) * off, y - math.cos(yaw) * off
