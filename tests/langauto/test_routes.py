import json
import re

import pytest

from langauto.routes import (DEFAULT_COUNTS, HOLDOUT_TOWN, TIERS, Route, default_route_file, generate, load_routes,
                             manoeuvres, save_routes, training_routes)
from sumo_scenarios.weather import HELD_OUT
from towns import TOWN_NAMES, build_town
from towns.routing import plan_route

pytestmark = pytest.mark.sumo


def test_committed_benchmark_files_have_langauto_counts_and_tiers():
    for tier, (lo, hi) in TIERS.items():
        routes = load_routes(default_route_file(tier))
        assert len(routes) == DEFAULT_COUNTS[tier] * len(TOWN_NAMES)
        for town in TOWN_NAMES:
            assert sum(r.town == town for r in routes) == DEFAULT_COUNTS[tier]
        assert all(lo <= r.length_m < hi for r in routes)
        assert all(any(m.option != "LANEFOLLOW" for m in r.manoeuvres) for r in routes)


def test_committed_files_are_what_the_generator_makes():
    """The files stay comparable between versions: regenerating gives the same routes."""
    fresh = generate("Town02", "tiny", 2, 0)
    committed = [r for r in load_routes(default_route_file("tiny")) if r.town == "Town02"]
    assert [r.as_dict() for r in fresh] == [r.as_dict() for r in committed]


@pytest.mark.slow
def test_no_route_turns_around():
    """LangAuto's routes have no U-turn: a dead end's turnaround ('t' connection) is refused by the generator.

    Town06 and Town07 long routes took dead-end U-turns before the rule (lot375_s, farm_gate0102, farm_r00);
    their regenerated routes are the committed ones.
    """
    for tier in TIERS:
        for r in load_routes(default_route_file(tier)):
            steps = plan_route(build_town(r.town).net, r.edges).steps
            assert not [st.node_id for st in steps if st.kind == "junction" and st.direction == "t"], r.id
    for town in ("Town06", "Town07"):
        fresh = generate(town, "long", DEFAULT_COUNTS["long"], 0)
        committed = [r for r in load_routes(default_route_file("long")) if r.town == town]
        assert [r.as_dict() for r in fresh] == [r.as_dict() for r in committed]


def test_same_seed_same_routes_other_seed_other_routes():
    a, b, c = generate("Town03", "short", 2, 4), generate("Town03", "short", 2, 4), generate("Town03", "short", 2, 5)
    assert [r.edges for r in a] == [r.edges for r in b] and [r.edges for r in a] != [r.edges for r in c]


def test_road_options_come_from_the_network():
    net = build_town("Town05").net
    # west along the avenue, left at the g11 lights, needs the leftmost of three lanes first
    mans = manoeuvres(net, ("g01_g11", "g11_g12"))
    options = [m.option for m in mans if m.option != "LANEFOLLOW"]
    assert options == ["CHANGELANELEFT", "LEFT"]
    turn = next(m for m in mans if m.option == "LEFT")
    assert turn.junction == "traffic_light" and turn.node_id == "g11"
    t01 = manoeuvres(build_town("Town01").net, ("c00_b1", "b1_m2"))
    assert [(m.option, m.junction) for m in t01 if m.is_turn] == [("LEFT", "traffic_light")]


def test_roundabout_exit_numbers():
    net = build_town("Town03").net
    # from the south arm: east arm is the first exit, north the second, west the third
    for exit_node, number in (("g32", 1), ("g23", 2), ("g02", 3)):
        from towns.routing import shortest_path

        edges = shortest_path(net, "g21_ra_s", [e for e in ("ra_e_g32", "ra_n_g23", "ra_w_g02")
                                                if e.endswith(exit_node)][0])[0]
        ring = [m for m in manoeuvres(net, edges) if m.junction == "roundabout"]
        assert len(ring) == 1 and ring[0].exit_number == number, edges


def test_highway_ramps_are_named():
    routes = generate("Town06", "long", 4, 0)
    kinds = {m.junction for r in routes for m in r.manoeuvres}
    assert kinds & {"highway_entry", "highway_exit"}


def test_plan_route_is_continuous_and_one_metre():
    plan = plan_route(build_town("Town05").net, ("g01_g11", "g11_g12", "g12_g22"))
    import numpy as np

    xy = plan.centreline.xy
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert steps.max() < 1.01 and plan.length_m == pytest.approx(np.sum(steps), rel=1e-3)  # chords of curves
    assert plan.steps[0].start_s_m == 0.0 and plan.steps[-1].end_s_m == pytest.approx(plan.length_m, abs=1.0)
    assert all(a.end_s_m == pytest.approx(b.start_s_m) for a, b in zip(plan.steps, plan.steps[1:]))


def test_training_split_weathers_and_town05_holdout():
    train = training_routes(("Town01", "Town05"), 1, 0, "train")
    assert {r.town for r in train} == {"Town01"} and not any(r.weather in HELD_OUT for r in train)
    val = training_routes(("Town01",), 1, 0, "val")
    assert {r.town for r in val} == {"Town01"}
    with_05 = training_routes(("Town05",), 1, 0, "train", holdout_town05=False)
    assert {r.town for r in with_05} == {HOLDOUT_TOWN}


def test_route_files_round_trip_and_reject_bad_entries(tmp_path):
    routes = generate("Town10", "tiny", 1, 0)
    path = save_routes(routes, tmp_path / "r.json")
    assert load_routes(path) == routes
    data = json.loads(path.read_text())
    data[0]["colour"] = "red"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=re.escape("unknown keys ['colour']")):
        load_routes(path)
    data[0].pop("colour")
    data[0]["weather"] = "Sunny"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="unknown weather"):
        load_routes(path)
    data[0]["weather"] = routes[0].weather
    for town, message in (("Town99", "Town99' is neither a town"), ("gone.net.xml", "gone.net.xml")):
        data[0]["town"] = town  # named when the file is read, not failed route by route
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=rf"r.json: route {routes[0].id}: town: .*{re.escape(message)}"):
            load_routes(path)
    path.write_text('[{"id": "a", "start_s_m": 1' + "0" * 5000 + "}]")
    with pytest.raises(ValueError, match=r"r.json: not a route file: .*digits"):
        load_routes(path)
    assert isinstance(routes[0], Route)
