"""Town02: a compact residential and commercial town of T-junctions, one lane each way."""

from towns.spec import CITY_MPS, NetSpec


def build() -> NetSpec:
    s = NetSpec("Town02", building_height_m=(5.0, 12.0))
    tl = "traffic_light"
    for nid, x, y, kind in [
        ("c00", 0, 0, "priority"), ("c10", 195, 0, "priority"), ("c01", 0, 195, "priority"),
        ("c11", 195, 195, "priority"),
        ("w", 0, 100, tl), ("e", 195, 100, tl),
        ("b1", 75, 0, tl), ("b2", 125, 0, tl),
        ("m1", 40, 100, tl), ("m2", 75, 100, tl), ("m3", 125, 100, tl), ("m4", 160, 100, tl),
        ("t1", 40, 195, tl), ("t2", 160, 195, tl),
    ]:
        s.node(nid, x, y, kind)
    road = dict(lanes=1, speed_mps=CITY_MPS, sidewalk_m=2.0)
    s.chain(["c00", "b1", "b2", "c10", "e", "c11", "t2", "t1", "c01", "w", "c00"], **road)
    s.chain(["w", "m1", "m2", "m3", "m4", "e"], **road)
    s.road("b1", "m2", **road)
    s.road("b2", "m3", **road)
    s.road("m1", "t1", **road)
    s.road("m4", "t2", **road)
    return s
