import pytest

from sumo_scenarios.scenario import (BlockedLane, CutIn, LeaderBrake, RedLightRunner, ScenarioError, SuddenCrossing,
                                     load_scenario, loads_scenario)

GOOD = '''
town = "Town01"
seed = 3
duration_s = 30
weather = "WetNoon"
[ego]
route = ["c00_b1", "b1_b2"]
[traffic]
vehicles = 10
mix = { car = 0.9, bicycle = 0.1 }
[pedestrians]
count = 5
jaywalkers = 1
[[events]]
kind = "sudden_crossing"
edge = "b1_b2"
pos_m = 40
'''

# (file text, the field the error must name, a phrase of what was expected)
BROKEN = {
    "unknown_top_key": ('town = "Town01"\nspeed = 3\n', "speed", "unknown key"),
    "unknown_nested_key": ('town = "Town01"\n[traffic]\ncars = 3\n', "traffic.cars", "unknown key"),
    "wrong_type_seed": ('town = "Town01"\nseed = "one"\n', "seed", "an integer"),
    "bool_is_not_int": ('town = "Town01"\nseed = true\n', "seed", "an integer"),
    "float_seed": ('town = "Town01"\nseed = 1.5\n', "seed", "an integer"),
    "unknown_town": ('town = "Town09"\n', "town", "one of Town01"),
    "no_map": ('seed = 1\n', "town", "required"),
    "both_maps": ('town = "Town01"\nnet = "x.net.xml"\n', "net", "not both"),
    "bad_net_suffix": ('net = "x.osm"\n', "net", ".net.xml or .xodr"),
    "zero_duration": ('town = "Town01"\nduration_s = 0\n', "duration_s", "positive duration"),
    "negative_duration": ('town = "Town01"\nduration_s = -5\n', "duration_s", "positive duration"),
    "duration_string": ('town = "Town01"\nduration_s = "60"\n', "duration_s", "a finite number"),
    "unknown_weather": ('town = "Town01"\nweather = "Sunny"\n', "weather", "one of ClearNoon"),
    "negative_vehicles": ('town = "Town01"\n[traffic]\nvehicles = -1\n', "traffic.vehicles", "an integer in [0, 2000]"),
    "mix_unknown_class": ('town = "Town01"\n[traffic]\nmix = { tank = 1.0 }\n', "traffic.mix.tank", "one of car"),
    "mix_not_numbers": ('town = "Town01"\n[traffic]\nmix = { car = "a" }\n', "traffic.mix.car", "a finite number"),
    "mix_zero": ('town = "Town01"\n[traffic]\nmix = { car = 0.0 }\n', "traffic.mix", "positive sum"),
    "ego_route_not_list": ('town = "Town01"\n[ego]\nroute = "c00_b1"\n', "ego.route", "a list of strings"),
    "ego_not_table": ('town = "Town01"\nego = 3\n', "ego", "a table"),
    "events_not_array": ('town = "Town01"\nevents = 3\n', "events", "array of tables"),
    "event_without_kind": ('town = "Town01"\n[[events]]\nedge = "c00_b1"\n', "events[0].kind", "one of"),
    "event_unknown_kind": ('town = "Town01"\n[[events]]\nkind = "meteor"\n', "events[0].kind", "one of"),
    "event_missing_field": ('town = "Town01"\n[[events]]\nkind = "blocked_lane"\nedge = "c00_b1"\n',
                            "events[0].pos_m", "required"),
    "event_unknown_field": ('town = "Town01"\n[[events]]\nkind = "leader_brake"\ngap = 3\n', "events[0].gap",
                            "unknown key"),
    "event_bad_actor": ('town = "Town01"\n[[events]]\nkind = "sudden_crossing"\nedge = "c00_b1"\npos_m = 3\n'
                        'actor = "horse"\n', "events[0].actor", "'pedestrian' or 'cyclist'"),
    "event_negative": ('town = "Town01"\n[[events]]\nkind = "leader_brake"\ngap_m = -3\n', "events[0].gap_m",
                       "a number in (0, 200] m"),
    "second_event_bad": ('town = "Town01"\n[[events]]\nkind = "leader_brake"\n[[events]]\nkind = "cut_in"\n',
                         "events[1].edge", "required"),
    "toml_syntax": ('town = "Town01\n', "<syntax>", "valid TOML"),
    "nan_duration": ('town = "Town01"\nduration_s = nan\n', "duration_s", "a finite number"),
    "inf_position": ('town = "Town01"\n[[events]]\nkind = "blocked_lane"\nedge = "c00_b1"\npos_m = inf\n',
                     "events[0].pos_m", "a finite number"),
    "empty_mix": ('town = "Town01"\n[traffic]\nmix = {}\n', "traffic.mix", "positive sum"),
}


def test_good_scenario_loads():
    sc = loads_scenario(GOOD, "good.toml")
    assert sc.town == "Town01" and sc.seed == 3 and sc.duration_s == 30.0
    assert sc.ego.route == ("c00_b1", "b1_b2")
    assert sc.traffic.mix == {"car": 0.9, "bicycle": 0.1}
    assert sc.events == (SuddenCrossing(edge="b1_b2", pos_m=40.0),)
    assert sc.name == "good"


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_file_names_file_field_and_expectation(case, tmp_path):
    text, field, expected = BROKEN[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, check_net=False)
    msg = str(info.value)
    assert str(path) in msg and f"'{field}'" in msg and expected in msg, msg
    assert info.value.field == field


@pytest.mark.sumo
@pytest.mark.parametrize("text,field", [
    (GOOD.replace('pos_m = 40', 'pos_m = 40').replace('edge = "b1_b2"', 'edge = "nowhere"'), "events[0].edge"),
    (GOOD.replace('route = ["c00_b1", "b1_b2"]', 'route = ["c00_b1", "zz"]'), "ego.route[1]"),
    (GOOD.replace('route = ["c00_b1", "b1_b2"]', 'route = ["c00_b1", "t1_t2"]'), "ego.route[1]"),
    (GOOD.replace('pos_m = 40', 'pos_m = 4000'), "events[0].pos_m"),
    (GOOD + '[[events]]\nkind = "blocked_lane"\nedge = "b1_b2"\npos_m = 5\nlane = 0\n', "events[1].lane"),
    (GOOD + '[[events]]\nkind = "red_light_runner"\nedge = "b1_c00"\n', "events[1].edge"),
    (GOOD + '[[events]]\nkind = "cut_in"\nedge = "b1_b2"\n', "events[1].edge"),
])
def test_what_the_network_lacks_is_named(text, field, tmp_path):
    """Unknown edges, broken routes, positions past the edge, a sidewalk as lane, a runner far from any
    light, a cut-in on a one-lane road."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == field and str(path) in str(info.value)


@pytest.mark.sumo
def test_a_broken_net_file_is_a_scenario_error(tmp_path):
    (tmp_path / "bad.net.xml").write_text("<net><edge id='x'/></net>")
    (tmp_path / "s.toml").write_text('net = "bad.net.xml"\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "s.toml")
    assert info.value.field == "net" and "a network that loads" in str(info.value)


def test_missing_file_is_a_scenario_error(tmp_path):
    with pytest.raises(ScenarioError, match="readable TOML file"):
        load_scenario(tmp_path / "absent.toml")


@pytest.mark.sumo
def test_library_has_every_event_kind_and_all_load(library):
    kinds = set()
    for path in sorted(library.glob("*.toml")):
        sc = load_scenario(path)
        kinds |= {type(e) for e in sc.events}
    assert kinds == {SuddenCrossing, RedLightRunner, LeaderBrake, BlockedLane, CutIn}


def test_relative_net_path_is_resolved_against_the_file(tmp_path):
    (tmp_path / "s.toml").write_text('net = "maps/x.net.xml"\n')
    sc = load_scenario(tmp_path / "s.toml", check_net=False)
    assert sc.net == str((tmp_path / "maps" / "x.net.xml").resolve())


# ------------------------------------------------------------------ limits, events that cannot fire, defaults
# (file text, field, phrase): outside the documented range, before any network is read
OUT_OF_RANGE = {
    "vehicles_huge": ('town = "Town01"\n[traffic]\nvehicles = 1000000000000\n', "traffic.vehicles", "[0, 2000]"),
    "pedestrians_huge": ('town = "Town01"\n[pedestrians]\ncount = 1000000000\n', "pedestrians.count", "[0, 2000]"),
    "density_huge": ('town = "Town01"\n[traffic]\ndensity_per_km = 1e6\n', "traffic.density_per_km", "per lane-km"),
    "start_speed_huge": ('town = "Town01"\n[ego]\nstart_speed_mps = 1e6\n', "ego.start_speed_mps", "[0, 35] m/s"),
    "duration_huge": ('town = "Town01"\nduration_s = 1e12\n', "duration_s", "(0, 3600] s"),
    "min_route_huge": ('town = "Town01"\n[ego]\nmin_route_m = 1e9\n', "ego.min_route_m", "(0, 20000] m"),
    "gap_huge": ('town = "Town01"\n[[events]]\nkind = "leader_brake"\ngap_m = 100000\n', "events[0].gap_m", "(0, 200]"),
    "walker_too_fast": ('town = "Town01"\n[[events]]\nkind = "sudden_crossing"\nedge = "b1_b2"\npos_m = 3\n'
                        'speed_mps = 9\n', "events[0].speed_mps", "pedestrian's speed"),
    "decel_huge": ('town = "Town01"\n[[events]]\nkind = "leader_brake"\ndecel_mps2 = 50\n', "events[0].decel_mps2",
                   "(0, 9]"),
    "lane_negative": ('town = "Town01"\n[[events]]\nkind = "blocked_lane"\nedge = "b1_b2"\npos_m = 3\nlane = -2\n',
                      "events[0].lane", "[-1, 15]"),
    "seed_negative": ('town = "Town01"\nseed = -1\n', "seed", "[0, 2147483647]"),
}


@pytest.mark.parametrize("case", sorted(OUT_OF_RANGE))
def test_out_of_range_names_field_value_and_range(case):
    text, field, phrase = OUT_OF_RANGE[case]
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, f"{case}.toml")
    assert info.value.field == field and phrase in str(info.value), str(info.value)
    assert "got " in str(info.value)


def test_limits_cover_every_numeric_field():
    import dataclasses as dc
    import typing

    from sumo_scenarios.scenario import EVENT_KINDS, LIMITS, EgoSpec, PedestrianSpec, TrafficSpec

    want = {"seed", "duration_s"}
    for section, cls in (("ego", EgoSpec), ("traffic", TrafficSpec), ("pedestrians", PedestrianSpec),
                         *EVENT_KINDS.items()):
        hints = typing.get_type_hints(cls)
        want |= {f"{section}.{f.name}" for f in dc.fields(cls) if hints[f.name] in (int, float)}
    assert want == set(LIMITS)


@pytest.mark.sumo
@pytest.mark.parametrize("text,field,phrase", [
    (GOOD.replace("vehicles = 10", "vehicles = 1500"), "traffic.vehicles", "lane-km"),
    ('town = "Town01"\n[ego]\nmin_route_m = 15000\n', "ego.min_route_m", "longest route"),
    (GOOD.replace("pos_m = 40", "pos_m = 40\ntrigger_distance_m = 5").replace('"b1_b2"\npos', '"m3_m4"\npos'),
     "events[0].trigger_distance_m", "comes within"),
    (GOOD + '[[events]]\nkind = "leader_brake"\ntrigger_time_s = 30\n', "events[1].trigger_time_s", "before the run"),
    ('town = "Town01"\n[ego]\nroute = ["b2_bw"]\n[[events]]\nkind = "leader_brake"\ngap_m = 90\n', "events[0].gap_m",
     "route is"),
    ('town = "Town05"\nduration_s = 30\n[ego]\nroute = ["g01_g11", "g11_g21", "g21_g31"]\n[[events]]\n'
     'kind = "cut_in"\nedge = "g11_g21"\npos_m = 200\n', "events[0].pos_m", "less ahead_m"),
    ('town = "Town05"\nduration_s = 1\n[ego]\nroute = ["g01_g11", "g11_g21", "g21_g31"]\n[[events]]\n'
     'kind = "red_light_runner"\nedge = "g12_g11"\ntrigger_distance_m = 45\n[[events]]\nkind = "cut_in"\n'
     'edge = "g21_g31"\n', "events[1].pos_m", "top speed"),
])
def test_what_can_never_happen_is_an_error(text, field, phrase, tmp_path):
    """Counts beyond what the network holds, routes it cannot give, events the ego can never trigger."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == field, str(info.value)
    assert phrase is None or phrase in str(info.value), str(info.value)


@pytest.mark.sumo
def test_what_depends_on_driving_is_a_warning(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(GOOD.replace("duration_s = 30", "duration_s = 10"))
    sc = load_scenario(path)
    assert any("may not fire" in w and "events[0].pos_m" in w for w in sc.warnings), sc.warnings


@pytest.mark.sumo
@pytest.mark.parametrize("town", ["Town01", "Town02", "Town03", "Town04", "Town05", "Town06", "Town07", "Town10"])
def test_blocked_lane_default_lane_is_valid_in_every_town(town, tmp_path):
    from towns import resolve_net
    from towns.netfile import edge_infos

    edge = next(e for e in edge_infos(resolve_net(town).net) if e.driving_lanes and e.length_m > 30)
    path = tmp_path / "s.toml"
    path.write_text(f'town = "{town}"\n[ego]\nroute = ["{edge.id}"]\n[[events]]\nkind = "blocked_lane"\n'
                    f'edge = "{edge.id}"\npos_m = 10\n[[events]]\nkind = "leader_brake"\ngap_m = 5\n'
                    f'trigger_time_s = 1\n')
    sc = load_scenario(path)
    assert sc.events[0].lane == min(edge.driving_lane_indices)


@pytest.mark.sumo
def test_no_pedestrians_on_a_net_without_sidewalks(tmp_path):
    from towns.compile import run_tool

    run_tool("netgenerate", ["--grid", "--grid.number", "3", "--grid.length", "100", "--output-file", "g.net.xml"],
             tmp_path)
    (tmp_path / "s.toml").write_text('net = "g.net.xml"\n[pedestrians]\ncount = 20\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "s.toml")
    assert info.value.field == "pedestrians.count" and "without sidewalks" in str(info.value)
