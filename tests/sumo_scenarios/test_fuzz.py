"""Whatever the input, the loader answers with a Scenario or a ScenarioError, never a deep traceback."""

import tomllib

from hypothesis import given, settings, strategies as st

from sumo_scenarios.scenario import EVENT_KINDS, TOP_KEYS, Scenario, ScenarioError, loads_scenario, parse_scenario

from tests.sumo_scenarios.test_scenario import GOOD

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                    st.text(max_size=12), st.sampled_from(["Town01", "Town05", "ClearNoon", "c00_b1", "x.net.xml"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=12)
keys = st.one_of(st.sampled_from(TOP_KEYS), st.text(max_size=10))
section_keys = st.sampled_from(["route", "min_route_m", "vehicles", "mix", "count", "jaywalkers", "kind", "edge",
                                "pos_m", "actor", "gap_m", "lane", "trigger_distance_m", "speed_mps", "bogus"])
sections = st.dictionaries(section_keys, values, max_size=5)
events = st.lists(st.one_of(sections, st.builds(lambda k, d: {**d, "kind": k}, st.sampled_from(list(EVENT_KINDS)),
                                                sections), values), max_size=3)
documents = st.fixed_dictionaries({}, optional={"town": st.one_of(st.just("Town01"), values),
                                                "seed": values, "duration_s": values, "weather": values,
                                                "ego": st.one_of(sections, values), "traffic": st.one_of(sections, values),
                                                "pedestrians": st.one_of(sections, values), "events": events,
                                                "net": values}) | st.dictionaries(keys, values, max_size=6)


def _answers(fn, *args):
    try:
        result = fn(*args)
    except ScenarioError as exc:
        assert exc.field and exc.expected and exc.source in str(exc)
        return
    assert isinstance(result, Scenario)


@settings(max_examples=600, deadline=None, derandomize=True)
@given(documents)
def test_any_document_gets_a_scenario_or_a_clear_error(doc):
    _answers(parse_scenario, doc, "fuzz.toml")


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.integers(0, len(GOOD) - 1), st.integers(0, 12), st.text(max_size=6))
def test_any_edit_of_a_good_file_gets_an_answer(pos, cut, insert):
    _answers(loads_scenario, GOOD[:pos] + insert + GOOD[pos + cut:], "edited.toml")


def test_good_file_parses_as_toml():
    assert tomllib.loads(GOOD)["town"] == "Town01"
