"""Town03: a larger urban map with a two-lane roundabout at its centre, a three-lane avenue,
big signalised junctions and a tunnel that dives under the east-west avenue."""

import math

from towns.spec import ARTERIAL_MPS, CITY_MPS, NetSpec

XS = (0, 95, 195, 290, 385)
YS = (0, 100, 195, 295, 390)


def build() -> NetSpec:
    s = NetSpec("Town03", building_height_m=(8.0, 30.0))
    skip = {(2, 2), (1, 2)}  # the roundabout and the tunnel pass through these grid points
    signals = {(1, 1), (2, 1), (3, 1), (1, 3), (2, 3), (3, 3), (3, 2), (2, 0), (2, 4), (0, 2), (4, 2)}
    n = {}
    for i, x in enumerate(XS):
        for j, y in enumerate(YS):
            if (i, j) in skip:
                continue
            n[i, j] = s.node(f"g{i}{j}", x, y, "traffic_light" if (i, j) in signals else "priority")
    ring = s.roundabout((XS[2], YS[2]), 24.0, {"e": 0.0, "n": math.pi / 2, "w": math.pi, "s": -math.pi / 2},
                        lanes=2)
    street = dict(lanes=1, speed_mps=CITY_MPS, sidewalk_m=2.0)
    avenue3 = dict(lanes=3, speed_mps=ARTERIAL_MPS, sidewalk_m=3.0, kind="arterial")
    avenue2 = dict(lanes=2, speed_mps=ARTERIAL_MPS, sidewalk_m=3.0, kind="arterial")
    # north-south lines
    for i in (0, 3, 4):
        s.chain([n[i, j] for j in range(5)], **street)
    s.chain([n[1, 0], n[1, 1]], **street)
    s.chain([n[1, 3], n[1, 4]], **street)
    s.node("tun_s", XS[1], 140, z_m=-6.0)
    s.node("tun_n", XS[1], 250, z_m=-6.0)
    s.road(n[1, 1], "tun_s", **street)
    s.road("tun_s", "tun_n", **dict(street, sidewalk_m=0.0), params={"tunnel": "1"})
    s.road("tun_n", n[1, 3], **street)
    s.chain([n[2, 0], n[2, 1]], **avenue3)
    s.road(n[2, 1], ring["s"], **avenue3)
    s.road(ring["n"], n[2, 3], **avenue3)
    s.chain([n[2, 3], n[2, 4]], **avenue3)
    # east-west lines
    extra = {0: (145, 240), 1: (145, 240), 3: (240,), 4: (240,)}  # side streets between the rows
    for j in (0, 1, 3, 4):
        row = [(XS[i], n[i, j]) for i in range(5)]
        row += [(x, s.node(f"x{x}_{j}", x, YS[j], "priority")) for x in extra[j]]
        s.chain([nid for _, nid in sorted(row)], **street)
    for x, (j0, j1) in ((145, (0, 1)), (240, (0, 1)), (240, (3, 4))):
        s.road(f"x{x}_{j0}", f"x{x}_{j1}", **street)
    s.road(n[0, 2], ring["w"], **avenue2)
    s.road(ring["e"], n[3, 2], **avenue2)
    s.road(n[3, 2], n[4, 2], **avenue2)
    return s
