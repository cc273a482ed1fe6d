"""Frozen dataclass configs from plain dicts: one check for every component's ``from_dict``.

The lowest package that the rig, the benchmark's configs and BEVDriver's training all import, so
each ``from_dict`` refuses unknown keys the same way (the field checks stay in each config's
``__post_init__``).
"""

from __future__ import annotations

import dataclasses


def from_known(cls, d: dict, what: str):
    """``cls(**d)``; a key that is not a field of ``cls`` raises ValueError naming it and the known ones."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"unknown {what} keys {unknown} (known: {sorted(known)})")
    return cls(**d)
