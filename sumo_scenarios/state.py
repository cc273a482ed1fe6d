"""What the World hands out: frozen dataclasses in SI units, world frame.

World frame: SUMO's x (east) / y (north) in metres, yaw in radians counter-clockwise
from +x. Positions are box centres. No SUMO here: plain data, importable without libsumo
(agents type their observations with them); the route's centreline is ``towns.routing.Centreline``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EgoState:
    x_m: float  # box centre
    y_m: float
    yaw_rad: float
    speed_mps: float
    accel_mps2: float
    steer_rad: float  # front wheel angle, + left
    length_m: float
    width_m: float
    edge_id: str  # SUMO's edge under the ego ('' when off the drivable area; ':...' inside a junction)
    lane_index: int
    lane_pos_m: float
    on_road: bool  # centre inside the drivable area (lanes + junctions)
    z_m: float = 0.0  # height of the road under the ego (tunnels, bridges); 0 off the network


@dataclass(frozen=True)
class Actor:
    id: str
    kind: str  # vehicle | cyclist | pedestrian
    x_m: float  # box centre
    y_m: float
    yaw_rad: float
    speed_mps: float
    length_m: float
    width_m: float
    z_m: float = 0.0  # height of the road under it


@dataclass(frozen=True)
class TrafficLight:
    tls_id: str
    state: str  # red | yellow | green | off
    distance_m: float  # from the ego's front to the stop line


@dataclass(frozen=True)
class Collision:
    """A contact that began this step, with what a log needs to classify it (langauto.collisions).

    Every field is a plain str/float/bool, so ``dataclasses.asdict`` is JSON-able. The other's pose is
    world frame, box centre, at the step of contact; for ``road_edge`` it is the ego's corner outside
    the network, for a ``building`` the centre of the overlap (speed 0, yaw 0, size 0).

    Junction priority: each one's link into the junction (the SUMO connection it is on, or about to
    take) has a state character; uppercase means it has right of way (SUMO's ``hasPrio``): ``G``
    green major, ``M`` priority road, ``O`` signal off; yellow (``y``/``Y``) counts too (it entered
    legally). ``g`` permissive green, ``m`` minor road, ``s`` stop, ``w`` all-way stop, ``=`` equal,
    ``Z`` zipper, ``o`` blinking yield: they must yield to the first group. ``r``/``u`` (red,
    red-yellow) come last. ``priority`` compares these ranks: ``"ego"``, ``"other"``, ``"equal"``, or
    ``""`` when the contact is outside a junction, the other is not a vehicle, or a link is unknown.
    The ego's link is the one it entered the junction by (state then); the other's is read at the
    step of contact.
    """

    other_id: str
    other_kind: str  # vehicle | cyclist | pedestrian | static
    source: str  # sumo | box | road_edge | building
    x_m: float = 0.0  # the other's box centre, world frame
    y_m: float = 0.0
    yaw_rad: float = 0.0
    speed_mps: float = 0.0
    length_m: float = 0.0  # the other's box
    width_m: float = 0.0
    other_edge_id: str = ""  # SUMO edge / lane of a vehicle or cyclist (':...' inside a junction)
    other_lane_id: str = ""
    other_parked: bool = False  # a vehicle stopped for good (parking, or a scripted broken-down car)
    ego_lane_id: str = ""  # SUMO's lane of the ego at the contact
    in_junction: bool = False  # the ego or the other is on a junction's internal lane (box, crossing, walking area)
    junction_id: str = ""
    ego_link_state: str = ""  # state character of each one's link into the junction ('' if none)
    other_link_state: str = ""
    priority: str = ""  # ego | other | equal | '' (see above)


@dataclass(frozen=True)
class LightPassed:
    tls_id: str
    state: str  # the state when the ego crossed the stop line


@dataclass(frozen=True)
class EventFired:
    kind: str  # the scenario event kind
    index: int  # position in scenario.events (-1: jaywalker)
    actor_id: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class WorldState:
    step: int
    time_s: float
    ego: EgoState
    actors: tuple[Actor, ...]  # within actor_radius_m of the ego, nearest first
    lights: tuple[TrafficLight, ...]  # next lights on the ego's route within 150 m, nearest first
    collisions: tuple[Collision, ...]  # contacts that began this step
    lights_passed: tuple[LightPassed, ...]  # stop lines crossed this step (red ones are infractions)
    events: tuple[EventFired, ...]  # scenario events that fired this step
    route_edges: tuple[str, ...]  # the ego's SUMO route from its current edge on

    @property
    def red_lights_crossed(self) -> tuple[LightPassed, ...]:
        return tuple(lp for lp in self.lights_passed if lp.state == "red")
