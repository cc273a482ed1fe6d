"""Town10: downtown; dense blocks around two wide avenues, signalised crossings everywhere
pedestrians gather, one lane each way on the side streets."""

from towns.spec import ARTERIAL_MPS, CITY_MPS, NetSpec

XS = (0.0, 68.0, 137.0, 205.0)
YS = (0.0, 100.0, 199.0)
AVENUE_ROW, AVENUE_COL = 1, 2
SIGNALS = {(1, 1), (2, 1), (0, 1), (3, 1), (2, 0)}


def build() -> NetSpec:
    s = NetSpec("Town10", building_height_m=(15.0, 60.0), building_fill=0.9)
    g = {}
    for i, x in enumerate(XS):
        for j, y in enumerate(YS):
            g[i, j] = s.node(f"d{i}{j}", x, y, "traffic_light" if (i, j) in SIGNALS else "priority")
    avenue = dict(lanes=2, speed_mps=ARTERIAL_MPS, sidewalk_m=4.0, kind="arterial")
    street = dict(lanes=1, speed_mps=CITY_MPS, sidewalk_m=3.0)
    for j in range(len(YS)):
        s.chain([g[i, j] for i in range(len(XS))], **(avenue if j == AVENUE_ROW else street))
    for i in range(len(XS)):
        s.chain([g[i, j] for j in range(len(YS))], **(avenue if i == AVENUE_COL else street))
    return s
