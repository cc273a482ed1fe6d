"""Town06: two long many-lane highways (up to five lanes one way) joined by local
arterials through four interchanges with ramps; no pedestrian crossings."""

import numpy as np

from towns.highway import carriageway, ramp
from towns.spec import ARTERIAL_MPS, NetSpec

LENGTH_M = 1000.0
H1_Y, H2_Y = 0.0, 470.0
LINK_XS = (250.0, 750.0)
LOCAL_Y = 235.0


def _line(x0, x1, y, step=20.0) -> np.ndarray:
    n = int(abs(x1 - x0) / step) + 1
    return np.stack([np.linspace(x0, x1, n), np.full(n, y)], axis=1)


def build() -> NetSpec:
    s = NetSpec("Town06", building_height_m=(6.0, 20.0), building_fill=0.4,
                urban=[(150.0, 120.0, 850.0, 350.0)])
    terms = {}
    for hw, y, gap, lanes_e, lanes_w, term_dy in (("h1", H1_Y, 9.0, 4, 4, 60.0), ("h2", H2_Y, 7.0, 3, 3, -60.0)):
        st_e, st_w = {}, {}
        for k, xc in enumerate(LINK_XS):
            st_e[f"{hw}e_off{k}"], st_e[f"{hw}e_on{k}"] = xc - 200.0, xc + 200.0  # eastbound: s = x
            st_w[f"{hw}w_off{k}"], st_w[f"{hw}w_on{k}"] = LENGTH_M - (xc + 180.0), LENGTH_M - (xc - 180.0)
        ide = carriageway(s, _line(0.0, LENGTH_M, y - gap), st_e, lanes=lanes_e, closed=False,
                          lanes_after={"h1e_on0": 5} if hw == "h1" else None)
        idw = carriageway(s, _line(LENGTH_M, 0.0, y + gap), st_w, lanes=lanes_w, closed=False)
        for k, xc in enumerate(LINK_XS):
            t = terms[hw, k] = s.node(f"{hw}_term{k}", xc, y + term_dy, "traffic_light")
            ramp(s, ide[f"{hw}e_off{k}"], t)
            ramp(s, t, ide[f"{hw}e_on{k}"])
            ramp(s, idw[f"{hw}w_off{k}"], t)
            ramp(s, t, idw[f"{hw}w_on{k}"])
    local = dict(lanes=2, speed_mps=ARTERIAL_MPS, sidewalk_m=0.0, kind="arterial")
    stub = dict(lanes=1, speed_mps=ARTERIAL_MPS, sidewalk_m=0.0, kind="street")
    row = [s.node("l_w", 100.0, LOCAL_Y)]
    for x in (250.0, 375.0, 500.0, 625.0, 750.0):
        row.append(s.node(f"l{int(x)}", x, LOCAL_Y, "traffic_light"))
    row.append(s.node("l_e", 900.0, LOCAL_Y))
    s.chain(row, **local)
    for k, xc in enumerate(LINK_XS):
        s.road(terms["h1", k], f"l{int(xc)}", **local)
        s.road(f"l{int(xc)}", terms["h2", k], **local)
    for x, dy in ((375.0, -80.0), (500.0, -90.0), (500.0, 90.0), (625.0, 80.0)):
        end = s.node(f"lot{int(x)}_{'s' if dy < 0 else 'n'}", x, LOCAL_Y + dy)
        s.road(f"l{int(x)}", end, **stub)
    return s
