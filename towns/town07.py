"""Town07: rural; narrow winding two-lane roads between fields and barns, mostly stop-
or priority-controlled junctions, a handful of lights in the village at the north end."""

import random

from towns.spec import CITY_MPS, RURAL_MPS, NetSpec, Polygon

XS = (0.0, 88.0, 175.0, 262.0)
YS = (0.0, 90.0, 180.0, 270.0, 360.0)
SIGNALS = {(1, 3), (2, 3), (1, 4), (2, 4), (1, 2)}
ALLWAY = {(1, 1), (2, 1), (2, 2)}
VILLAGE = {(1, 3), (2, 3), (1, 4), (2, 4)}
SPURS = {(0, 0): (-1, 0), (3, 0): (1, 0), (0, 4): (-1, 0), (3, 4): (1, 0)}  # farm tracks at the corners
FARM_GATES = {((0, 1), (0, 2)): -1, ((3, 1), (3, 2)): 1, ((1, 1), (1, 2)): 1, ((0, 2), (1, 2)): 0,
              ((2, 0), (3, 0)): 0}  # mid-road T-junctions with a track: edge -> side (x sign; 0: south)


def build() -> NetSpec:
    s = NetSpec("Town07", building_height_m=(4.0, 9.0), building_fill=0.6, urban=[(60.0, 250.0, 200.0, 380.0)])
    rng = random.Random(7)
    n = {}
    for i, x in enumerate(XS):
        for j, y in enumerate(YS):
            jx = 0.0 if i in (0, len(XS) - 1) else rng.uniform(-10, 10)
            jy = 0.0 if j in (0, len(YS) - 1) else rng.uniform(-10, 10)
            border = i in (0, len(XS) - 1) or j in (0, len(YS) - 1)
            kind = ("traffic_light" if (i, j) in SIGNALS else "allway_stop" if (i, j) in ALLWAY
                    else "priority_stop" if border else "priority")
            if i in (0, len(XS) - 1) and j in (0, len(YS) - 1):
                kind = "priority"
            n[i, j] = s.node(f"r{i}{j}", x + jx, y + jy, kind)

    def village(a, b):
        return a in VILLAGE or b in VILLAGE

    def track(base_id: str, dx: float, dy: float, name: str):
        base = s.nodes[base_id]
        end = s.node(f"farm_{name}", base.x_m + 30 * dx, base.y_m + 30 * dy, "dead_end")
        s.road(base_id, end, lanes=1, speed_mps=8.33, sidewalk_m=0.0, kind="rural")
        bx, by = base.x_m + 45 * dx + 12 * dy, base.y_m + 45 * dy + 12 * dx
        s.polygons.append(Polygon(f"barn_{name}", "building",
                                  ((bx - 8, by - 6), (bx + 8, by - 6), (bx + 8, by + 6), (bx - 8, by + 6)), 7.5))

    def link(a, b, bend):
        na, nb = s.nodes[n[a]], s.nodes[n[b]]
        mx, my = (na.x_m + nb.x_m) / 2, (na.y_m + nb.y_m) / 2
        dx, dy = nb.x_m - na.x_m, nb.y_m - na.y_m
        via = ((mx - dy * bend, my + dx * bend),)
        if village(a, b):
            s.road(n[a], n[b], lanes=1, speed_mps=CITY_MPS, sidewalk_m=1.5, via=via)
        elif (a, b) == ((1, 0), (2, 0)):  # the main road's climbing lane
            s.road(n[a], n[b], lanes=2, back_lanes=1, speed_mps=RURAL_MPS, sidewalk_m=0.0, via=via, kind="rural")
        elif (a, b) in FARM_GATES:  # split the road at a farm gate
            side = FARM_GATES[a, b]
            gate = s.node(f"gate{a[0]}{a[1]}{b[0]}{b[1]}", mx - dy * bend, my + dx * bend, "priority")
            s.road(n[a], gate, lanes=1, speed_mps=RURAL_MPS, sidewalk_m=0.0, kind="rural")
            s.road(gate, n[b], lanes=1, speed_mps=RURAL_MPS, sidewalk_m=0.0, kind="rural")
            track(gate, float(side), 0.0 if side else -1.0, gate)
        else:
            s.road(n[a], n[b], lanes=1, speed_mps=RURAL_MPS, sidewalk_m=0.0, via=via, kind="rural")

    for j in range(len(YS)):
        for i in range(len(XS) - 1):
            link((i, j), (i + 1, j), rng.uniform(-0.12, 0.12))
    for i in range(len(XS)):
        for j in range(len(YS) - 1):
            link((i, j), (i, j + 1), rng.uniform(-0.12, 0.12))
    for (i, j), (dx, dy) in SPURS.items():
        track(n[i, j], dx, dy, n[i, j])
    return s
