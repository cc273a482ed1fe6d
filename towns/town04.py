"""Town04: a small mountain town inside one lobe of a figure-of-eight highway.

The highway is a lemniscate (x = a cos t, y = b sin 2t) with two carriageways that
pass over each other at the centre (no junction), three lanes each way and a fourth
lane after the west on-ramp; two interchanges with ramps join it to the town grid.
"""

import numpy as np

from towns.highway import arc_length, carriageway, offset, ramp
from towns.spec import CITY_MPS, NetSpec

A_M, B_M = 440.0, 340.0  # half-extent of the figure of eight
HALF_GAP_M = 8.0  # centreline to each carriageway's axis
TOWN_XS = (-380, -320, -255, -190, -125)
TOWN_YS = (-70, 0, 70)


def _closest_s(pts: np.ndarray, xy) -> float:
    return float(arc_length(pts)[np.argmin(np.linalg.norm(pts - np.asarray(xy), axis=1))])


def build() -> NetSpec:
    s = NetSpec("Town04", building_height_m=(5.0, 14.0), urban=[(-400.0, -100.0, -100.0, 100.0)])
    t = np.linspace(0.0, 2 * np.pi, 1441)
    centre = np.stack([A_M * np.cos(t), B_M * np.sin(2 * t)], axis=1)  # (1441, 2), closed
    fwd = offset(centre, HALF_GAP_M, closed=True)  # carriageway A, travels with t
    back = offset(centre[::-1].copy(), HALF_GAP_M, closed=True)  # carriageway B, travels against t
    # interchanges: west of the town and north of it; terminals sit inside the lobe
    terminals = {"west": (-415.0, 0.0), "north": (-320.0, 245.0)}
    st_a, st_b = {}, {}
    for name, txy in terminals.items():
        sa, sb = _closest_s(fwd, txy), _closest_s(back, txy)
        st_a[f"{name}_a_off"], st_a[f"{name}_a_on"] = sa - 170.0, sa + 170.0
        st_b[f"{name}_b_off"], st_b[f"{name}_b_on"] = sb - 180.0, sb + 180.0
    ida = carriageway(s, fwd, st_a, lanes=3, closed=True, lanes_after={"west_a_on": 4})
    idb = carriageway(s, back, st_b, lanes=3, closed=True)
    tl = "traffic_light"
    town = {}
    for i, x in enumerate(TOWN_XS):
        for j, y in enumerate(TOWN_YS):
            corner = i in (0, len(TOWN_XS) - 1) and j in (0, len(TOWN_YS) - 1)
            town[i, j] = s.node(f"t{i}{j}", x, y, "priority" if corner else tl)
    street = dict(lanes=1, speed_mps=CITY_MPS, sidewalk_m=2.0)
    for j in range(len(TOWN_YS)):
        s.chain([town[i, j] for i in range(len(TOWN_XS))], **street)
    for i in range(len(TOWN_XS)):
        s.chain([town[i, j] for j in range(len(TOWN_YS))], **street)
    for name, (x, y) in terminals.items():
        term = s.node(f"{name}_term", x, y, tl)
        ramp(s, ida[f"{name}_a_off"], term)
        ramp(s, term, ida[f"{name}_a_on"])
        ramp(s, idb[f"{name}_b_off"], term)
        ramp(s, term, idb[f"{name}_b_on"])
    s.road("west_term", town[0, 1], lanes=2, speed_mps=CITY_MPS, sidewalk_m=0.0, kind="arterial")
    s.road("north_term", town[1, 2], lanes=1, speed_mps=CITY_MPS, sidewalk_m=0.0, kind="rural",
           via=((-330.0, 160.0),))
    return s
