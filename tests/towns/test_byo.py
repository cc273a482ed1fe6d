"""Bring your own map: a netgenerate grid and an OpenDRIVE file work wherever a town name does."""

import json

import pytest

from langauto.cli import main as cli
from towns import resolve_net
from towns.compile import run_tool
from towns.netfile import net_stats

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory):
    d = tmp_path_factory.mktemp("byo")
    run_tool("netgenerate", ["--grid", "--grid.number", "4", "--grid.length", "120", "--default.lanenumber", "2",
                             "--tls.guess", "true", "--output-file", "grid.net.xml"], d)
    return d / "grid.net.xml"


def test_netgenerate_grid_resolves_and_measures(grid_net):
    files = resolve_net(str(grid_net))
    stats = net_stats(files.net)
    assert stats.intersections == 12  # 4 x 4 grid: 4 crosses and 8 T-junctions
    assert stats.max_lanes_per_direction == 2
    assert stats.extent_x_m == pytest.approx(360, abs=1)


def test_opendrive_is_converted(grid_net, tmp_path):
    xodr = tmp_path / "grid.xodr"
    run_tool("netconvert", ["--sumo-net-file", str(grid_net), "--opendrive-output", str(xodr)], tmp_path)
    files = resolve_net(str(xodr))
    assert files.net.exists() and files.net.name == "grid.net.xml"
    assert net_stats(files.net).intersections == 12


def test_stats_cli_on_own_net(grid_net, capsys):
    assert cli(["towns", "stats", "--json", "--net", str(grid_net)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["carla"] is None and rows[0]["ours"]["intersections"] == 12


def test_world_runs_on_own_net(grid_net):
    from sumo_scenarios import Control, loads_scenario
    from sumo_scenarios.sim import World

    sc = loads_scenario(f'net = "{grid_net}"\nseed = 2\nduration_s = 5\n[traffic]\nvehicles = 10\n')
    with World(sc) as world:
        st = world.start()
        for _ in range(20):
            st = world.step(Control(throttle=0.5))
        assert st.ego.speed_mps > 1.0 and st.ego.on_road


def test_missing_files_are_clear_errors(tmp_path):
    from towns import BuildError

    with pytest.raises(BuildError, match="no such network file"):
        resolve_net(str(tmp_path / "nope.net.xml"))
    with pytest.raises(BuildError, match="no such OpenDRIVE file"):
        resolve_net(str(tmp_path / "nope.xodr"))
