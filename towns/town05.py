"""Town05: a squared grid of signalised cross junctions with three-lane avenues and
two-lane streets, inside a highway ring joined to the grid by ramps (the held-out town)."""

import numpy as np

from towns.highway import arc_length, carriageway, offset, ramp, rounded_rect
from towns.spec import ARTERIAL_MPS, CITY_MPS, NetSpec

XS = (55, 128, 200, 273, 345, 418)
YS = (60, 150, 240, 328)
AVENUE_COLS, AVENUE_ROWS = (2, 3), (1, 2)


def build() -> NetSpec:
    s = NetSpec("Town05", building_height_m=(10.0, 40.0))
    interior = {(i, j) for i in range(1, len(XS) - 1) for j in range(1, len(YS) - 1)}
    signals = interior | {(2, 0), (3, 0), (2, 3), (3, 3), (0, 1), (5, 2), (0, 2)}
    g = {}
    for i, x in enumerate(XS):
        for j, y in enumerate(YS):
            corner = i in (0, len(XS) - 1) and j in (0, len(YS) - 1)
            g[i, j] = s.node(f"g{i}{j}", x, y,
                             "traffic_light" if (i, j) in signals else ("priority" if corner else "priority"))
    avenue = dict(lanes=3, speed_mps=ARTERIAL_MPS, sidewalk_m=3.0, kind="arterial")
    street = dict(lanes=2, speed_mps=CITY_MPS, sidewalk_m=2.5)
    for j in range(len(YS)):
        s.chain([g[i, j] for i in range(len(XS))], **(avenue if j in AVENUE_ROWS else street))
    for i in range(len(XS)):
        s.chain([g[i, j] for j in range(len(YS))], **(avenue if i in AVENUE_COLS else street))
    ring = rounded_rect(0.0, 0.0, 473.0, 388.0, 60.0)  # centreline, counter-clockwise, closed
    outer = offset(ring, 7.0, closed=True)  # counter-clockwise travel: right side is outside
    inner = offset(ring[::-1].copy(), 7.0, closed=True)  # clockwise travel: right side is inside
    s_out, s_in = arc_length(outer), arc_length(inner)
    st_o, st_i = {}, {}
    links = {"west": g[0, 1], "east": g[5, 2]}
    for name, node in links.items():
        xy = np.array([s.nodes[node].x_m, s.nodes[node].y_m])
        so = s_out[np.argmin(np.linalg.norm(outer - xy, axis=1))]
        si = s_in[np.argmin(np.linalg.norm(inner - xy, axis=1))]
        st_o[f"{name}_o_off"], st_o[f"{name}_o_on"] = so - 90.0, so + 90.0
        st_i[f"{name}_i_off"], st_i[f"{name}_i_on"] = si - 80.0, si + 80.0
    ido = carriageway(s, outer, st_o, lanes=2, closed=True)
    idi = carriageway(s, inner, st_i, lanes=2, closed=True)
    for name, node in links.items():
        ramp(s, ido[f"{name}_o_off"], node)
        ramp(s, node, ido[f"{name}_o_on"])
        ramp(s, idi[f"{name}_i_off"], node)
        ramp(s, node, idi[f"{name}_i_on"])
    return s
