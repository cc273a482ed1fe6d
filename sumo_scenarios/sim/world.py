"""The co-simulation world: the only module that imports libsumo.

``World(scenario)`` starts SUMO at 10 Hz for a scenario, spawns the ego on its
route and steps. The ego is driven from outside (steer/throttle/brake through
:func:`sumo_scenarios.ego.bicycle_step`) and placed in SUMO with ``moveToXY`` each
step, so traffic and pedestrians react to it; its state lives in our model, not
SUMO's. Everything handed out is a frozen dataclass in SI units, world frame
(x east, y north, m; yaw counter-clockwise from +x, rad).

libsumo runs one simulation per process: one ``World`` at a time; parallel runs
use processes.
"""

from __future__ import annotations

import math
import random
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import libsumo
import numpy as np
import shapely
from shapely.geometry import LineString, Polygon as SPolygon

from sumo_scenarios.demand import EGO_TYPE, write_demand
from sumo_scenarios.ego import Control, EgoMotion, EgoParams, bicycle_step
from sumo_scenarios.geometry import Bitmap, box_corners, box_points, boxes_overlap
from sumo_scenarios.scenario import Scenario, ScenarioError
from sumo_scenarios.sim.common import (DT_S, EGO_ID, GRADE_SEPARATION_M, JUNCTION_MAP_TOLERANCE_M, LIGHT_RANGE_M,
                                       LIGHT_STATES, MAP_TOLERANCE_M, PEDESTRIAN_BOX_M, STEPS_PER_S, STOP_LINE_DROP_M,
                                       STOP_LINE_SLACK_M, SUMO_CONTACT_TOLERANCE_M, VAR, actor_kind, sumo_angle,
                                       yaw_of)
from sumo_scenarios.sim.events import make_event
from sumo_scenarios.sim.traffic import Traffic
from sumo_scenarios.state import Actor, Collision, EgoState, EventFired, LightPassed, TrafficLight, WorldState
from towns import TownFiles, netfile, resolve_net, routing
from towns.lanes import point_on
from towns.routing import Centreline

_EGO_VARS = [VAR[k] for k in ("pos", "road", "lane", "lane_pos", "route_index", "edges")]
_OPEN: list["World"] = []
NETWORK_SLACK_M = 0.3  # on top of the 0.3 m every lane and junction outline already gets
_DRIVABLE_CACHE: dict[str, tuple[Bitmap, Bitmap]] = {}
_LINK_CACHE: dict[str, dict[str, tuple[str, int]]] = {}
# rank of a link state for right of way (see state.Collision): 2 may go first, 1 must yield, 0 must stop
_LINK_RANK = {**{c: 2 for c in "GMOyY"}, **{c: 1 for c in "gmsw=Zo"}, **{c: 0 for c in "ru"}}
PARKED_PREFIXES = ("blocker",)  # scripted vehicles that stand in a lane for the whole run (events.py)


class WorldError(RuntimeError):
    """The simulation could not start or step (bad route, SUMO error)."""


class World:
    """One running SUMO simulation of a scenario with an externally driven ego."""

    def __init__(self, scenario: Scenario, *, route: tuple[str, ...] | None = None, actor_radius_m: float = 50.0,
                 ego: EgoParams = EgoParams(), work_dir: Path | None = None, start_s_m: float | None = None):
        self.scenario = scenario
        self.params = ego
        self.start_s_m = start_s_m  # where along the route centreline the ego starts (default: just past its start)
        self.actor_radius_m = actor_radius_m
        self.files: TownFiles = resolve_net(scenario.map_ref)
        self.rng = random.Random(f"{scenario.seed}:world")  # events and jaywalkers
        self._tmp = tempfile.TemporaryDirectory(prefix="langauto-world-") if work_dir is None else None
        self.work_dir = Path(work_dir or self._tmp.name)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self.route = tuple(route or scenario.ego.route) or self._random_route()
        gap = routing.first_gap(self.files.net, self.route)
        if gap is not None:
            raise ScenarioError(scenario.source, f"ego.route[{gap + 1}]",
                                f"an edge a car can reach from {self.route[gap]!r}", self.route[gap + 1])
        demand_rng = random.Random(f"{scenario.seed}:demand")
        self.demand = write_demand(scenario, self.files.net, self.work_dir / "demand.rou.xml", demand_rng, ego,
                                   ego_route=self.route,
                                   ego_front_m=(start_s_m or 0.0) + ego.length_m / 2 if start_s_m else 0.0)
        self.sumo_args = ["sumo", "-n", str(self.files.net), "-r", str(self.demand.path),
                          "--step-length", f"{DT_S}", "--seed", str(scenario.seed),
                          "--collision.check-junctions", "true", "--collision.action", "warn",
                          "--collision.mingap-factor", "0",  # a collision is touching, not a short gap
                          "--time-to-teleport", "120", "--ignore-route-errors", "true",
                          "--no-step-log", "true", "--no-warnings", "true", "--xml-validation", "never",
                          "--pedestrian.model", "striping", "--max-depart-delay", "20"]
        self.route_path: Centreline | None = None  # the route's centreline (towns.routing), from start()
        self._started = False

    # -------------------------------------------------------------- set-up
    def _random_route(self) -> tuple[str, ...]:
        edges, _length_m = routing.seeded_route(self.files.net, self.scenario.seed, self.scenario.ego.min_route_m)
        if not edges:
            raise WorldError(f"{self.scenario.source}: no drivable route found in {self.files.net}")
        return edges

    def start(self) -> WorldState:
        """Start SUMO, spawn the ego and the scenario's fixed actors; returns the state at t = 0."""
        if _OPEN:
            raise WorldError("a World is already running in this process (libsumo runs one simulation per "
                             "process): close it first, or use another process")
        try:
            libsumo.start(self.sumo_args)
        except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
            raise WorldError(f"SUMO did not start for {self.scenario.source}: {exc}") from None
        _OPEN.append(self)
        self._started = True
        try:
            return self._setup()
        except Exception:
            self.close()
            raise

    def _setup(self) -> WorldState:
        libsumo.simulationStep()  # inserts the ego (first in the route file) before any traffic
        if EGO_ID not in libsumo.vehicle.getIDList():
            raise ScenarioError(self.scenario.source, "ego.route", "a route the ego can be inserted on",
                                " ".join(self.route))
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)
        libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)
        self.route_path = self._route_path()
        start_s = self.start_s_m if self.start_s_m is not None else min(self.params.length_m / 2 + 2.0,
                                                                        self.route_path.length_m / 2)
        self.ego_start_s_m = start_s  # where the ego stood at t = 0 (m along the route's centreline)
        x, y, yaw = self.route_path.pose_at(start_s)
        self.motion = EgoMotion(x, y, yaw, self.scenario.ego.start_speed_mps)
        self._drivable, self._network = self._drivable_area()
        self._buildings, self._building_ids = self._building_tree()
        self._contacts: set[str] = set()
        self._links = self._internal_links()
        self._ego_junction: tuple[str, str] | None = None  # (junction id, state of the link the ego entered by)
        self._next_tls: tuple | None = None  # SUMO's first light ahead: (tls id, distance, state, link)
        self._held_light: _StopLine | None = None  # a light SUMO dropped short of its stop line (see _lights)
        self._pending: dict[str, Callable[[str], None]] = {}
        self._on_route, self._front, self._sub, self._z = True, (0.0, 0.0), {}, 0.0
        self._crossers: list[_Crosser] = []
        self._n_jaywalkers = 0
        self._fired: list[EventFired] = []
        self._events = [make_event(i, ev) for i, ev in enumerate(self.scenario.events)]
        self._jaywalk_times = sorted(self.rng.uniform(2.0, max(3.0, 0.9 * self.scenario.duration_s))
                                     for _ in range(self.scenario.pedestrians.jaywalkers))
        self._walk_edges = [e for e in netfile.edge_infos(self.files.net) if e.has_sidewalk and e.length_m > 25]
        libsumo.vehicle.subscribe(EGO_ID, _EGO_VARS)  # one call per step for all of the ego's SUMO state
        libsumo.vehicle.subscribeContext(EGO_ID, libsumo.CMD_GET_VEHICLE_VARIABLE, self.actor_radius_m,
                                         [VAR["pos"], VAR["angle"], VAR["speed"], VAR["length"], VAR["width"],
                                          VAR["vclass"]])
        libsumo.vehicle.subscribeContext(EGO_ID, libsumo.CMD_GET_PERSON_VARIABLE, self.actor_radius_m,
                                         [VAR["pos"], VAR["angle"], VAR["speed"]])
        # the ego stands at its start before any traffic is inserted: SUMO's free places and safe departure
        # speeds then leave room for it (inserted first, a car could start at speed just behind that spot)
        self._place_ego()
        libsumo.simulationStep()
        self.traffic = Traffic(self.demand, random.Random(f"{self.scenario.seed}:traffic"))
        self.traffic.populate()
        self._place_ego()
        libsumo.simulationStep()
        self.step_index = 0
        self._sub = libsumo.vehicle.getSubscriptionResults(EGO_ID)
        self._z = self._sub[VAR["pos"]][2]  # the road's height under the ego from the first step on
        for ev in self._events:
            ev.setup(self)
        return self._observe()

    def _route_path(self) -> Centreline:
        """The route's centreline with its lane changes, from the static network (towns.routing.plan_route)."""
        self.plan = routing.plan_route(self.files.net, self.route)
        return self.plan.centreline

    def _drivable_area(self) -> tuple[Bitmap, Bitmap]:
        """Rasters (0.2 m) of the drivable area (car lanes + junctions) and of the whole network
        (also sidewalks, crossings and walking areas): the ego is on the road while its centre is in
        the first, and has left the network (a layout collision) once its box pokes out of the second."""
        key = str(self.files.net)
        if key not in _DRIVABLE_CACHE:
            drive, rest = [], []
            for ln in libsumo.lane.getIDList():
                allowed = libsumo.lane.getAllowed(ln)
                shape = libsumo.lane.getShape(ln)
                if len(shape) < 2:
                    continue
                width = libsumo.lane.getWidth(ln)
                tail = ln.rsplit("_", 1)[0].rsplit("_", 1)[-1]  # ':node_w0_0' -> 'w0' for a walking area
                if ln.startswith(":") and tail[:1] == "w" and tail[1:].isdigit() and len(shape) >= 3:
                    rest.append(SPolygon(shape).buffer(0.3))  # a walking area: its shape is an outline
                    continue
                strip = LineString(shape).buffer(width / 2 + 0.3, cap_style="flat")
                (drive if not allowed or "passenger" in allowed else rest).append(strip)
            for j in libsumo.junction.getIDList():
                shape = libsumo.junction.getShape(j)
                if len(shape) >= 3:
                    drive.append(SPolygon(shape).buffer(0.3))
            flat = lambda parts: [g for p in parts for g in getattr(p, "geoms", [p]) if not g.is_empty]  # noqa: E731
            # leaving the network needs the box 0.6 m past a lane or junction edge: kerbs give a little room
            network = [p.buffer(NETWORK_SLACK_M) for p in drive + rest]
            _DRIVABLE_CACHE[key] = (Bitmap(flat(drive), resolution_m=0.2), Bitmap(flat(network), resolution_m=0.2))
        return _DRIVABLE_CACHE[key]

    def _internal_links(self) -> dict[str, tuple[str, int]]:
        """Each internal lane (junction box) -> (the incoming lane, index of its link) it belongs to."""
        key = str(self.files.net)
        if key not in _LINK_CACHE:
            out: dict[str, tuple[str, int]] = {}
            for ln in libsumo.lane.getIDList():
                if ln.startswith(":"):
                    continue
                for k, link in enumerate(libsumo.lane.getLinks(ln)):
                    via, seen = link[4], 0
                    while via and via.startswith(":") and via not in out and seen < 8:
                        out[via] = (ln, k)
                        nxt = libsumo.lane.getLinks(via)
                        via, seen = (nxt[0][4] or (nxt[0][0] if nxt[0][0].startswith(":") else "")) if nxt else "", seen + 1
            _LINK_CACHE[key] = out
        return _LINK_CACHE[key]

    def _link_state(self, lane_id: str, vehicle_id: str) -> tuple[str, str]:
        """(junction id, link state) of the link a vehicle on ``lane_id`` is on, or (on a normal lane)
        is about to take; ('', '') if none."""
        if lane_id.startswith(":"):
            found = self._links.get(lane_id)
            if found is None:
                return "", ""
            links = libsumo.lane.getLinks(found[0])
            return _junction_of(lane_id), links[found[1]][5] if found[1] < len(links) else ""
        try:
            nxt = libsumo.vehicle.getNextLinks(vehicle_id)
        except libsumo.TraCIException:
            return "", ""
        if not nxt:
            return "", ""
        via = nxt[0][4]
        node = _junction_of(via) if via else libsumo.edge.getToJunction(libsumo.lane.getEdgeID(lane_id)) if lane_id else ""
        return node, nxt[0][5]

    def _building_tree(self):
        if self.files.poly is None or not Path(self.files.poly).exists():
            return None, []
        polys, ids = [], []
        for p in ET.parse(self.files.poly).getroot().iter("poly"):
            if p.get("type") == "building":
                pts = [tuple(map(float, q.split(","))) for q in p.get("shape").split()]
                if len(pts) >= 3:
                    polys.append(SPolygon(pts))
                    ids.append(p.get("id"))
        return (shapely.STRtree(polys), ids) if polys else (None, [])

    # -------------------------------------------------------------- stepping
    def step(self, control: Control) -> WorldState:
        """Apply ``control`` for one 0.1 s step and return what happened."""
        if not self._started:
            raise WorldError("World.step before World.start")
        self.motion = bicycle_step(self.motion, control, DT_S, self.params)
        self._place_ego()
        try:
            libsumo.simulationStep()
        except libsumo.TraCIException as exc:
            raise WorldError(f"SUMO step {self.step_index} failed: {exc}") from None
        self.step_index += 1
        self._sub = libsumo.vehicle.getSubscriptionResults(EGO_ID)
        if not self._sub:  # SUMO removed or teleported its ego vehicle: nothing after this step is real
            raise WorldError(f"SUMO step {self.step_index}: the ego's SUMO vehicle is gone (teleported or arrived)")
        self.traffic.top_up((self.motion.x_m, self.motion.y_m))
        self._sync_route()
        t = self.step_index * DT_S
        for ev in self._events:
            ev.tick(self, t)
        while self._jaywalk_times and self._jaywalk_times[0] <= t:
            self._jaywalk_times.pop(0)
            self._spawn_jaywalker()
        self._move_crossers(t)
        self._run_pending()
        return self._observe()

    def _place_ego(self) -> None:
        """Put SUMO's ego where ours is.

        Mapping onto the ego's own route (keepRoute=1) is cheap; when SUMO's mapped
        position strays from ours (a wrong turn, off the road) the next placements
        search the whole network (keepRoute=2) until the ego is back on a route lane.
        """
        m, half = self.motion, self.params.length_m / 2
        fx, fy = m.x_m + half * math.cos(m.yaw_rad), m.y_m + half * math.sin(m.yaw_rad)  # SUMO: front bumper
        try:
            libsumo.vehicle.moveToXY(EGO_ID, "", -1, fx, fy, sumo_angle(m.yaw_rad), keepRoute=1 if self._on_route else 2)
        except libsumo.TraCIException as exc:  # SUMO no longer has its ego vehicle (removed, arrived)
            raise WorldError(f"SUMO step {self.step_index}: could not place the ego: {exc}") from None
        self._front = (fx, fy)

    def _sync_route(self) -> None:
        """Keep the ego's SUMO route equal to where it actually goes."""
        sx, sy, self._z = self._sub[VAR["pos"]]
        edge = self._sub[VAR["road"]]
        off_m = math.hypot(sx - self._front[0], sy - self._front[1])
        was_free = not self._on_route
        # inside a junction SUMO's lane shapes are coarse chords of the turn: a car on its route cuts them by
        # more than the tolerance, and a free re-mapping would put it on a crossing lane with another route
        # (SUMO's drivers then take it for traffic on that lane, not for a foe on their conflict area)
        tolerance = JUNCTION_MAP_TOLERANCE_M if edge.startswith(":") and not was_free else MAP_TOLERANCE_M
        self._on_route = bool(edge) and off_m < tolerance
        if not was_free or not edge or edge.startswith(":"):
            return
        if edge not in self._sub[VAR["edges"]]:
            found = libsumo.simulation.findRoute(edge, self.route[-1], vType=EGO_TYPE)
            try:
                libsumo.vehicle.setRoute(EGO_ID, list(found.edges) if found.edges else [edge])
            except libsumo.TraCIException:
                return  # SUMO's own idea of the current edge lags ours; the next step tries again
            self._sub = {**self._sub, VAR["edges"]: libsumo.vehicle.getRoute(EGO_ID),
                         VAR["route_index"]: libsumo.vehicle.getRouteIndex(EGO_ID)}

    def _observe(self) -> WorldState:
        m, p = self.motion, self.params
        corners = box_points(m.x_m, m.y_m, m.yaw_rad, p.length_m, p.width_m)
        on_road = self._drivable.contains(m.x_m, m.y_m)
        box_inside = self._network.contains_all(corners)
        actors = self._actors()
        sub = self._sub
        ego_lane = f"{sub[VAR['road']]}_{sub[VAR['lane']]}" if sub[VAR["road"]] and sub[VAR["lane"]] >= 0 else ""
        if ego_lane.startswith(":"):
            node = _junction_of(ego_lane)
            if self._ego_junction is None or self._ego_junction[0] != node:
                self._ego_junction = (node, self._link_state(ego_lane, EGO_ID)[1])  # the state it entered on
        else:
            self._ego_junction = None
        contacts: dict[str, tuple] = {}  # other id -> (kind, source, x, y) of the contact's other party
        reported = [c.victim if c.collider == EGO_ID else c.collider for c in libsumo.simulation.getCollisions()
                    if EGO_ID in (c.collider, c.victim)]
        by_id = {a.id: a for a in actors} if reported else {}
        for other in reported:
            if other not in by_id or boxes_bear_out(corners, by_id[other]):
                contacts[other] = ("", "sumo", None)
        ego_box = None
        for a in actors:
            if a.id in contacts or math.hypot(a.x_m - m.x_m, a.y_m - m.y_m) > 8.0:
                continue
            if abs(a.z_m - self._z) > GRADE_SEPARATION_M:  # in the tunnel under (or on the bridge over) us
                continue
            if ego_box is None:
                ego_box = np.array(corners)  # (4, 2)
            if boxes_overlap(ego_box, box_corners(a.x_m, a.y_m, a.yaw_rad, a.length_m, a.width_m)):
                contacts[a.id] = (a.kind, "box", None)
        if not box_inside:
            out = next((q for q in corners if not self._network.contains(*q)), corners[0])
            contacts["road_edge"] = ("static", "road_edge", out)
        if self._buildings is not None and not box_inside:  # buildings stand off the drivable area
            ego_poly = SPolygon(corners)
            for i in self._buildings.query(ego_poly, predicate="intersects"):
                bid = self._building_ids[int(i)]
                c = ego_poly.intersection(self._buildings.geometries[int(i)]).centroid
                contacts[bid] = ("static", "building", (c.x, c.y) if not c.is_empty else (m.x_m, m.y_m))
        new = tuple(self._collision(k, *v, actors, ego_lane) for k, v in contacts.items() if k not in self._contacts)
        self._contacts = set(contacts)
        lights, passed = self._lights()
        edge, lane = sub[VAR["road"]], sub[VAR["lane"]]
        if lane < 0 or not on_road:  # off the drivable area: no lane to report (SUMO may map it to a sidewalk)
            edge, lane = "", -1
        ego = EgoState(m.x_m, m.y_m, m.yaw_rad, m.speed_mps, m.accel_mps2, m.steer_rad, p.length_m, p.width_m,
                       edge, lane, sub[VAR["lane_pos"]] if edge else 0.0, on_road, self._z if edge else 0.0)
        fired, self._fired = tuple(self._fired), []
        return WorldState(self.step_index, self.step_index / STEPS_PER_S, ego, actors, tuple(lights), new,
                          tuple(passed), fired, tuple(sub[VAR["edges"]][max(0, sub[VAR["route_index"]]):]))

    def _lights(self) -> tuple[list[TrafficLight], list[LightPassed]]:
        """The lights ahead on the route and the stop lines crossed this step.

        SUMO's list drops a light when it maps the ego's front onto the junction's internal lane, which it
        may do with the front still short of the stop line (Town04's north terminal: 1.5 m short, standing
        at the red light it had stopped for). A dropped light whose stop line the front has not reached
        (``STOP_LINE_SLACK_M``) stays the first light ahead, at its stop line's distance, until the front
        crosses it (that is when it counts as passed, in the state it shows then) or the ego is
        ``STOP_LINE_DROP_M`` away from it.
        """
        lights, head = [], None
        for tls_id, link, dist, state in libsumo.vehicle.getNextTLS(EGO_ID):
            if dist > LIGHT_RANGE_M:
                break
            lights.append(TrafficLight(tls_id, LIGHT_STATES.get(state, "off"), float(dist)))
            if head is None:
                head = (tls_id, float(dist), lights[0].state, link)
        passed = []
        prev, held = self._next_tls, self._held_light
        if held is not None and head is not None and (head[0], head[3]) == (held.tls_id, held.link):
            held = None  # SUMO maps the front back before the line: its own list has the light again
        if prev is not None and prev[1] < 10.0 and (head is None or head[0] != prev[0] or head[1] > prev[1] + 1.0):
            if held is not None:  # a second light dropped while one is held: the held one is behind us now
                passed.append(LightPassed(held.tls_id, held.state()))
            held = self._stop_line(prev[0], prev[3])
            if held is None or held.short_of(self._front) <= STOP_LINE_SLACK_M:
                passed.append(LightPassed(prev[0], prev[2]))  # crossed as SUMO says: the state it had
                held = None
        elif held is not None:
            short_m = held.short_of(self._front)
            if short_m <= STOP_LINE_SLACK_M:
                passed.append(LightPassed(held.tls_id, held.state()))
                held = None
            elif math.hypot(held.x_m - self._front[0], held.y_m - self._front[1]) > STOP_LINE_DROP_M:
                held = None
        if held is not None:
            lights.insert(0, TrafficLight(held.tls_id, held.state(), max(0.0, held.short_of(self._front))))
        self._next_tls, self._held_light = head, held
        return lights, passed

    @staticmethod
    def _stop_line(tls_id: str, link: int) -> _StopLine | None:
        """A light's link's stop line, at the end of its incoming lane; None if SUMO has no such link."""
        try:
            incoming = libsumo.trafficlight.getControlledLinks(tls_id)[link][0][0]
            shape = libsumo.lane.getShape(incoming)
        except (libsumo.TraCIException, IndexError):
            return None
        (x0, y0), (x1, y1) = shape[-2][:2], shape[-1][:2]
        n = math.hypot(x1 - x0, y1 - y0) or 1.0
        return _StopLine(tls_id, link, x1, y1, (x1 - x0) / n, (y1 - y0) / n)

    def _collision(self, other: str, kind: str, source: str, xy, actors: tuple[Actor, ...],
                   ego_lane: str) -> Collision:
        """The full record of a contact that began this step (see state.Collision)."""
        if source in ("road_edge", "building"):
            return Collision(other, "static", source, float(xy[0]), float(xy[1]), ego_lane_id=ego_lane)
        kind = kind or self._kind_of(other)
        a = next((a for a in actors if a.id == other), None)
        pose = (a.x_m, a.y_m, a.yaw_rad, a.speed_mps, a.length_m, a.width_m) if a is not None else None
        edge = lane = ""
        parked = False
        if kind != "pedestrian":
            try:
                edge, lane = libsumo.vehicle.getRoadID(other), libsumo.vehicle.getLaneID(other)
                parked = other.startswith(PARKED_PREFIXES) or libsumo.vehicle.isStoppedParking(other)
                if pose is None:
                    yaw, half = yaw_of(libsumo.vehicle.getAngle(other)), libsumo.vehicle.getLength(other) / 2
                    fx, fy = libsumo.vehicle.getPosition(other)
                    pose = (fx - half * math.cos(yaw), fy - half * math.sin(yaw), yaw,
                            libsumo.vehicle.getSpeed(other), 2 * half, libsumo.vehicle.getWidth(other))
            except libsumo.TraCIException:
                pass
        elif pose is None:
            try:
                x, y = libsumo.person.getPosition(other)
                pose = (x, y, yaw_of(libsumo.person.getAngle(other)), libsumo.person.getSpeed(other),
                        *PEDESTRIAN_BOX_M)
            except libsumo.TraCIException:
                pass
        pose = pose or (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        in_junction = ego_lane.startswith(":") or edge.startswith(":")
        if kind == "pedestrian" and not in_junction:
            try:
                in_junction = libsumo.person.getRoadID(other).startswith(":")
            except libsumo.TraCIException:
                pass
        node = e_state = o_state = priority = ""
        if in_junction:
            if self._ego_junction is not None:
                node, e_state = self._ego_junction
            else:
                node, e_state = self._link_state(ego_lane, EGO_ID)
            if kind != "pedestrian" and lane:
                o_node, o_state = self._link_state(lane, other)
                if o_node != node:
                    node = node or o_node
                    o_state = "" if o_node and node != o_node else o_state
            if e_state in _LINK_RANK and o_state in _LINK_RANK:
                re, ro = _LINK_RANK[e_state], _LINK_RANK[o_state]
                priority = "ego" if re > ro else "other" if ro > re else "equal"
        return Collision(other, kind, source, *(float(v) for v in pose), edge, lane, bool(parked), ego_lane,
                         in_junction, node, e_state, o_state, priority)

    @staticmethod
    def _kind_of(actor_id: str) -> str:
        if actor_id in libsumo.person.getIDList():
            return "pedestrian"
        try:
            return actor_kind(libsumo.vehicle.getVehicleClass(actor_id))
        except libsumo.TraCIException:
            return "vehicle"

    def _actors(self) -> tuple[Actor, ...]:
        m = self.motion
        out = []
        scripted = {c.actor_id: c for c in self._crossers}
        for aid, v in libsumo.vehicle.getContextSubscriptionResults(EGO_ID).items():
            if aid == EGO_ID:
                continue
            if VAR["pos"] not in v:  # libsumo also reports the person type's own variables
                continue
            if VAR["vclass"] in v:  # a vehicle: SUMO's position is its front bumper
                yaw, half = yaw_of(v[VAR["angle"]]), v[VAR["length"]] / 2
                x, y = v[VAR["pos"]][0] - half * math.cos(yaw), v[VAR["pos"]][1] - half * math.sin(yaw)
                z = v[VAR["pos"]][2]
                kind = actor_kind(v[VAR["vclass"]])
            else:
                yaw, (x, y, z), kind = yaw_of(v[VAR["angle"]]), v[VAR["pos"]], "pedestrian"
            speed = scripted[aid].speed_mps if aid in scripted else v[VAR["speed"]]
            size = (v[VAR["length"]], v[VAR["width"]]) if kind != "pedestrian" else PEDESTRIAN_BOX_M
            out.append(Actor(aid, kind, x, y, yaw, speed, *size, z))
        out.sort(key=lambda a: (a.x_m - m.x_m) ** 2 + (a.y_m - m.y_m) ** 2)
        return tuple(out)

    # -------------------------------------------------------------- scripted actors
    def _run_pending(self) -> None:
        if not self._pending:
            return
        present = set(libsumo.vehicle.getIDList())
        for vid in [v for v in self._pending if v in present]:
            self._pending.pop(vid)(vid)

    def spawn_crosser(self, actor_id: str, kind: str, start: np.ndarray, end: np.ndarray, speed_mps: float,
                      edge: str) -> None:
        """A pedestrian or cyclist that walks/rides straight from ``start`` to ``end`` (scripted)."""
        t0 = self.step_index * DT_S
        if kind == "pedestrian":
            libsumo.person.add(actor_id, edge, 0.0)
            libsumo.person.appendWaitingStage(actor_id, 1e5)
        else:
            libsumo.route.add(f"r_{actor_id}", [edge])
            libsumo.vehicle.add(actor_id, f"r_{actor_id}", typeID="scripted_bike", depart="now")
            libsumo.vehicle.setSpeedMode(actor_id, 0)
        self._crossers.append(_Crosser(actor_id, kind, start, end, speed_mps, t0, edge))

    def _move_crossers(self, t: float) -> None:
        keep = []
        for c in self._crossers:
            total = float(np.linalg.norm(c.end - c.start))
            done = min(1.0, (t - c.t0) * c.speed_mps / max(total, 1e-6))
            xy = c.start + (c.end - c.start) * done
            yaw = math.atan2(*(c.end - c.start)[::-1])
            try:
                if c.kind == "pedestrian":
                    libsumo.person.moveToXY(c.actor_id, c.edge, xy[0], xy[1], sumo_angle(yaw), keepRoute=2)
                else:
                    half = 0.85
                    libsumo.vehicle.moveToXY(c.actor_id, "", -1, xy[0] + half * math.cos(yaw),
                                             xy[1] + half * math.sin(yaw), sumo_angle(yaw), keepRoute=2)
            except libsumo.TraCIException:
                continue  # not inserted yet (the first step) or already gone
            if done < 1.0:
                keep.append(c)
            else:
                try:
                    (libsumo.person if c.kind == "pedestrian" else libsumo.vehicle).remove(c.actor_id)
                except libsumo.TraCIException:
                    pass
        self._crossers = keep

    def _spawn_jaywalker(self) -> None:
        if not self._walk_edges:
            return
        e = self.rng.choice(self._walk_edges)
        pos = self.rng.uniform(10.0, e.length_m - 10.0)
        self._n_jaywalkers += 1
        aid = f"jay{self._n_jaywalkers}"
        start, end = self.crossing_line(e.id, pos)
        self.spawn_crosser(aid, "pedestrian", start, end, self.rng.uniform(1.0, 1.8), e.id)
        self._fired.append(EventFired("jaywalker", -1, aid, float(start[0]), float(start[1])))

    def crossing_line(self, edge: str, pos_m: float) -> tuple[np.ndarray, np.ndarray]:
        """From 1.5 m beyond the right kerb of ``edge`` at ``pos_m`` to beyond the far side of the road."""
        lanes = [f"{edge}_{k}" for k in range(libsumo.edge.getLaneNumber(edge))]
        width = sum(libsumo.lane.getWidth(ln) for ln in lanes)
        x, y, yaw = point_on(libsumo.lane.getShape(lanes[0]), pos_m)
        right = np.array([math.sin(yaw), -math.cos(yaw)])
        start = np.array([x, y]) + right * (libsumo.lane.getWidth(lanes[0]) / 2 + 1.5)
        return start, start - right * (2 * width + 3.0)

    def signal_states(self) -> dict[str, str]:
        """Every traffic light's current SUMO state string (one character per link: r/y/g/G/o)."""
        return {t: libsumo.trafficlight.getRedYellowGreenState(t) for t in libsumo.trafficlight.getIDList()}

    def on_insert(self, vehicle_id: str, action: Callable[[str], None]) -> None:
        """Run ``action(vehicle_id)`` once SUMO has inserted the vehicle (speed modes need it)."""
        self._pending[vehicle_id] = action

    def fire(self, kind: str, index: int, actor_id: str, x_m: float, y_m: float) -> None:
        self._fired.append(EventFired(kind, index, actor_id, x_m, y_m))

    # -------------------------------------------------------------- teardown
    def close(self) -> None:
        if self._started:
            try:
                libsumo.close()
            except Exception:
                pass
            self._started = False
            if self in _OPEN:
                _OPEN.remove(self)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def boxes_bear_out(ego_corners, actor: Actor) -> bool:
    """Whether our boxes confirm a contact SUMO reports between the ego and ``actor``.

    SUMO checks its own picture of the ego: a box bent along the lane it is mapped to, which on a
    junction's chord lies beside our car. A report counts where the two boxes come within
    ``SUMO_CONTACT_TOLERANCE_M``; one with our boxes metres apart is not a contact."""
    theirs = SPolygon(box_points(actor.x_m, actor.y_m, actor.yaw_rad, actor.length_m, actor.width_m))
    return SPolygon(ego_corners).distance(theirs) <= SUMO_CONTACT_TOLERANCE_M


def _junction_of(internal_lane: str) -> str:
    """':b1_4_0' (an internal lane) -> 'b1' (its junction)."""
    return internal_lane[1:].rsplit("_", 2)[0] if internal_lane.startswith(":") else ""


@dataclass(frozen=True)
class _StopLine:
    """A light's stop line: its point and the unit direction of travel across it (world frame, m)."""

    tls_id: str
    link: int  # the light's link index
    x_m: float
    y_m: float
    dx: float
    dy: float

    def short_of(self, front_xy: tuple[float, float]) -> float:
        """How far a front bumper at ``front_xy`` is short of the line (m, negative past it)."""
        return (self.x_m - front_xy[0]) * self.dx + (self.y_m - front_xy[1]) * self.dy

    def state(self) -> str:
        """What the light shows its link now."""
        return LIGHT_STATES.get(libsumo.trafficlight.getRedYellowGreenState(self.tls_id)[self.link], "off")


@dataclass
class _Crosser:
    actor_id: str
    kind: str
    start: np.ndarray
    end: np.ndarray
    speed_mps: float
    t0: float
    edge: str
