import pytest

from langauto.demo import DEMO_SCENARIO, run_demo
from sumo_scenarios import load_scenario

pytestmark = pytest.mark.sumo


def test_the_expert_drives_the_demo_route_cleanly():
    sc = load_scenario(DEMO_SCENARIO)
    summary = run_demo(sc, agent="expert")
    assert summary.distance_m > 100.0
    assert summary.route_progress_m > 100.0
    assert summary.off_road_s == 0.0
    assert summary.collisions == {}
    assert summary.red_lights == 0
    assert summary.events.get("jaywalker") == 3
    assert summary.max_actors_near > 3


def test_the_demo_drives_the_baseline_through_the_rollout_deterministically():
    sc = load_scenario(DEMO_SCENARIO).replace(duration_s=20.0)
    first = run_demo(sc)
    assert first == run_demo(sc)
    # the blind baseline keeps its 5 m/s from a standing start: about 90 m in 20 s, on the road all the way
    assert 70.0 < first.distance_m < 100.0 and first.off_road_s == 0.0 and first.duration_s == pytest.approx(20.0)
