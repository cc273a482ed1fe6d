"""classify() on hand-made logged contacts, one (or more) per class. Ego at the origin heading east."""

import dataclasses
import json
import math

import pytest

from langauto.collisions import CLASSES, classify
from sumo_scenarios.sim import Collision

EGO = {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0, "speed_mps": 5.0, "edge_id": "a_b"}


def car(x, y, yaw, speed=5.0, **kw) -> dict:
    return dataclasses.asdict(Collision("bg1.0", "vehicle", "sumo", x, y, yaw, speed, 4.5, 1.8, **kw))


CASES = {
    "leader ahead, touching": (car(4.9, 0.2, 0.05, speed=1.0), "ego_hit_leader"),
    "leader ahead, overlapping": (car(4.5, -0.4, -0.1), "ego_hit_leader"),
    "leader ahead in a junction turn": (car(4.6, 0.8, 0.5, in_junction=True, priority="other"), "ego_hit_leader"),
    "car standing across the lane": (car(4.0, 0.0, math.pi / 2, speed=0.0), "ego_hit_leader"),
    "pedestrian": ({**car(3.0, 0.0, 0.0), "other_kind": "pedestrian"}, "ego_hit_pedestrian"),
    "road edge": (dataclasses.asdict(Collision("road_edge", "static", "road_edge", 2.4, -1.0)), "ego_hit_static"),
    "building": (dataclasses.asdict(Collision("b12", "static", "building", 2.0, 1.0)), "ego_hit_static"),
    "broken-down car": (car(4.5, 0.0, 0.0, speed=0.0, other_parked=True), "ego_hit_static"),
    "rear-ended": (car(-4.6, 0.3, 0.0, speed=8.0), "hit_from_behind"),
    "rear-ended in a junction": (car(-4.5, -0.5, -0.3, in_junction=True, priority="ego"), "hit_from_behind"),
    "from the right, ego has priority": (car(3.5, -3.0, math.pi / 2, in_junction=True, priority="ego"),
                                         "side_impact_junction_ego_priority"),
    "ego into the side of a car with priority": (car(4.0, 1.0, -math.pi / 2, in_junction=True, priority="other"),
                                                 "side_impact_junction_other_priority"),
    "oncoming left turn in a junction": (car(3.8, 1.5, math.radians(-150), in_junction=True, priority="other"),
                                         "side_impact_junction_other_priority"),
    "equal links, other from the right": (car(3.5, -3.0, math.pi / 2, in_junction=True, priority="equal"),
                                          "side_impact_junction_other_priority"),
    "equal links, other from the left": (car(3.5, 3.0, -math.pi / 2, in_junction=True, priority="equal"),
                                         "side_impact_junction_ego_priority"),
    "lane change into the neighbour": (car(0.5, 1.8, 0.05), "side_swipe"),
    "merge from a ramp": (car(1.0, -2.0, 0.6), "side_swipe"),
    "parallel in a junction": (car(-0.5, -1.9, 0.1, in_junction=True, priority="other"), "side_swipe"),
    "head-on": (car(4.6, 0.0, math.pi), "other"),
    "junction contact, priority unknown": (car(3.5, -3.0, math.pi / 2, in_junction=True), "other"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_classify(name):
    collision, expected = CASES[name]
    assert classify(collision, EGO) == expected


def test_every_class_is_covered_and_results_are_classes():
    assert {exp for _, exp in CASES.values()} == set(CLASSES)


def test_classify_is_frame_independent():
    """Rotating and shifting the whole scene does not change the class."""
    rot, tx, ty = 2.1, 100.0, -40.0
    for collision, expected in CASES.values():
        def move(x, y):
            return tx + math.cos(rot) * x - math.sin(rot) * y, ty + math.sin(rot) * x + math.cos(rot) * y

        ex, ey = move(EGO["x_m"], EGO["y_m"])
        ox, oy = move(collision["x_m"], collision["y_m"])
        moved = {**collision, "x_m": ox, "y_m": oy, "yaw_rad": collision["yaw_rad"] + rot}
        assert classify(moved, {**EGO, "x_m": ex, "y_m": ey, "yaw_rad": rot}) == expected


def test_collision_record_is_json():
    c = Collision("bg1.0", "vehicle", "sumo", 1.0, 2.0, 0.5, 3.0, 4.5, 1.8, "a_b", "a_b_0", False, ":j_1_0", True,
                  "j", "G", "m", "ego")
    assert json.loads(json.dumps(dataclasses.asdict(c)))["priority"] == "ego"
    assert all(isinstance(v, (str, float, bool)) for v in dataclasses.asdict(c).values())
