import pytest

from towns.spec import NetSpec


def test_edges_need_known_nodes_and_unique_ids():
    s = NetSpec("T")
    s.node("a", 0, 0)
    s.node("b", 100, 0)
    s.road("a", "b")
    with pytest.raises(ValueError, match="unknown node 'c'"):
        s.road("a", "c")
    with pytest.raises(ValueError, match="edge 'a_b' defined twice"):
        s.oneway("a", "b")
    with pytest.raises(ValueError, match="node 'a' defined twice"):
        s.node("a", 1, 1)
    with pytest.raises(ValueError, match="kind must be one of"):
        s.node("z", 0, 0, kind="roundabout")


def test_plain_xml_carries_lanes_sidewalks_and_roundabouts():
    s = NetSpec("T")
    for nid, x in (("w", -100), ("e", 100)):
        s.node(nid, x, 0)
    ring = s.roundabout((0.0, 0.0), 20.0, {"w": 3.14159, "e": 0.0}, lanes=2)
    s.road("w", ring["w"], lanes=2, sidewalk_m=2.5)
    s.road(ring["e"], "e", lanes=1, sidewalk_m=0.0)
    xml = s.edges_xml()
    assert 'numLanes="2"' in xml and 'sidewalkWidth="2.50"' in xml
    assert '<roundabout nodes="ra_e ra_w"' in xml
    ring_edges = [e for e in s.edges.values() if e.kind == "roundabout"]
    assert len(ring_edges) == 2 and all(len(e.shape) >= 2 for e in ring_edges)
