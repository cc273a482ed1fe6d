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
    "negative_vehicles": ('town = "Town01"\n[traffic]\nvehicles = -1\n', "traffic.vehicles", ">= 0"),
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
                       "positive"),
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
