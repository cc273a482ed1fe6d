"""The static 3-D scene of a town, built once from its ``.net.xml`` and ``.poly.xml`` and cached.

Roads are lane strips and junction polygons; markings (dashed between lanes, solid at the
edge, yellow in the middle of two-way roads), kerbs and raised sidewalks, crosswalk stripes,
walking areas, buildings extruded to their heights, grass with trees, water, parking lots,
traffic-light poles with heads (whose lamps are coloured per frame) and stop signs. World
frame, metres. Every triangle carries a CARLA class id.
"""

from __future__ import annotations

import hashlib
import math
import os
import random
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from sumo_scenarios.sensors import semantic as S
from sumo_scenarios.sensors.mesh import Soup, box, dashes, polyline_offset, prism, strip, triangulate, wall
from towns import TownFiles
from towns.compile import cache_dir
from towns.lanes import NetGeometry, SignalHead, net_geometry

SCENE_VERSION = "1"
KERB_M = 0.15
LINE_HALF_M = 0.075
ASPHALT = (62, 62, 66)
SIDEWALK = (165, 160, 152)
KERB = (130, 128, 124)
WHITE = (225, 225, 225)
YELLOW = (225, 190, 60)
GRASS = (86, 118, 52)
CROWN = (52, 96, 40)
TRUNK = (90, 64, 42)
WATER = (40, 70, 110)
PARKING = (96, 96, 100)
GROUND = (116, 112, 90)
POLE = (70, 70, 72)
HEAD = (28, 28, 30)
STOP_RED = (200, 24, 24)
FACADES = ((150, 120, 100), (170, 160, 140), (120, 110, 105), (180, 170, 160), (140, 90, 70), (110, 120, 130))


@dataclass(frozen=True)
class StaticScene:
    tris: np.ndarray  # (M, 3, 3) float32, world frame
    sem: np.ndarray  # (M,) uint8 CARLA class
    rgb: np.ndarray  # (M, 3) uint8 albedo
    lamp: np.ndarray  # (M,) int32: index into ``heads`` for traffic-light lamp faces, -1 elsewhere
    heads: tuple[SignalHead, ...]
    geometry: NetGeometry


def _key(files: TownFiles) -> str:
    """Content hash of the inputs and of the code that builds the scene (so an edit rebuilds it)."""
    from sumo_scenarios.sensors import mesh

    h = hashlib.sha256(SCENE_VERSION.encode())
    for module_file in (__file__, mesh.__file__):
        h.update(Path(module_file).read_bytes())
    h.update(Path(files.net).read_bytes())
    if files.poly is not None and Path(files.poly).exists():
        h.update(Path(files.poly).read_bytes())
    return h.hexdigest()[:16]


def load_scene(files: TownFiles) -> StaticScene:
    """The town's static scene, from the cache when it was built before."""
    geometry = net_geometry(files.net)
    path = cache_dir() / "scenes" / f"{files.name}-{_key(files)}.npz"
    if path.exists():
        with np.load(path) as z:
            return StaticScene(z["tris"], z["sem"], z["rgb"], z["lamp"], geometry.signals, geometry)
    scene = build_scene(files, geometry)
    path.parent.mkdir(parents=True, exist_ok=True)
    # a name of its own: two processes building the same town at once must not share a temporary file
    tmp = path.with_name(f".{path.stem}-{os.getpid()}-{random.getrandbits(32):08x}.npz")
    np.savez(tmp, tris=scene.tris, sem=scene.sem, rgb=scene.rgb, lamp=scene.lamp)  # uncompressed: fast to load
    os.replace(tmp, path)  # atomic; the last writer wins with identical content
    return scene


def build_scene(files: TownFiles, geometry: NetGeometry | None = None) -> StaticScene:
    g = geometry or net_geometry(files.net)
    soup = Soup.empty()
    _roads(soup, g)
    _junctions(soup, g)
    _pedestrian_areas(soup, g)
    _ground(soup, g)
    if files.poly is not None and Path(files.poly).exists():
        _polygons(soup, Path(files.poly), files.name)
    _stop_signs(soup, g)
    tris, sem, rgb = soup.arrays()
    lamp_soup = Soup.empty()
    lamp_ids = []
    for i, head in enumerate(g.signals):
        before = sum(len(t) for t in lamp_soup.tris)
        _signal(lamp_soup, head)
        n_new = sum(len(t) for t in lamp_soup.tris) - before
        lamp_ids.append(np.full(n_new, -1, np.int32))
        lamp_ids[-1][-2:] = i  # the last two triangles of each head are its lamp
    ltris, lsem, lrgb = lamp_soup.arrays()
    lamp = np.concatenate([np.full(len(tris), -1, np.int32), *lamp_ids]) if lamp_ids else np.full(len(tris), -1,
                                                                                                   np.int32)
    return StaticScene(np.concatenate([tris, ltris]), np.concatenate([sem, lsem]), np.concatenate([rgb, lrgb]),
                       lamp, g.signals, g)


def _roads(soup: Soup, g: NetGeometry) -> None:
    for ln in g.lanes:
        if ln.function != "":
            continue
        c = np.asarray(ln.shape, dtype=float)  # (K, 3)
        if len(c) < 2:
            continue
        hw = ln.width_m / 2
        if ln.sidewalk:
            soup.add(strip(c, hw, KERB_M), S.SIDEWALK, SIDEWALK)
            kerb_line = _edge_line(c, hw)
            soup.add(wall(kerb_line, kerb_line[:, 2], kerb_line[:, 2] + KERB_M), S.SIDEWALK, KERB)
            continue
        if not ln.driving:
            continue
        soup.add(strip(c, hw), S.ROAD, ASPHALT)
        if ln.left_neighbour_driving:
            soup.add(dashes(_edge_line(c, hw), LINE_HALF_M, 3.0, 6.0, 0.02), S.ROAD_LINE, WHITE)
        elif ln.opposite:
            soup.add(strip(_edge_line(c, hw - LINE_HALF_M * 1.5), LINE_HALF_M, 0.02), S.ROAD_LINE, YELLOW)
        else:
            soup.add(strip(_edge_line(c, hw - 0.3), LINE_HALF_M, 0.02), S.ROAD_LINE, WHITE)
        if not ln.right_neighbour_driving:
            soup.add(strip(_edge_line(c, -hw + 0.3), LINE_HALF_M, 0.02), S.ROAD_LINE, WHITE)


def _edge_line(c: np.ndarray, left_m: float) -> np.ndarray:
    return polyline_offset(c, left_m)


def _junctions(soup: Soup, g: NetGeometry) -> None:
    for _jid, outline in g.junctions:
        pts = np.asarray(outline, dtype=float)
        poly = Polygon(pts[:, :2]).buffer(0)
        z = float(pts[:, 2].mean()) if pts.shape[1] > 2 else 0.0
        for part in getattr(poly, "geoms", [poly]):
            soup.add(triangulate(part, z - 0.005), S.ROAD, ASPHALT)


def _pedestrian_areas(soup: Soup, g: NetGeometry) -> None:
    from shapely.ops import unary_union

    # where cars drive through junctions: a walking area never paves over it
    driven = unary_union([LineString(np.asarray(ln.shape)[:, :2]).buffer(ln.width_m / 2, cap_style="flat")
                          for ln in g.lanes if ln.function == "internal" and ln.driving and len(ln.shape) >= 2])
    for ln in g.lanes:
        pts = np.asarray(ln.shape, dtype=float)
        if ln.function == "walkingarea" and len(pts) >= 3:
            poly = Polygon(pts[:, :2]).buffer(0).difference(driven)
            for part in getattr(poly, "geoms", [poly]):
                soup.add(triangulate(part, float(pts[:, 2].mean()) + KERB_M), S.SIDEWALK, SIDEWALK)
        elif ln.function == "crossing" and len(pts) >= 2:
            line = LineString(pts[:, :2])
            n = int(line.length / 1.0)
            for k in range(n):  # zebra stripes: 0.5 m painted, 0.5 m gap, across the crossing's width
                a, b = line.interpolate(k + 0.25), line.interpolate(k + 0.75)
                seg = np.array([[a.x, a.y, pts[0, 2] + 0.02], [b.x, b.y, pts[0, 2] + 0.02]])
                soup.add(strip(seg, ln.width_m / 2 - 0.2), S.ROAD_LINE, WHITE)


def _ground(soup: Soup, g: NetGeometry) -> None:
    """The ground plane, with an open cut where a road dives below it toward a tunnel.

    Inside a tunnel the ground itself is the ceiling; along the cut, retaining walls.
    """
    x0, y0, x1, y1 = g.boundary
    m = 300.0
    ground = Polygon([(x0 - m, y0 - m), (x1 + m, y0 - m), (x1 + m, y1 + m), (x0 - m, y1 + m)])
    cuts = [LineString(np.asarray(ln.shape)[:, :2]).buffer(ln.width_m / 2 + 0.6, cap_style="flat")
            for ln in g.lanes if ln.function == "" and not ln.tunnel and len(ln.shape) >= 2
            and min(p[2] for p in ln.shape) < -0.3]
    if cuts:
        from shapely.ops import unary_union

        trench = unary_union(cuts)
        ground = ground.difference(trench)
        for part in getattr(trench, "geoms", [trench]):
            ring = np.asarray(part.exterior.coords)
            soup.add(wall(ring, -7.0, -0.05), S.WALL, KERB)
    for part in getattr(ground, "geoms", [ground]):
        soup.add(triangulate(part, -0.05), S.TERRAIN, GROUND)


def _polygons(soup: Soup, poly_file: Path, town: str) -> None:
    rng = random.Random(zlib.crc32(f"{town}:trees".encode()))
    trees = 0
    for p in ET.parse(poly_file).getroot().iter("poly"):
        pts = [tuple(map(float, q.split(","))) for q in p.get("shape").split()]
        if len(pts) < 3:
            continue
        poly = Polygon(pts).buffer(0)
        if poly.is_empty:
            continue
        kind = p.get("type")
        parts = list(getattr(poly, "geoms", [poly]))
        if kind == "building":
            height = float(next((q.get("value") for q in p.iter("param") if q.get("key") == "height"), 8.0))
            colour = FACADES[zlib.crc32(p.get("id").encode()) % len(FACADES)]
            for part in parts:
                soup.add(prism(part, -0.05, height), S.BUILDING, colour)
        elif kind == "water":
            for part in parts:
                soup.add(triangulate(part, -0.03), S.WATER, WATER)
        elif kind == "parking":
            for part in parts:
                soup.add(triangulate(part, -0.02), S.GROUND, PARKING)
        elif kind == "vegetation":
            for part in parts:
                soup.add(triangulate(part, -0.02), S.TERRAIN, GRASS)
                n = min(int(part.area / 180.0), 4000 - trees)
                x0, y0, x1, y1 = part.bounds
                for _ in range(max(0, n)):
                    x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
                    if part.contains(Point(x, y)):
                        trees += 1
                        h = rng.uniform(4.0, 8.0)
                        soup.add(box((x, y), 0.0, 0.35, 0.35, 0.0, h * 0.45), S.VEGETATION, TRUNK)
                        r = h * 0.35
                        soup.add(box((x, y), rng.uniform(0, math.pi), r, r, h * 0.4, h), S.VEGETATION, CROWN)


def _side(head_xy, heading: float, right_m: float, back_m: float = 0.0) -> tuple[float, float]:
    c, s = math.cos(heading), math.sin(heading)
    return head_xy[0] + s * right_m - c * back_m, head_xy[1] - c * right_m - s * back_m


def _signal(soup: Soup, head: SignalHead) -> None:
    """Pole at the right kerb of the approach, an arm over the lanes, a head; its lamp faces traffic."""
    z = head.z_m
    base = _side(head.xy, head.heading_rad, 1.2 + 0.5)
    soup.add(box(base, head.heading_rad, 0.22, 0.22, z, z + 5.2), S.POLE, POLE)
    arm_len = head.road_width_m + 0.5
    arm_c = _side(head.xy, head.heading_rad, 1.7 - arm_len / 2)
    soup.add(box(arm_c, head.heading_rad + math.pi / 2, arm_len, 0.15, z + 5.0, z + 5.15), S.POLE, POLE)
    hx, hy = _side(head.xy, head.heading_rad, 1.7 - arm_len + 1.0)
    soup.add(box((hx, hy), head.heading_rad, 0.35, 0.45, z + 4.0, z + 5.0), S.TRAFFIC_LIGHT, HEAD)
    # the lamp: a quad on the head's face toward oncoming traffic (the last two triangles)
    c, s = math.cos(head.heading_rad), math.sin(head.heading_rad)
    fx, fy = hx - c * 0.19, hy - s * 0.19
    lx, ly = -s * 0.2, c * 0.2
    a, b = (fx + lx, fy + ly), (fx - lx, fy - ly)
    quad = np.array([[(*a, z + 4.15), (*b, z + 4.15), (*b, z + 4.85)], [(*a, z + 4.15), (*b, z + 4.85), (*a, z + 4.85)]])
    soup.add(quad, S.TRAFFIC_LIGHT, HEAD)


def _stop_signs(soup: Soup, g: NetGeometry) -> None:
    for sign in g.stop_signs:
        base = _side(sign.xy, sign.heading_rad, 1.5)
        z = sign.z_m
        soup.add(box(base, sign.heading_rad, 0.08, 0.08, z, z + 2.1), S.POLE, POLE)
        c, s = math.cos(sign.heading_rad), math.sin(sign.heading_rad)
        octagon = [(base[0] - c * 0.06 + (-s) * 0.38 * math.cos(a), base[1] - s * 0.06 + c * 0.38 * math.cos(a),
                    z + 2.3 + 0.38 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 9)[:-1] + math.pi / 8]
        centre = (base[0] - c * 0.06, base[1] - s * 0.06, z + 2.3)
        fan = np.array([[centre, octagon[i], octagon[(i + 1) % 8]] for i in range(8)])
        soup.add(fan, S.TRAFFIC_SIGN, STOP_RED)
        for p in (sign.xy,):  # the stop line across the approach
            line = np.array([[*_side(p, sign.heading_rad, 0.0, 0.3), z + 0.02],
                             [*_side(p, sign.heading_rad, -sign.road_width_m, 0.3), z + 0.02]])
            soup.add(strip(line, 0.2), S.ROAD_LINE, WHITE)


def to_trimesh(scene: StaticScene):
    """The scene as one ``trimesh.Trimesh`` (export it to .glb/.ply to look at it): per-vertex colours
    for the viewers, and per face ``face_attributes`` ``semantic`` (CARLA class), ``rgb`` and ``lamp``."""
    import trimesh

    faces = np.arange(len(scene.tris) * 3).reshape(-1, 3)
    colours = np.column_stack([scene.rgb, np.full(len(scene.rgb), 255, np.uint8)])
    # every triangle has its own three vertices, so per-vertex colours carry the per-face colours exactly
    mesh = trimesh.Trimesh(vertices=scene.tris.reshape(-1, 3), faces=faces, vertex_colors=np.repeat(colours, 3, 0),
                           process=False)
    mesh.face_attributes.update(semantic=scene.sem, rgb=scene.rgb, lamp=scene.lamp)
    return mesh
