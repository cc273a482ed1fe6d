"""The 21 weather presets, in LMDrive's order (ids 0-20), three of them held out for validation.

Only names and ids live here; what a preset does to cameras and LiDAR belongs to the sensors.
"""

from __future__ import annotations

WEATHERS = (
    "ClearNoon", "ClearSunset", "CloudyNoon", "CloudySunset", "WetNoon", "WetSunset", "MidRainyNoon",
    "MidRainSunset", "WetCloudyNoon", "WetCloudySunset", "HardRainNoon", "HardRainSunset", "SoftRainNoon",
    "SoftRainSunset", "ClearNight", "CloudyNight", "WetNight", "WetCloudyNight", "SoftRainNight",
    "MidRainyNight", "HardRainNight",
)
HELD_OUT = frozenset({"SoftRainNoon", "SoftRainSunset", "HardRainNight"})  # validation only


def weather_id(name: str) -> int:
    return WEATHERS.index(name)


def training_weathers() -> tuple[str, ...]:
    return tuple(w for w in WEATHERS if w not in HELD_OUT)
