"""A small authoring language for SUMO plain networks.

A town builder fills a :class:`NetSpec` with nodes, roads and extras, then
:func:`towns.compile.compile_spec` writes SUMO plain XML (``.nod.xml``,
``.edg.xml``) and runs ``netconvert``. Coordinates are SUMO's world frame:
x east, y north, metres; nodes may carry z (bridges, tunnels).

Edge ids are ``"{from}_{to}"`` unless named, so scenario files can refer to
them by the two node ids they join.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

NODE_KINDS = ("priority", "traffic_light", "allway_stop", "priority_stop", "right_before_left", "dead_end")

CITY_MPS = 13.89  # 50 km/h
RURAL_MPS = 16.67  # 60 km/h
ARTERIAL_MPS = 16.67
HIGHWAY_MPS = 27.78  # 100 km/h
RAMP_MPS = 16.67
ROUNDABOUT_MPS = 8.33


@dataclass(frozen=True)
class Node:
    id: str
    x_m: float
    y_m: float
    z_m: float = 0.0
    kind: str = "priority"


@dataclass(frozen=True)
class Edge:
    id: str
    src: str
    dst: str
    lanes: int
    speed_mps: float
    sidewalk_m: float = 0.0  # 0: no sidewalk
    shape: tuple[tuple[float, float], ...] = ()  # interior points only, world frame
    priority: int = 1
    kind: str = "street"  # street | arterial | highway | ramp | roundabout | rural
    params: tuple[tuple[str, str], ...] = ()
    disallow: str = ""


@dataclass(frozen=True)
class Polygon:
    """A polygon for the town's ``.poly.xml`` (buildings, water, vegetation, parking)."""

    id: str
    kind: str  # building | water | vegetation | parking
    shape: tuple[tuple[float, float], ...]
    height_m: float = 0.0


POLY_COLORS = {
    "building": "160,150,140",
    "water": "60,110,170",
    "vegetation": "80,140,60",
    "parking": "120,120,120",
    "terrain": "150,130,90",
}
POLY_LAYERS = {"water": -3, "terrain": -2, "vegetation": -1, "parking": -1, "building": 1}


@dataclass
class NetSpec:
    """Mutable builder a town fills in; compiled once into an immutable net file."""

    name: str
    nodes: dict[str, Node] = field(default_factory=dict)
    edges: dict[str, Edge] = field(default_factory=dict)
    roundabouts: list[tuple[tuple[str, ...], tuple[str, ...]]] = field(default_factory=list)
    polygons: list[Polygon] = field(default_factory=list)
    building_height_m: tuple[float, float] = (6.0, 18.0)  # range for generated buildings
    building_fill: float = 0.8  # share of lots that get a building (rest: vegetation/parking)
    urban: list[tuple[float, float, float, float]] = field(default_factory=list)  # boxes with buildings; [] = all

    def node(self, id: str, x_m: float, y_m: float, kind: str = "priority", z_m: float = 0.0) -> str:
        if kind not in NODE_KINDS:
            raise ValueError(f"node {id!r}: kind must be one of {NODE_KINDS}, got {kind!r}")
        if id in self.nodes:
            raise ValueError(f"node {id!r} defined twice in {self.name}")
        self.nodes[id] = Node(id, float(x_m), float(y_m), float(z_m), kind)
        return id

    def oneway(self, src: str, dst: str, lanes: int = 1, speed_mps: float = CITY_MPS, *,
               sidewalk_m: float = 0.0, via: tuple = (), kind: str = "street", id: str | None = None,
               priority: int | None = None, params: dict | None = None) -> str:
        for n in (src, dst):
            if n not in self.nodes:
                raise ValueError(f"edge {src}->{dst} in {self.name}: unknown node {n!r}")
        eid = id or f"{src}_{dst}"
        if eid in self.edges:
            raise ValueError(f"edge {eid!r} defined twice in {self.name}")
        disallow = "pedestrian bicycle" if kind in ("highway", "ramp") else ""
        prio = priority if priority is not None else {"highway": 10, "ramp": 6, "arterial": 5,
                                                        "roundabout": 8, "street": 3, "rural": 2}.get(kind, 1)
        self.edges[eid] = Edge(eid, src, dst, int(lanes), float(speed_mps), float(sidewalk_m),
                               tuple((float(x), float(y)) for x, y in via), prio, kind,
                               tuple(sorted((params or {}).items())), disallow)
        return eid

    def road(self, a: str, b: str, lanes: int = 1, speed_mps: float = CITY_MPS, *, back_lanes: int | None = None,
             sidewalk_m: float = 2.0, via: tuple = (), kind: str = "street", params: dict | None = None) -> tuple[str, str]:
        """A two-way road a<->b; ``via`` are interior shape points listed from a to b."""
        fwd = self.oneway(a, b, lanes, speed_mps, sidewalk_m=sidewalk_m, via=via, kind=kind, params=params)
        back = self.oneway(b, a, lanes if back_lanes is None else back_lanes, speed_mps, sidewalk_m=sidewalk_m,
                           via=tuple(reversed(via)), kind=kind, params=params)
        return fwd, back

    def chain(self, ids: list[str], **kw) -> list[tuple[str, str]]:
        """Two-way roads along consecutive node ids."""
        return [self.road(a, b, **kw) for a, b in zip(ids, ids[1:])]

    def roundabout(self, center: tuple[float, float], radius_m: float, arms: dict[str, float],
                   lanes: int = 2, prefix: str = "ra") -> dict[str, str]:
        """A roundabout of one-way counter-clockwise edges (right-hand traffic).

        ``arms`` maps a name to the bearing (radians, ccw from +x) where an arm joins;
        returns arm name -> ring node id, to connect the arms to.
        """
        cx, cy = center
        order = sorted(arms.items(), key=lambda kv: kv[1] % (2 * math.pi))
        ring = []
        for name, ang in order:
            nid = self.node(f"{prefix}_{name}", cx + radius_m * math.cos(ang), cy + radius_m * math.sin(ang))
            ring.append((nid, ang % (2 * math.pi)))
        edges = []
        for i, (nid, ang) in enumerate(ring):
            nxt, ang2 = ring[(i + 1) % len(ring)]
            if ang2 <= ang:
                ang2 += 2 * math.pi
            k = max(2, int((ang2 - ang) / 0.2))
            via = tuple((cx + radius_m * math.cos(ang + (ang2 - ang) * j / k),
                         cy + radius_m * math.sin(ang + (ang2 - ang) * j / k)) for j in range(1, k))
            edges.append(self.oneway(nid, nxt, lanes, ROUNDABOUT_MPS, via=via, kind="roundabout"))
        self.roundabouts.append((tuple(n for n, _ in ring), tuple(edges)))
        return {name: f"{prefix}_{name}" for name, _ in order}

    # ---------------------------------------------------------------- XML
    def nodes_xml(self) -> str:
        rows = []
        for n in self.nodes.values():
            extra = ' tlType="static"' if n.kind == "traffic_light" else ""
            rows.append(f'    <node id={quoteattr(n.id)} x="{n.x_m:.2f}" y="{n.y_m:.2f}" z="{n.z_m:.2f}" '
                        f'type="{n.kind}"{extra}/>')
        return "<nodes>\n" + "\n".join(rows) + "\n</nodes>\n"

    def edges_xml(self) -> str:
        rows = []
        for e in self.edges.values():
            attrs = [f'id={quoteattr(e.id)}', f'from="{e.src}"', f'to="{e.dst}"', f'numLanes="{e.lanes}"',
                     f'speed="{e.speed_mps:.2f}"', f'priority="{e.priority}"', f'type="{e.kind}"']
            if e.sidewalk_m > 0:
                attrs.append(f'sidewalkWidth="{e.sidewalk_m:.2f}"')
            if e.shape:
                a, b = self.nodes[e.src], self.nodes[e.dst]
                pts = [(a.x_m, a.y_m), *e.shape, (b.x_m, b.y_m)]
                attrs.append('shape="' + " ".join(f"{x:.2f},{y:.2f}" for x, y in pts) + '"')
            if e.disallow:
                attrs.append(f'disallow="{e.disallow}"')
            if e.params:
                body = "".join(f'\n        <param key={quoteattr(k)} value={quoteattr(v)}/>' for k, v in e.params)
                rows.append(f'    <edge {" ".join(attrs)}>{body}\n    </edge>')
            else:
                rows.append(f'    <edge {" ".join(attrs)}/>')
        for nodes, edges in self.roundabouts:
            rows.append(f'    <roundabout nodes="{" ".join(nodes)}" edges="{" ".join(edges)}"/>')
        return "<edges>\n" + "\n".join(rows) + "\n</edges>\n"

    def polygons_xml(self) -> str:
        rows = []
        for p in self.polygons:
            shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in p.shape)
            head = (f'    <poly id={quoteattr(p.id)} type="{p.kind}" color="{POLY_COLORS[p.kind]}" fill="1" '
                    f'layer="{POLY_LAYERS[p.kind]}.00" shape="{shape}"')
            if p.height_m > 0:
                rows.append(head + f'>\n        <param key="height" value="{p.height_m:.1f}"/>\n    </poly>')
            else:
                rows.append(head + "/>")
        return "<additional>\n" + "\n".join(rows) + "\n</additional>\n"
