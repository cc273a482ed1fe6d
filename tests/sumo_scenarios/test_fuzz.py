"""Whatever the input, the loader answers with a Scenario or a ScenarioError, never a deep traceback."""

import tomllib

import pytest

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


@pytest.mark.slow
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


# ------------------------------------------------------------------ byte level: what a file on disk can hold
@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.binary(max_size=300))
def test_any_bytes_get_an_answer(data):
    _answers(loads_scenario, data, "bytes.toml")


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, len(GOOD)), st.binary(min_size=1, max_size=8))
def test_good_file_with_bytes_spliced_in_gets_an_answer(pos, blob):
    raw = GOOD.encode()
    _answers(loads_scenario, raw[:pos] + blob + raw[pos:], "spliced.toml")


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.sampled_from(["latin-1", "utf-16", "utf-16-le", "utf-32", "cp1252", "shift_jis"]),
       st.text(alphabet="éüßøñçÆ日本", min_size=1, max_size=5))
def test_wrong_encodings_get_a_clear_error(encoding, word):
    data = (GOOD + f'name = "{word}"\n').encode(encoding, errors="replace")
    _answers(loads_scenario, data, "encoded.toml")


@settings(max_examples=80, deadline=None, derandomize=True)
@given(st.integers(1, 20000), st.sampled_from(["[", "{a = ", "[{a = "]), st.booleans())
def test_deep_nesting_gets_an_answer_not_a_recursion_error(depth, opener, closed):
    closer = {"[": "]", "{a = ": "}", "[{a = ": "}]"}[opener]
    text = "town = " + opener * depth + "1" + (closer * depth if closed else "") + "\n"
    _answers(loads_scenario, text, "deep.toml")


def test_huge_file_is_refused_before_parsing(tmp_path):
    from sumo_scenarios.scenario import load_scenario

    path = tmp_path / "huge.toml"
    path.write_bytes(b'town = "Town01"\n' + b"#" * (3 << 20))
    try:
        load_scenario(path, check_net=False)
    except ScenarioError as exc:
        assert exc.field == "<file>" and "at most 1 MiB" in str(exc)
    else:
        raise AssertionError("a 3 MiB scenario file was accepted")


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.binary(max_size=200))
def test_any_file_on_disk_gets_an_answer(tmp_path_factory, data):
    from sumo_scenarios.scenario import load_scenario

    path = tmp_path_factory.mktemp("f") / "x.toml"
    path.write_bytes(data)
    _answers(load_scenario, path, False)
