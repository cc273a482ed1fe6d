import xml.etree.ElementTree as ET

import pytest

from towns import TOWN_NAMES, BuildError, build_town, resolve_net, town_spec
from towns.carla import CARLA, check, within
from towns.compile import compile_spec
from towns.netfile import net_stats, read_net

pytestmark = pytest.mark.sumo


@pytest.mark.parametrize("name", TOWN_NAMES)
def test_town_matches_carla_figures(name):
    stats = net_stats(build_town(name).net)
    assert check(name, stats) == []
    assert stats.max_lanes_per_direction == CARLA[name].max_lanes_per_direction


def test_character_of_the_towns():
    stats = {n: net_stats(build_town(n).net) for n in TOWN_NAMES}
    assert stats["Town03"].roundabouts >= 1
    assert stats["Town07"].stop_junctions >= 1
    assert stats["Town06"].crossings == 0
    assert stats["Town01"].max_lanes_per_direction == 1 == stats["Town02"].max_lanes_per_direction
    net = read_net(build_town("Town03").net)
    ring = net.getRoundabouts()[0]
    assert len(ring.getNodes()) == 4
    assert max(len(net.getEdge(e).getLanes()) for e in ring.getEdges()) == 2  # a two-lane roundabout
    town07 = read_net(build_town("Town07").net)
    kinds = {n.getType() for n in town07.getNodes()}
    assert {"allway_stop", "priority_stop"} <= kinds
    tunnel = read_net(build_town("Town03").net).getEdge("tun_s_tun_n")
    assert tunnel.getParam("tunnel") == "1"


def test_town01_only_t_junctions_and_bridges():
    net = read_net(build_town("Town01").net)
    for node in net.getNodes():
        legs = {e.getFromNode().getID() for e in node.getIncoming()} | {e.getToNode().getID() for e in node.getOutgoing()}
        legs.discard(node.getID())
        assert len(legs) <= 3, node.getID()
    bridges = [e for e in net.getEdges() if e.getParam("bridge") == "1"]
    assert len(bridges) == 6  # three bridges, both directions


def test_build_is_cached_and_byte_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "a"))
    first = compile_spec(town_spec("Town02"))
    mtime = first.net.stat().st_mtime_ns
    again = compile_spec(town_spec("Town02"))
    assert again.net == first.net and again.net.stat().st_mtime_ns == mtime  # served from the cache
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "b"))
    fresh = compile_spec(town_spec("Town02"))
    assert fresh.net != first.net
    assert fresh.net.read_bytes() == first.net.read_bytes()
    assert fresh.poly.read_bytes() == first.poly.read_bytes()
    assert b"generated on" not in fresh.net.read_bytes()


def test_a_changed_builder_is_rebuilt():
    spec = town_spec("Town10")
    before = compile_spec(spec).net
    spec.node("extra", 300.0, 300.0)
    spec.road("d30", "extra")
    after = compile_spec(spec).net
    assert after != before
    assert net_stats(after).extent_x_m > net_stats(before).extent_x_m


def test_build_out_dir_writes_net_and_polygons(tmp_path):
    files = build_town("Town01", tmp_path)
    assert files.net == tmp_path / "Town01.net.xml" and files.net.exists()
    polys = ET.parse(files.poly).getroot().findall("poly")
    kinds = {p.get("type") for p in polys}
    assert {"building", "water"} <= kinds
    heights = [float(p.find("param").get("value")) for p in polys if p.get("type") == "building"]
    assert len(heights) > 50 and min(heights) >= 6.0 and max(heights) <= 14.0
    river = next(p for p in polys if p.get("type") == "water")
    xs = [float(q.split(",")[0]) for q in river.get("shape").split()]
    bridge = read_net(files.net).getEdge("bw_be")
    x0, x1 = sorted(pt[0] for pt in bridge.getShape()[::len(bridge.getShape()) - 1])
    assert x0 < min(xs) and x1 > max(xs)  # the bridge spans the river


def test_unknown_town_is_a_clear_error():
    with pytest.raises(BuildError, match="unknown town 'Town99'"):
        build_town("Town99")
    with pytest.raises(BuildError, match="neither a town"):
        resolve_net("Town99")


def test_within_tolerance():
    assert within(65, 100) and within(135, 100) and not within(64, 100) and not within(136, 100)
    assert within(0, 0) and not within(1, 0)
