"""What kind of collision a logged contact was: a pure function of the log (no SUMO).

``classify(collision, ego)`` takes ``dataclasses.asdict`` of a :class:`sumo_scenarios.sim.Collision`
and the ego at that step (``x_m``, ``y_m``, ``yaw_rad``, ``speed_mps``, ``edge_id``; optionally
``length_m``, ``width_m``, default the ego's 4.9 x 2.1 m) and returns one of :data:`CLASSES`.

Geometry is in the ego frame (x forward, y left). The contact point is the centre of the overlap of the
two boxes (or the middle of their closest points when they only touch); it lies at the front or the rear
of a box when within ``END_M`` of that bumper, else at its side. ``dpsi`` is the other's heading minus
the ego's, in (-180, 180] degrees. Rules, first match wins:

======================================  =================================================================
class                                   rule
======================================  =================================================================
ego_hit_pedestrian                      the other is a pedestrian
ego_hit_static                          a building, the road edge, or a parked / broken-down vehicle
hit_from_behind                         contact at the ego's rear and the other's front, abs(dpsi) < 60
ego_hit_leader                          contact at the ego's front and the other's rear, abs(dpsi) < 60
side_impact_junction_ego_priority       in a junction, abs(dpsi) >= 30, the ego's link had priority
side_impact_junction_other_priority     ... the other's had (equal links: the one from the right has it)
ego_hit_leader                          outside junctions: the ego's front into a (nearly) standing actor
                                        whose centre is ahead of the ego's
side_swipe                              any other contact outside junctions, or parallel (abs(dpsi) < 30)
                                        in one, except head-on (both fronts, abs(dpsi) > 150)
other                                   the rest (head-on; junction contacts of unknown priority)
======================================  =================================================================
"""

from __future__ import annotations

import math

from shapely.geometry import Polygon
from shapely.ops import nearest_points

from sumo_scenarios.geometry import box_points

CLASSES = ("ego_hit_leader", "ego_hit_pedestrian", "ego_hit_static", "hit_from_behind",
           "side_impact_junction_ego_priority", "side_impact_junction_other_priority", "side_swipe", "other")
EGO_LENGTH_M, EGO_WIDTH_M = 4.9, 2.1  # sumo_scenarios.ego.EgoParams' defaults
END_M = 1.0  # a contact this close to a bumper is at the box's front or rear
STANDING_MPS = 0.5


def _to_frame(x: float, y: float, ox: float, oy: float, oyaw: float) -> tuple[float, float]:
    """World point (x, y) in the frame at (ox, oy) heading oyaw (x forward, y left)."""
    dx, dy = x - ox, y - oy
    c, s = math.cos(oyaw), math.sin(oyaw)
    return c * dx + s * dy, -s * dx + c * dy


def _end(px: float, length_m: float) -> str:
    """'front', 'rear' or 'side' for a contact at px along a box of length_m (its own frame)."""
    if px > length_m / 2 - END_M:
        return "front"
    if px < -length_m / 2 + END_M:
        return "rear"
    return "side"


def classify(collision: dict, ego: dict) -> str:
    """One of :data:`CLASSES` for a logged contact (see the module's table of rules)."""
    kind, source = collision.get("other_kind", ""), collision.get("source", "")
    if kind == "pedestrian":
        return "ego_hit_pedestrian"
    if kind == "static" or source in ("road_edge", "building") or collision.get("other_parked", False):
        return "ego_hit_static"
    ex, ey, eyaw = float(ego["x_m"]), float(ego["y_m"]), float(ego["yaw_rad"])
    el, ew = float(ego.get("length_m", EGO_LENGTH_M)), float(ego.get("width_m", EGO_WIDTH_M))
    ox, oy, oyaw = float(collision["x_m"]), float(collision["y_m"]), float(collision["yaw_rad"])
    ol, ow = float(collision.get("length_m") or 4.5), float(collision.get("width_m") or 1.8)
    dpsi = math.degrees((oyaw - eyaw + math.pi) % (2 * math.pi) - math.pi)
    a, b = Polygon(box_points(ex, ey, eyaw, el, ew)), Polygon(box_points(ox, oy, oyaw, ol, ow))
    overlap = a.intersection(b)
    if overlap.area > 1e-6:
        cx, cy = overlap.centroid.x, overlap.centroid.y
    else:
        pa, pb = nearest_points(a, b)
        cx, cy = (pa.x + pb.x) / 2, (pa.y + pb.y) / 2
    ego_end = _end(_to_frame(cx, cy, ex, ey, eyaw)[0], el)
    other_end = _end(_to_frame(cx, cy, ox, oy, oyaw)[0], ol)
    if ego_end == "rear" and other_end == "front" and abs(dpsi) < 60:
        return "hit_from_behind"
    if ego_end == "front" and other_end == "rear" and abs(dpsi) < 60:
        return "ego_hit_leader"
    head_on = ego_end == "front" and other_end == "front" and abs(dpsi) > 150
    if collision.get("in_junction", False) and abs(dpsi) >= 30 and not head_on:
        priority = collision.get("priority", "")
        if priority == "equal":  # right before left: the one coming from the ego's right has it
            priority = "other" if _to_frame(ox, oy, ex, ey, eyaw)[1] < 0 else "ego"
        if priority in ("ego", "other"):
            return f"side_impact_junction_{priority}_priority"
        return "other"
    if head_on:
        return "other"
    if not collision.get("in_junction", False) and ego_end == "front" and float(collision.get("speed_mps", 0.0)) \
            < STANDING_MPS and _to_frame(ox, oy, ex, ey, eyaw)[0] > 0:
        return "ego_hit_leader"
    return "side_swipe"  # outside junctions, or parallel inside one
