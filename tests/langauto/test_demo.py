import pytest

from langauto.demo import DEMO_SCENARIO, run_demo
from sumo_scenarios import load_scenario

pytestmark = pytest.mark.sumo


def test_lane_follower_drives_the_demo_route_cleanly():
    sc = load_scenario(DEMO_SCENARIO)
    summary = run_demo(sc)
    assert summary.distance_m > 100.0
    assert summary.route_progress_m > 100.0
    assert summary.off_road_s == 0.0
    assert summary.collisions.get("static", 0) == 0
    assert summary.lights_passed >= 1 and summary.red_lights == 0
    assert summary.events.get("jaywalker") == 3
    assert summary.max_actors_near > 3


def test_demo_is_deterministic():
    sc = load_scenario(DEMO_SCENARIO).replace(duration_s=20.0)
    assert run_demo(sc) == run_demo(sc)
