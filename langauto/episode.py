"""The episode log: everything a run leaves behind for the metrics, as plain JSON-able data.

The runner appends one :class:`StepRecord` per 0.1 s step; metrics (``langauto/metrics.py``) are
pure functions of the finished :class:`EpisodeLog`, so they can be tested on hand-made logs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass(frozen=True)
class StepRecord:
    step: int
    x_m: float
    y_m: float
    speed_mps: float
    edge_id: str  # '' off the drivable area, ':...' in a junction
    on_road: bool
    collisions: tuple[tuple[str, str], ...] = ()  # (kind: vehicle|pedestrian|cyclist|static, other id) begun here
    red_lights: tuple[str, ...] = ()  # tls ids whose red stop line was crossed here
    instruction_id: int = -1
    misleading_index: int = -1  # the misleading window open at this step (its nav index), -1 none
    lateral_m: float = 0.0  # signed offset from the route centreline (+ left)


@dataclass
class EpisodeLog:
    route_id: str
    town: str
    tier: str
    rep: int
    seed: int
    dt_s: float
    waypoints: list[tuple[float, float]]  # the route from start to end at 1 m, world frame
    route_edges: list[str]
    junction_nodes: list[str] = field(default_factory=list)  # nodes the route crosses (':node_...' internal edges)
    stop_lines: list[int] = field(default_factory=list)  # waypoint indices of stop lines on the route
    steps: list[StepRecord] = field(default_factory=list)
    termination: str = ""  # '' while running; completed | timeout | route_deviation | agent_blocked | crash
    crash: str = ""  # what went wrong, for a crash

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeLog":
        steps = [StepRecord(**{**s, "collisions": tuple(tuple(c) for c in s.get("collisions", ())),
                               "red_lights": tuple(s.get("red_lights", ()))}) for s in d.get("steps", [])]
        return cls(**{**d, "steps": steps, "waypoints": [tuple(w) for w in d["waypoints"]]})
