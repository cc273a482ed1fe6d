"""CARLA's town figures (``shared/reference/carla_towns.md``) and the check of ours against them."""

from __future__ import annotations

from dataclasses import dataclass

from towns.netfile import NetStats

TOLERANCE = 0.35  # +/- 35 % on extent, intersections, signalised, lane-km and crossings


@dataclass(frozen=True)
class CarlaFigures:
    extent_x_m: float
    extent_y_m: float
    intersections: int
    signalised: int
    lane_km: float
    max_lanes_per_direction: int
    crossings: int
    character: str


CARLA = {
    "Town01": CarlaFigures(394, 329, 12, 16, 5.0, 1, 44, "small town, T-junctions only, a river with bridges"),
    "Town02": CarlaFigures(197, 197, 8, 14, 2.1, 1, 32, "small residential and commercial, T-junctions"),
    "Town03": CarlaFigures(384, 391, 30, 11, 10.8, 3, 102, "urban: a multi-lane roundabout, big junctions, a tunnel"),
    "Town04": CarlaFigures(890, 695, 27, 12, 25.0, 4, 31, "small town inside a figure-of-eight highway loop"),
    "Town05": CarlaFigures(473, 388, 21, 15, 18.6, 3, 88, "grid of cross junctions, multi-lane streets, highway ring"),
    "Town06": CarlaFigures(1000, 482, 23, 10, 18.8, 5, 0, "long many-lane highways, many ramps"),
    "Town07": CarlaFigures(263, 361, 25, 5, 4.5, 2, 19, "rural: narrow roads, mostly stop/priority junctions"),
    "Town10": CarlaFigures(205, 199, 9, 5, 3.1, 2, 37, "downtown: dense blocks, wide avenues, many crossings"),
}

RELATIVE_FIELDS = ("extent_x_m", "extent_y_m", "intersections", "signalised", "lane_km", "crossings")


def within(ours: float, target: float, tol: float = TOLERANCE) -> bool:
    if target == 0:
        return ours == 0
    return abs(ours - target) <= tol * target


def check(name: str, stats: NetStats) -> list[str]:
    """Failures of ``stats`` against the CARLA figures of ``name``: empty when all targets hold."""
    target = CARLA[name]
    failures = [f"{f}: {getattr(stats, f)} vs CARLA {getattr(target, f)} (+/-{TOLERANCE:.0%})"
                for f in RELATIVE_FIELDS if not within(getattr(stats, f), getattr(target, f))]
    if stats.max_lanes_per_direction != target.max_lanes_per_direction:
        failures.append(f"max_lanes_per_direction: {stats.max_lanes_per_direction} vs CARLA "
                        f"{target.max_lanes_per_direction}")
    if name == "Town03" and stats.roundabouts < 1:
        failures.append("roundabouts: Town03 needs at least one")
    if name == "Town07" and stats.stop_junctions < 1:
        failures.append("stop_junctions: Town07 needs allway_stop/priority_stop junctions")
    return failures
