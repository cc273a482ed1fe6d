import dataclasses
import random
import re

import pytest

from langauto import language as L
from langauto.instructions import FOLLOW_ROAD, PRESETS, InstructionConfig, Instructor, make_timeline
from langauto.routes import default_route_file, load_routes

pytestmark = pytest.mark.sumo


def all_routes():
    return [r for t in ("tiny", "short", "long") for r in load_routes(default_route_file(t))]


def test_every_family_has_eight_paraphrases_and_ids_cover_0_to_64():
    assert all(len(v) >= 8 for v in L.TEMPLATES.values())
    assert all(len(v) >= 8 for v in L.NOTICES.values()) and all(len(v) >= 8 for v in L.OTHER.values())
    ids = set()
    rng = random.Random(0)
    for fam in L.TEMPLATES:
        slots = {"dir": "left", "x": 12, "road": "road", "hw": "enter", "until": "", "n": "first", "k": 1,
                 "act": "turn left", "option": "LEFT", "act2": "go straight", "option2": "STRAIGHT"}
        needed = set(re.findall(r"{(\w+)}", " ".join(L.TEMPLATES[fam]).lower()))
        use = {k: v for k, v in slots.items() if k in needed or k in ("option", "option2", "k")}
        if fam != "Turn-06":
            use.pop("option2", None)
        iid, text = L.phrase(fam, rng, **use)
        ids.add(iid)
        assert "{" not in text and "[x]" not in text
    assert ids <= set(range(50)) and set(L.NOTICES) == set(range(50, 60)) and set(L.OTHER) == set(range(60, 65))


def test_timelines_use_real_distances_and_no_placeholders():
    for route in all_routes():
        nav, mis = make_timeline(route, PRESETS["langauto"], 0)
        for inst in list(nav) + list(mis.values()):
            assert "[x]" not in inst.text and "{" not in inst.text
            for m in re.finditer(r"(\d+) (?:metres|m)\b", inst.text):
                # a distance instruction is given exactly that far before its manoeuvre (or is a stretch length)
                assert 2 <= int(m.group(1)) <= 1200
        assert all(a.start_s_m <= b.start_s_m for a, b in zip(nav, nav[1:]))


def test_distance_is_the_true_distance_to_the_manoeuvre():
    hits = 0
    for route in all_routes():
        nav, _ = make_timeline(route, InstructionConfig(distance_prob=1.0), 0)
        for inst in nav:
            m = re.search(r"(\d+) (?:metres|m)\b", inst.text)
            if m and inst.family.startswith("Turn") and inst.family.endswith("d"):
                turn = min((t for t in route.manoeuvres if t.is_turn and t.start_s_m >= inst.start_s_m - 0.5),
                           key=lambda t: t.start_s_m)
                assert turn.start_s_m - inst.start_s_m == pytest.approx(int(m.group(1)), abs=0.6)
                hits += 1
    assert hits > 10


def test_no_mislead_preset_and_misleading_reasons():
    route = load_routes(default_route_file("long"))[0]
    _, none = make_timeline(route, PRESETS["no_mislead"], 0)
    assert none == {}
    _, many = make_timeline(route, InstructionConfig(misleading_prob=1.0), 0)
    assert many and all(m.misleading and m.reason for m in many.values())


def test_timeline_is_deterministic():
    route = load_routes(default_route_file("short"))[3]
    assert make_timeline(route, PRESETS["langauto"], 7) == make_timeline(route, PRESETS["langauto"], 7)
    assert make_timeline(route, PRESETS["langauto"], 7) != make_timeline(route, PRESETS["langauto"], 8)


def test_instructor_starts_then_follows_progress_and_opens_misleading_windows():
    route = load_routes(default_route_file("long"))[0]
    cfg = InstructionConfig(misleading_prob=1.0)
    ins = Instructor(route, cfg, 0)
    first = ins.step(0, route.start_s_m, None)
    assert first.id == 60 and not first.misleading  # "start driving"
    assert ins.step(cfg.start_steps - 1, route.start_s_m, None).id == 60  # held for the first 64 steps
    target = ins.timeline[0].start_s_m
    k = cfg.start_steps + 5
    shown = ins.step(k, target, None)
    assert shown.misleading and shown.misleading_index == 0
    after = ins.step(k + cfg.misleading_steps, target, None)
    assert not after.misleading and after.text == ins.timeline[0].text


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="misleading_prob"):
        InstructionConfig(misleading_prob=1.5)
    with pytest.raises(ValueError, match="unknown instruction keys"):
        InstructionConfig.from_dict({"misleading": 0.1})


def test_close_turns_become_one_two_step_instruction():
    two_step = [t for r in all_routes() for t in make_timeline(r, PRESETS["langauto"], 0)[0] if t.family == "Turn-06"]
    assert two_step and all(25 <= t.id <= 33 for t in two_step)
    assert all(", then " in t.text or " then " in t.text or "after" in t.text.lower() for t in two_step)


def test_the_start_instruction_never_hides_a_manoeuvre_that_is_due():
    # Town07_tiny_01 leaves a farm drive into a T-junction 7.5 m from its start: the turn is due at once
    routes = {r.id: r for r in load_routes(default_route_file("tiny"))}
    cfg = PRESETS["langauto"]
    for rid in ("Town07_tiny_01", "Town02_tiny_00"):
        route = routes[rid]
        first = next(m for m in route.manoeuvres if m.option != "LANEFOLLOW")
        assert first.start_s_m - route.start_s_m < cfg.lead_m
        ins = Instructor(route, dataclasses.replace(cfg, misleading_prob=0.0), 0)
        shown = ins.step(0, route.start_s_m, None)
        assert shown.nav_index == 0 and shown.id != 60 and shown.text == ins.timeline[0].text
    # a route whose first instruction is not due yet (or only says "follow the road") starts as LMDrive's
    held = 0
    for route in routes.values():
        ins = Instructor(route, dataclasses.replace(cfg, misleading_prob=0.0), 0)
        due = [t for t in ins.timeline if t.start_s_m <= route.start_s_m + 1.0]
        if not due or all(t.family in FOLLOW_ROAD for t in due):
            assert ins.step(0, route.start_s_m, None).id == 60
            assert ins.step(cfg.start_steps - 1, route.start_s_m + 1.0, None).id == 60
            held += 1
    assert held >= 8  # most routes keep the 64 steps of "start driving"


def test_frequency_below_one_drops_instructions_and_above_one_adds_reminders():
    with pytest.raises(ValueError, match="frequency must lie in"):
        InstructionConfig(frequency=5.0)
    base, half, double = (InstructionConfig(frequency=f) for f in (1.0, 0.5, 2.0))
    n = {"base": 0, "half": 0, "double": 0}
    for route in all_routes():
        nav, mis = make_timeline(route, base, 0)
        n["base"] += len(nav)
        n["half"] += len(make_timeline(route, half, 0)[0])
        nav2, mis2 = make_timeline(route, double, 0)
        n["double"] += len(nav2)
        assert [i for i in nav2 if not i.reminder] == list(nav)  # the same instructions, given again
        assert sorted(m.text for m in mis2.values()) == sorted(m.text for m in mis.values())  # as many misleads
        for first in nav:  # each one's reminder comes after it, before the next one is given, and asks the same
            again = [i for i in nav2 if i.reminder and i.end_s_m == first.end_s_m and i.start_s_m >= first.start_s_m]
            assert len(again) >= 1
            assert all(i.family.rstrip("d")[:4] == first.family.rstrip("d")[:4] for i in again)
            for i in again:
                m = re.search(r"(\d+) (?:metres|m)\b", i.text)
                if m and i.family.startswith("Turn") and i.family.endswith("d"):  # the true distance again
                    turn = min((t for t in route.manoeuvres if t.is_turn and t.start_s_m >= i.start_s_m - 0.5),
                               key=lambda t: t.start_s_m)
                    assert turn.start_s_m - i.start_s_m == pytest.approx(int(m.group(1)), abs=0.6)
    assert n["half"] < 0.7 * n["base"] and n["double"] == 2 * n["base"]
