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


@pytest.mark.slow
def test_no_walker_the_traffic_inserts_appears_beside_the_ego():
    """Replacement walkers start SPAWN_CLEAR_M or more from the ego: SUMO starts a new walker at the end of its first
    sidewalk, a junction's corner, where one appeared 3 m from a turning ego and walked into it."""
    import math

    from sumo_scenarios.sim.traffic import SPAWN_CLEAR_M

    sc = loads_scenario('town = "Town02"\nseed = 2\nduration_s = 300\n[traffic]\nvehicles = 30\n'
                        '[pedestrians]\ncount = 40\n')
    with World(sc, actor_radius_m=80.0) as world:
        state = world.start()
        seen = {a.id for a in state.actors}
        first_m = {}  # replacement walker id -> its distance from the ego when first seen
        for _ in range(3000):
            state = world.step(Control(brake=1.0))
            e = state.ego
            for a in state.actors:
                if a.id not in seen:
                    seen.add(a.id)
                    if a.id.startswith("ped") and a.id.split(".")[-1] != "0":  # a replacement (slot.generation)
                        first_m[a.id] = math.hypot(a.x_m - e.x_m, a.y_m - e.y_m)
        assert len(first_m) >= 5  # the check saw replacements arrive
        assert min(first_m.values()) >= SPAWN_CLEAR_M - 1.0, sorted(first_m.items(), key=lambda kv: kv[1])[:3]
