"""Town01: a small town of T-junctions only, one lane each way, a river crossed by three bridges."""

from towns.spec import CITY_MPS, NetSpec, Polygon

RIVER_X_M = (332.0, 352.0)  # west and east bank


def build() -> NetSpec:
    s = NetSpec("Town01", building_height_m=(6.0, 14.0))
    tl = "traffic_light"
    for nid, x, y, kind in [
        ("c00", 0, 0, "priority"), ("c10", 390, 0, "priority"), ("c01", 0, 320, "priority"),
        ("c11", 390, 320, "priority"),
        ("w", 0, 160, tl), ("e", 390, 160, tl),
        ("b1", 130, 0, tl), ("b2", 260, 0, tl),
        ("m1", 90, 160, tl), ("m2", 130, 160, tl), ("m3", 200, 160, tl), ("m4", 260, 160, tl), ("m5", 300, 160, tl),
        ("t1", 90, 320, tl), ("t2", 200, 320, tl), ("t3", 300, 320, tl),
    ]:
        s.node(nid, x, y, kind)
    # bank nodes on the three roads that cross the river; the edges between them are bridges
    for row, y in (("b", 0), ("m", 160), ("t", 320)):
        s.node(f"{row}w", RIVER_X_M[0] - 4, y, z_m=0.0)
        s.node(f"{row}e", RIVER_X_M[1] + 4, y, z_m=0.0)
    road = dict(lanes=1, speed_mps=CITY_MPS, sidewalk_m=2.0)
    bridge = dict(road, params={"bridge": "1"})
    s.chain(["c00", "b1", "b2", "bw"], **road)
    s.road("bw", "be", **bridge)
    s.chain(["be", "c10", "e", "c11", "te"], **road)
    s.road("te", "tw", **bridge)
    s.chain(["tw", "t3", "t2", "t1", "c01", "w", "c00"], **road)
    s.chain(["w", "m1", "m2", "m3", "m4", "m5", "mw"], **road)
    s.road("mw", "me", **bridge)
    s.road("me", "e", **road)
    s.road("b1", "m2", **road)
    s.road("b2", "m4", **road)
    s.road("m1", "t1", **road)
    s.road("m3", "t2", **road)
    s.road("m5", "t3", **road)
    s.polygons.append(Polygon("river", "water", ((RIVER_X_M[0], -25.0), (RIVER_X_M[1], -25.0),
                                                 (RIVER_X_M[1], 345.0), (RIVER_X_M[0], 345.0))))
    return s
