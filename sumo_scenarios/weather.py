"""The 21 weather presets, in LMDrive's order (ids 0-20), three of them held out for validation.

Only names and ids live here; what a preset does to cameras and LiDAR belongs to the sensors.
"""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class WeatherLook:
    """What a preset does to the sensors (see ``sumo_scenarios/sensors/render.py``)."""

    name: str
    sun_elevation_deg: float  # below 0: night
    sun_azimuth_deg: float  # ccw from +x (east)
    cloudiness: float  # 0..1: dims and greys the sun, flattens the sky
    rain: float  # 0..1: streaks on cameras, LiDAR drop-out and noise
    wetness: float  # 0..1: darker, shinier road
    visibility_m: float  # fog/haze: distance where contrast falls to 1/e

    @property
    def night(self) -> bool:
        return self.sun_elevation_deg < 0

    @property
    def held_out(self) -> bool:
        return self.name in HELD_OUT


_TIME = {"Noon": (70.0, 150.0), "Sunset": (6.0, 250.0), "Night": (-25.0, 250.0)}
# cloudiness, rain, wetness, visibility
_SKY = {"Clear": (0.1, 0.0, 0.0, 2500.0), "Cloudy": (0.8, 0.0, 0.0, 1500.0), "Wet": (0.2, 0.0, 0.7, 2000.0),
        "WetCloudy": (0.8, 0.0, 0.8, 1200.0), "SoftRain": (0.7, 0.3, 0.8, 600.0),
        "MidRain": (0.8, 0.6, 0.9, 350.0), "MidRainy": (0.8, 0.6, 0.9, 350.0), "HardRain": (0.95, 1.0, 1.0, 180.0)}


def look(name: str) -> WeatherLook:
    if name not in WEATHERS:
        raise ValueError(f"unknown weather {name!r}: expected one of {', '.join(WEATHERS)}")
    tod = next(t for t in _TIME if name.endswith(t))
    sky = name[: -len(tod)]
    elev, az = _TIME[tod]
    cloud, rain, wet, vis = _SKY[sky]
    return WeatherLook(name, elev, az, cloud, rain, wet, vis * (0.6 if tod == "Night" else 1.0))


def split_weathers(split: str) -> tuple[str, ...]:
    """Weathers a split may use: 'train' excludes the held-out three, 'val' has all 21."""
    if split == "train":
        return training_weathers()
    if split in ("val", "validation"):
        return WEATHERS
    raise ValueError(f"unknown split {split!r}: expected 'train' or 'val'")
