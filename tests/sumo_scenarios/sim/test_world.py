"""The World on real libsumo and real towns, small scenarios."""

import math

import numpy as np
import pytest

from sumo_scenarios import Control, load_scenario, loads_scenario
from sumo_scenarios.scenario import ScenarioError
from sumo_scenarios.sim import World, WorldError

pytestmark = pytest.mark.sumo

BUSY = '''
town = "Town01"
seed = {seed}
duration_s = 20
[ego]
route = ["c00_b1", "b1_b2", "b2_bw"]
[traffic]
vehicles = 40
mix = {{ car = 0.7, truck = 0.1, bicycle = 0.2 }}
[pedestrians]
count = 30
jaywalkers = 4
'''


class Follower:
    """Drives along a route centreline: the project's blind baseline (pure pursuit at 5 m/s), told the path."""

    def __init__(self, path):
        from langauto.agents import RouteInfo, RoutePlan
        from langauto.agents.baseline import BaselineAgent

        self.agent = BaselineAgent()
        self.agent.reset(RouteInfo("", "", "", RoutePlan("test", path.length_m, path, 0.0, path.length_m)))

    def act(self, st) -> Control:
        from langauto.agents import Observation

        return self.agent.act(Observation(st.step, st.time_s, st.ego.speed_mps, "", state=st))


def trajectories(seed: int, steps: int = 120, control=Control(throttle=0.3)):
    sc = loads_scenario(BUSY.format(seed=seed))
    out = []
    with World(sc) as world:
        st = world.start()
        for _ in range(steps):
            st = world.step(control)
            out.append(tuple((a.id, round(a.x_m, 6), round(a.y_m, 6), round(a.speed_mps, 6)) for a in st.actors))
    return out


def test_same_seed_same_actor_trajectories():
    a, b = trajectories(5), trajectories(5)
    assert a == b
    assert sum(len(frame) for frame in a) > 200  # there was traffic around the ego to compare
    assert trajectories(6) != a


def test_close_and_restart_in_one_process():
    sc = loads_scenario(BUSY.format(seed=1))
    for _ in range(3):
        with World(sc) as world:
            st = world.start()
            for _ in range(5):
                st = world.step(Control())
            assert st.step == 5 and st.time_s == pytest.approx(0.5)


def test_only_one_world_at_a_time():
    sc = loads_scenario(BUSY.format(seed=1))
    with World(sc) as first:
        first.start()
        with pytest.raises(WorldError, match="already running"):
            World(sc).start()
    with World(sc) as again:  # the first one closed cleanly
        again.start()


def test_ego_is_ours_and_sumo_follows_it():
    sc = loads_scenario(BUSY.format(seed=2).replace("vehicles = 40", "vehicles = 0").replace("count = 30", "count = 0"))
    with World(sc) as world:
        st = world.start()
        x0, y0 = st.ego.x_m, st.ego.y_m
        assert st.ego.edge_id == "c00_b1" and st.ego.on_road
        for _ in range(30):
            st = world.step(Control(throttle=1.0))
        # Town01's south road runs east: the ego moved east and SUMO put it on the same road
        assert st.ego.x_m - x0 > 8.0 and abs(st.ego.y_m - y0) < 0.01
        assert st.ego.edge_id == "c00_b1" and st.ego.lane_pos_m > 10.0
        assert 7.0 < st.ego.speed_mps < 10.5
        assert st.route_edges[0] == "c00_b1"


def test_leaving_the_road_is_a_static_collision():
    sc = loads_scenario(BUSY.format(seed=3).replace("vehicles = 40", "vehicles = 0"))
    with World(sc) as world:
        st = world.start()
        kinds = []
        for i in range(60):
            st = world.step(Control(steer=0.5 if i < 12 else 0.0, throttle=0.6))  # right, over the kerb, on
            kinds += [c.source for c in st.collisions]
        assert not st.ego.on_road and st.ego.edge_id == ""
        assert "road_edge" in kinds
        assert kinds.count("road_edge") == 1  # reported once, when it began


def test_driving_into_a_blocker_is_a_vehicle_collision(library):
    sc = load_scenario(library / "blocked_lane.toml").replace(
        traffic=load_scenario(library / "blocked_lane.toml").traffic.__class__(vehicles=0))
    with World(sc) as world:
        st = world.start()
        assert [e.kind for e in st.events] == ["blocked_lane"]
        hits = []
        for _ in range(200):
            st = world.step(Control(throttle=0.6))
            hits += [c for c in st.collisions if c.other_kind == "vehicle"]
            if hits:
                break
        assert hits and hits[0].other_id == "blocker0"
        hit = hits[0]
        assert hit.other_parked and not hit.in_junction and hit.priority == "" and hit.speed_mps == 0.0
        assert hit.other_lane_id.startswith(hit.other_edge_id) and hit.other_edge_id in world.route
        ahead = (hit.x_m - st.ego.x_m) * math.cos(st.ego.yaw_rad) + (hit.y_m - st.ego.y_m) * math.sin(st.ego.yaw_rad)
        assert 3.0 < ahead < 6.0  # box centres: the blocker stands just ahead of the ego


def test_a_red_light_runner_hits_the_ego_in_the_junction_where_the_ego_has_priority(library):
    import dataclasses
    import json

    from langauto.collisions import classify
    sc = load_scenario(library / "red_light_runner.toml")
    sc = sc.replace(traffic=sc.traffic.__class__(vehicles=0), pedestrians=sc.pedestrians.__class__(count=0))
    with World(sc) as world:
        st = world.start()
        driver = Follower(world.route_path)
        hits = []
        for _ in range(200):
            st = world.step(Control(steer=driver.act(st).steer, throttle=0.4))  # on green, into the junction
            hits += [c for c in st.collisions if c.other_kind == "vehicle"]
            if hits:
                break
        hit = hits[0]
        assert hit.other_id == "runner0" and hit.in_junction and hit.junction_id == "g11"
        assert (hit.ego_link_state, hit.other_link_state, hit.priority) == ("G", "r", "ego")
        assert hit.other_edge_id.startswith(":") and hit.ego_lane_id.startswith(":g11_")
        d = json.loads(json.dumps(dataclasses.asdict(hit)))
        e = st.ego
        assert classify(d, {"x_m": e.x_m, "y_m": e.y_m, "yaw_rad": e.yaw_rad, "speed_mps": e.speed_mps,
                            "edge_id": e.edge_id}) == "side_impact_junction_ego_priority"


def test_red_light_crossing_is_reported():
    sc = loads_scenario(BUSY.format(seed=4).replace("vehicles = 40", "vehicles = 0").replace("count = 30", "count = 0"))
    with World(sc) as world:
        st = world.start()
        passed = []
        for _ in range(300):
            st = world.step(Control(throttle=0.5))
            passed += st.lights_passed
            if passed:
                break
        assert passed and passed[0].tls_id == "b1"
        assert passed[0].state in ("red", "yellow", "green")
        assert st.red_lights_crossed == ((passed[0],) if passed[0].state == "red" else ())


@pytest.mark.parametrize("name,kind,actor", [
    ("pedestrian_crossing", "sudden_crossing", "cross_p0"), ("cyclist_crossing", "sudden_crossing", "cross_c0"),
    ("red_light_runner", "red_light_runner", "runner0"), ("leader_brake", "leader_brake", "leader0"),
    ("cut_in", "cut_in", "cutin0"),
])
def test_events_fire_and_their_actor_comes_near(library, name, kind, actor):
    sc = load_scenario(library / f"{name}.toml")
    with World(sc) as world:
        st = world.start()
        driver = Follower(world.route_path)
        fired, nearest = [], math.inf
        for _ in range(int(sc.duration_s * 10)):
            st = world.step(driver.act(st))
            fired += [e for e in st.events if e.kind == kind]
            for a in st.actors:
                if a.id == actor:
                    nearest = min(nearest, math.hypot(a.x_m - st.ego.x_m, a.y_m - st.ego.y_m))
        assert [e.actor_id for e in fired] == [actor]
        assert nearest < 15.0


def test_jaywalkers_cross_mid_block():
    sc = loads_scenario(BUSY.format(seed=7))
    with World(sc) as world:
        st = world.start()
        starts = []
        for _ in range(200):
            st = world.step(Control())
            starts += [e for e in st.events if e.kind == "jaywalker"]
        assert len(starts) >= 2 and len({e.actor_id for e in starts}) == len(starts)


def test_unconnected_route_is_a_scenario_error():
    sc = loads_scenario(BUSY.format(seed=1))
    with pytest.raises(ScenarioError, match="ego.route"):
        World(sc, route=("c00_b1", "t1_t2"))


def test_route_path_is_one_metre_centreline():
    sc = loads_scenario(BUSY.format(seed=1))
    with World(sc) as world:
        world.start()
        path = world.route_path
        steps = np.diff(path.s_m)
        assert np.all(steps <= 1.0 + 1e-9) and path.length_m > 150.0
        assert world.route == ("c00_b1", "b1_b2", "b2_bw")


def test_sumo_route_follows_where_the_ego_actually_drives():
    """Routed straight on at Town01's T-junction b1, the ego turns left instead."""
    quiet = BUSY.format(seed=8).replace("vehicles = 40", "vehicles = 0").replace("count = 30", "count = 0")
    with World(loads_scenario(quiet), route=("c00_b1", "b1_m2")) as world:
        world.start()
        left_turn = world.route_path
    with World(loads_scenario(quiet)) as world:  # the scenario's own route: c00_b1, b1_b2, b2_bw
        st = world.start()
        driver = Follower(left_turn)
        for _ in range(900):  # time enough to wait out a red light at b1
            st = world.step(driver.act(st))
            if st.ego.edge_id == "b1_m2" and st.ego.lane_pos_m > 20.0:
                break
        assert st.ego.edge_id == "b1_m2" and st.ego.on_road
        assert st.route_edges[0] == "b1_m2"


def test_running_down_a_pedestrian_is_a_pedestrian_collision(library):
    sc = load_scenario(library / "pedestrian_crossing.toml")
    sc = sc.replace(traffic=sc.traffic.__class__(vehicles=0), pedestrians=sc.pedestrians.__class__(count=0))
    with World(sc) as world:
        st = world.start()
        driver = Follower(world.route_path)
        hits = []
        for _ in range(400):
            c = driver.act(st)
            if any(a.id == "cross_p0" for a in st.actors):  # once the pedestrian is out: no braking
                c = Control(steer=c.steer, throttle=0.5)
            st = world.step(c)
            hits += [h for h in st.collisions if h.other_id == "cross_p0"]
            if hits:
                break
        assert hits and hits[0].other_kind == "pedestrian"


def test_an_ego_standing_longer_than_sumos_teleport_wait_stays_in_the_world():
    # the benchmark calls an agent blocked after 180 s; SUMO's gridlock teleport (120 s) leaves the ego, which
    # it does not drive, where it is (a background car standing as long would be teleported)
    sc = loads_scenario(BUSY.format(seed=3).replace("vehicles = 40", "vehicles = 0").replace("count = 30", "count = 0")
                        .replace("duration_s = 20", "duration_s = 200"))
    with World(sc) as world:
        st = world.start()
        for _ in range(1500):  # 150 s standing still
            st = world.step(Control(brake=1.0))
        assert st.ego.speed_mps == 0.0 and st.ego.edge_id == "c00_b1"


def test_the_ego_leaving_sumo_is_a_clear_world_error():
    import libsumo

    sc = loads_scenario(BUSY.format(seed=3).replace("vehicles = 40", "vehicles = 0").replace("count = 30", "count = 0"))
    with World(sc) as world:
        world.start()
        world.step(Control(throttle=0.3))
        libsumo.vehicle.remove("ego")  # as an arrival would
        with pytest.raises(WorldError, match="could not place the ego"):
            world.step(Control(throttle=0.3))


def test_an_ego_cutting_a_junction_turn_keeps_its_sumo_route():
    """Town05's g11 left turn: SUMO's internal lane is a chord of the turn, and the ego (its front
    bumper) cuts inside it by more than the mapping tolerance. It must stay on its route's lanes: a free
    re-mapping put it on the crossing straight lanes with their route (g21_g11, g11_g01), where SUMO's
    drivers took it for traffic beside them and drove into it."""
    quiet = BUSY.format(seed=3).replace('"Town01"', '"Town05"').replace("vehicles = 40", "vehicles = 0") \
        .replace("count = 30", "count = 0").replace("jaywalkers = 4", "jaywalkers = 0")
    route = ("g12_g11", "g11_g21")
    with World(loads_scenario(quiet), route=route) as world:
        st = world.start()
        driver = Follower(world.route_path)
        lanes = set()
        for _ in range(900):
            st = world.step(driver.act(st))
            assert set(st.route_edges) <= set(route), (st.time_s, st.ego.edge_id, st.route_edges)
            lanes.add(st.ego.edge_id)
            if st.ego.edge_id == "g11_g21" and st.ego.lane_pos_m > 20.0:
                break
        assert st.ego.edge_id == "g11_g21" and any(e.startswith(":g11_") for e in lanes)


def test_traffic_is_inserted_around_the_ego_not_onto_it():
    """The benchmark's Town10_long_03 rep 0: inserted before the ego stood at its start, a car departed at
    speed just behind that spot and ran into the standing ego 1.2 s in. Standing still for 3 s, it is
    touched by nobody."""
    from langauto.routes import default_route_file, load_routes
    from langauto.runner import RunConfig, scenario_for

    route = next(r for r in load_routes(default_route_file("long")) if r.id == "Town10_long_03")
    with World(scenario_for(route, 0, RunConfig()), route=route.edges, start_s_m=route.start_s_m) as world:
        st = world.start()
        hits = []
        for _ in range(30):
            st = world.step(Control(brake=1.0))
            hits += [c.other_id for c in st.collisions]
        assert not hits and len(st.actors) > 5


def test_a_contact_sumo_reports_counts_only_where_our_boxes_meet():
    """SUMO's ego box bends along its (chord) lane: its reports are checked against our boxes."""
    from sumo_scenarios.geometry import box_points
    from sumo_scenarios.state import Actor
    from sumo_scenarios.sim.world import boxes_bear_out

    ego = box_points(0.0, 0.0, 0.0, 4.9, 2.1)
    beside = Actor("bg1.0", "vehicle", 0.0, 3.2, 0.0, 7.0, 4.5, 1.8)  # the next lane: 1.25 m between boxes
    touching = Actor("bg2.0", "vehicle", 4.0, 0.5, 0.3, 2.0, 4.5, 1.8)
    near = Actor("bg3.0", "vehicle", 0.0, 2.5, 0.0, 7.0, 4.5, 1.8)  # 0.55 m apart: a report inside a step
    assert not boxes_bear_out(ego, beside)
    assert boxes_bear_out(ego, touching) and boxes_bear_out(ego, near)


UNDERPASS = '''
town = "Town03"
seed = 4
duration_s = 40
[ego]
route = ["g11_tun_s", "tun_s_tun_n", "tun_n_g13"]
[traffic]
vehicles = 0
[pedestrians]
count = 0
[[events]]
kind = "blocked_lane"
edge = "ra_w_g02"
pos_m = {pos}
'''


def test_a_car_on_the_avenue_above_the_tunnel_is_no_contact():
    """Town03's tunnel dives 6 m under the avenue: a car broken down right above it (its front bumper 2.3 m past the crossing) is not hit (boxes
    overlap in plan view; our contact test keeps to actors within 3 m of the ego's height)."""
    with World(loads_scenario(UNDERPASS.format(pos=70.4))) as world:
        st = world.start()
        under, hits = False, []
        for _ in range(600):
            st = world.step(Control(throttle=0.4))  # straight north through the tunnel
            hits += [c.other_id for c in st.collisions]
            blocker = next((a for a in st.actors if a.id == "blocker0"), None)
            if blocker is not None and math.hypot(blocker.x_m - st.ego.x_m, blocker.y_m - st.ego.y_m) < 2.0:
                under = True
                assert blocker.z_m - st.ego.z_m > 3.0
            if st.ego.edge_id == "tun_n_g13":
                break
        assert under and hits == [] and st.ego.edge_id == "tun_n_g13"


def test_a_light_stays_ahead_until_the_front_crosses_its_stop_line():
    """SUMO maps the front onto Town04's north terminal turn 1.5 m short of the stop line; the light must
    stay ahead of a car standing there (not passed, not hidden from the agent) until it drives on."""
    sc = loads_scenario('town = "Town04"\nseed = 1\nduration_s = 60\n[ego]\n'
                        'route = ["t12_north_term", "north_term_north_b_on"]\n')
    with World(sc, start_s_m=130.0) as world:
        st = world.start()
        passed, short = [], []
        for _ in range(250):  # up to 3 m/s, then a stop 1.4 m short of the line whatever the light shows
            d, v = st.lights[0].distance_m, st.ego.speed_mps
            target = math.sqrt(max(0.0, 4.0 * (d - 1.4)))
            st = world.step(Control(throttle=0.4) if v < min(target, 3.0) - 0.2 else
                            Control(brake=min(1.0, 0.5 * (v - target) + 0.1)) if v > target else Control())
            passed += st.lights_passed
            if st.ego.speed_mps == 0.0:
                short.append(st.lights[0].distance_m if st.lights else None)
        assert not passed and len(short) > 100
        assert all(s is not None and 0.8 < s < 2.0 for s in short), short[:5]
        assert st.lights[0].tls_id == "north_term"
        for _ in range(30):
            st = world.step(Control(throttle=0.3))
            passed += st.lights_passed
        assert [p.tls_id for p in passed] == ["north_term"]  # once, when it crossed
