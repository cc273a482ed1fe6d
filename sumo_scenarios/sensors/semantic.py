"""CARLA's semantic classes (the 0.9.10 set LMDrive and InterFuser were trained on) and their palette."""

from __future__ import annotations

import numpy as np

UNLABELED, BUILDING, FENCE, OTHER, PEDESTRIAN, POLE, ROAD_LINE, ROAD, SIDEWALK, VEGETATION, VEHICLE, WALL, \
    TRAFFIC_SIGN, SKY, GROUND, BRIDGE, RAIL_TRACK, GUARD_RAIL, TRAFFIC_LIGHT, STATIC, DYNAMIC, WATER, TERRAIN = range(23)

NAMES = ("unlabeled", "building", "fence", "other", "pedestrian", "pole", "road_line", "road", "sidewalk",
         "vegetation", "vehicle", "wall", "traffic_sign", "sky", "ground", "bridge", "rail_track", "guard_rail",
         "traffic_light", "static", "dynamic", "water", "terrain")

# CARLA's CityScapes-like palette, index = class id
PALETTE = np.array([
    (0, 0, 0), (70, 70, 70), (100, 40, 40), (55, 90, 80), (220, 20, 60), (153, 153, 153), (157, 234, 50),
    (128, 64, 128), (244, 35, 232), (107, 142, 35), (0, 0, 142), (102, 102, 156), (220, 220, 0), (70, 130, 180),
    (81, 0, 81), (150, 100, 100), (230, 150, 140), (180, 165, 180), (250, 170, 30), (110, 190, 160), (170, 120, 50),
    (45, 60, 150), (145, 170, 100)], dtype=np.uint8)

# how bright each class returns LiDAR pulses (0..1): markings and signs are retro-reflective
REFLECTIVITY = np.full(23, 0.35, dtype=np.float32)
REFLECTIVITY[[ROAD_LINE, TRAFFIC_SIGN]] = 0.9
REFLECTIVITY[[VEHICLE]] = 0.6
REFLECTIVITY[[VEGETATION, TERRAIN]] = 0.25
REFLECTIVITY[[WATER]] = 0.05
REFLECTIVITY[[ROAD]] = 0.2


def colorize(semantic: np.ndarray) -> np.ndarray:
    """(H, W) class ids -> (H, W, 3) uint8 palette image."""
    return PALETTE[np.clip(semantic, 0, len(PALETTE) - 1)]
