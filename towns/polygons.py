"""Buildings, vegetation and parking lots generated from a town's road layout.

The blocks between the roads are cut into lots; each lot becomes a building
(with a height), a parking lot or vegetation, drawn from a stream seeded by the
town's name so the ``.poly.xml`` is the same on every build. World frame, metres.
"""

from __future__ import annotations

import random
import zlib

from shapely.geometry import LineString, MultiPolygon, Polygon as SPolygon, box
from shapely.ops import unary_union

from towns.spec import NetSpec, Polygon

LANE_WIDTH_M = 3.2
SETBACK_M = 2.5
LOT_M = 24.0
MIN_LOT_M2 = 60.0


def _corridors(spec: NetSpec):
    parts = []
    for e in spec.edges.values():
        a, b = spec.nodes[e.src], spec.nodes[e.dst]
        line = LineString([(a.x_m, a.y_m), *e.shape, (b.x_m, b.y_m)])
        parts.append(line.buffer(e.lanes * LANE_WIDTH_M + e.sidewalk_m + 1.0, cap_style="round"))
    return unary_union(parts)


def _rings(geom):
    if geom.is_empty:
        return []
    if isinstance(geom, SPolygon):
        return [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, SPolygon)]


def _shape(poly: SPolygon) -> tuple[tuple[float, float], ...]:
    return tuple((round(x, 2), round(y, 2)) for x, y in poly.exterior.coords)


def generate(spec: NetSpec, margin_m: float = 15.0) -> list[Polygon]:
    """Fill the blocks of ``spec`` with lots: ``spec.urban`` boxes get buildings, elsewhere vegetation."""
    rng = random.Random(zlib.crc32(spec.name.encode()))
    pts = [(n.x_m, n.y_m) for n in spec.nodes.values()] + [p for e in spec.edges.values() for p in e.shape]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    area = box(min(xs) - margin_m, min(ys) - margin_m, max(xs) + margin_m, max(ys) + margin_m)
    reserved = unary_union([SPolygon(p.shape) for p in spec.polygons] or [SPolygon()])
    free = area.difference(_corridors(spec)).difference(reserved)
    urban_geom = unary_union([box(*b) for b in spec.urban]) if spec.urban else area
    out: list[Polygon] = []
    for bi, block in enumerate(_rings(free)):
        block = block.buffer(-SETBACK_M)
        for piece in _rings(block):
            if piece.area < MIN_LOT_M2:
                continue
            town_part = piece.intersection(urban_geom)
            rural_part = piece.difference(urban_geom)
            for r in _rings(rural_part):
                if r.area >= MIN_LOT_M2:
                    out.append(Polygon(f"veg{len(out)}", "vegetation", _shape(r.simplify(0.5))))
            for lot in _lots(town_part):
                draw = rng.random()
                if draw < spec.building_fill:
                    lo, hi = spec.building_height_m
                    footprint = max(_rings(lot.buffer(-1.0)), key=lambda g: g.area, default=None)
                    if footprint is not None:
                        out.append(Polygon(f"bld{len(out)}", "building", _shape(footprint),
                                           round(rng.uniform(lo, hi), 1)))
                elif draw < spec.building_fill + (1 - spec.building_fill) / 2:
                    out.append(Polygon(f"park{len(out)}", "parking", _shape(lot)))
                else:
                    out.append(Polygon(f"veg{len(out)}", "vegetation", _shape(lot)))
    return out


def _lots(geom) -> list[SPolygon]:
    lots = []
    for piece in _rings(geom):
        x0, y0, x1, y1 = piece.bounds
        nx, ny = max(1, round((x1 - x0) / LOT_M)), max(1, round((y1 - y0) / LOT_M))
        dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
        for i in range(nx):
            for j in range(ny):
                cell = piece.intersection(box(x0 + i * dx, y0 + j * dy, x0 + (i + 1) * dx, y0 + (j + 1) * dy))
                for c in _rings(cell):
                    if c.area >= MIN_LOT_M2:
                        lots.extend(g for g in _rings(c.simplify(0.3)) if g.area >= MIN_LOT_M2)
    return lots
