"""Background traffic keeps the scenario's counts for the whole run."""

import pytest

from sumo_scenarios import Control, loads_scenario
from sumo_scenarios.sim import World

pytestmark = pytest.mark.sumo


def test_vehicle_and_pedestrian_counts_hold():
    sc = loads_scenario('town = "Town02"\nseed = 4\nduration_s = 120\n[traffic]\nvehicles = 25\n'
                        '[pedestrians]\ncount = 15\n')
    with World(sc) as world:
        world.start()
        seen = []
        for step in range(1, 1201):
            world.step(Control(brake=1.0))  # the ego waits where it spawned
            if step % 200 == 0:
                seen.append(world.traffic.counts())
        for c in seen:
            assert c["vehicles"] + c["waiting"] == 25
            assert c["pedestrians"] == 15
        assert all(c["vehicles"] >= 20 for c in seen)  # most are driving, not stuck waiting


def test_density_sets_the_count_from_lane_km():
    from sumo_scenarios.demand import vehicle_count

    sc = loads_scenario('town = "Town02"\n[traffic]\ndensity_per_km = 10\n')
    assert vehicle_count(sc, lane_km=2.2) == 22
