"""Dual-carriageway highways: polylines, offsets, carriageway edges and ramps.

A highway is a centreline polyline (world frame, metres). Each carriageway is a
chain of one-way edges offset to the right of its travel direction (right-hand
traffic); ramps attach at nodes placed by arc length along a carriageway.
"""

from __future__ import annotations

import numpy as np

from towns.spec import HIGHWAY_MPS, RAMP_MPS, NetSpec


def arc_length(pts: np.ndarray) -> np.ndarray:
    """Cumulative length (m) along an (N, 2) polyline."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def offset(pts: np.ndarray, right_m: float, closed: bool = False) -> np.ndarray:
    """Offset an (N, 2) polyline by ``right_m`` to the right of its direction."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    if closed:
        keep[-1] = True  # the closing point repeats the first on purpose
    pts = pts[keep]
    if closed:
        tangent = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)  # (N, 2)
    else:
        tangent = np.gradient(pts, axis=0)  # (N, 2)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    right = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)  # (N, 2)
    return pts + right_m * right


def point_at(pts: np.ndarray, s_m: float) -> np.ndarray:
    s = arc_length(pts)
    return np.array([np.interp(s_m, s, pts[:, 0]), np.interp(s_m, s, pts[:, 1])])


def carriageway(spec: NetSpec, pts: np.ndarray, stations: dict[str, float], *, lanes: int,
                closed: bool, speed_mps: float = HIGHWAY_MPS, lanes_after: dict[str, int] | None = None,
                ends: tuple[str, str] | None = None) -> dict[str, str]:
    """Chain of one-way highway edges along ``pts`` (already in travel direction).

    A closed carriageway repeats its first point as its last.

    ``stations`` maps node names to arc lengths (m) where nodes go (ramps attach there);
    an open carriageway also gets start/end nodes (or reuses ``ends``). ``lanes_after``
    gives a different lane count to the edge leaving a station. Returns name -> node id.
    """
    s = arc_length(pts)
    length = s[-1]
    order = sorted(stations.items(), key=lambda kv: kv[1])
    ids: dict[str, str] = {}
    for name, st in order:
        x, y = point_at(pts, st)
        ids[name] = spec.node(name, x, y)
    seq = [(st, ids[name]) for name, st in order]
    if not closed:
        start, end = ends or (spec.node(f"{order[0][0]}_start", *pts[0]), spec.node(f"{order[0][0]}_end", *pts[-1]))
        seq = [(0.0, start), *seq, (length, end)]
    else:
        seq = [*seq, (seq[0][0] + length, seq[0][1])]
    for (s0, a), (s1, b) in zip(seq, seq[1:]):
        if s1 <= length:
            idx = np.nonzero((s > s0 + 1.0) & (s < s1 - 1.0))[0]
        else:  # the closing edge of a loop wraps past the polyline's start
            idx = np.concatenate([np.nonzero((s > s0 + 1.0) & (s < length - 0.5))[0], np.nonzero(s < s1 - length - 1.0)[0]])
        via = tuple(map(tuple, pts[idx][::4]))
        name = next((k for k, v in ids.items() if v == a), None)
        n_lanes = (lanes_after or {}).get(name, lanes)
        spec.oneway(a, b, n_lanes, speed_mps, via=via, kind="highway")
    return ids


def ramp(spec: NetSpec, src: str, dst: str, lanes: int = 1) -> str:
    return spec.oneway(src, dst, lanes, RAMP_MPS, kind="ramp")


def rounded_rect(x0: float, y0: float, x1: float, y1: float, radius_m: float, step_m: float = 5.0) -> np.ndarray:
    """Closed counter-clockwise polyline (N, 2) of a rectangle with rounded corners (last point = first)."""
    r = radius_m
    corners = [((x1 - r, y0 + r), -np.pi / 2), ((x1 - r, y1 - r), 0.0), ((x0 + r, y1 - r), np.pi / 2),
               ((x0 + r, y0 + r), np.pi)]
    pts = []
    for (cx, cy), a0 in corners:
        k = max(2, int(r * np.pi / 2 / step_m))
        for a in np.linspace(a0, a0 + np.pi / 2, k):
            pts.append((cx + r * np.cos(a), cy + r * np.sin(a)))
    pts = np.asarray(pts)
    dense = [pts[0]]
    for a, b in zip(pts, np.vstack([pts[1:], pts[:1]])):
        n = max(1, int(np.linalg.norm(b - a) / step_m))
        dense.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.asarray(dense)
