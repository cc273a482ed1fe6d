"""Frozen dataclass configs from plain dicts: one check for every component's ``from_dict``.

The lowest package that the rig, the benchmark's configs and BEVDriver's training all import, so
each ``from_dict`` refuses unknown keys the same way; ``check_numbers`` is the plain per-type field
check a ``__post_init__`` may start with, and ``add_flags`` / ``flag_values`` turn a config's fields
into command-line options.
"""

from __future__ import annotations

import dataclasses
import math


def from_known(cls, d: dict, what: str):
    """``cls(**d)``; a key that is not a field of ``cls`` raises ValueError naming it and the known ones."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"unknown {what} keys {unknown} (known: {sorted(known)})")
    return cls(**d)


def check_numbers(cfg, skip: tuple[str, ...] = ()) -> None:
    """The plain checks of a frozen config's fields by their declared type (names in ``skip`` excepted): a
    ``bool`` is true or false, an ``int`` an int >= 1, anything else a finite number >= 0 (a bool is not a
    number). ValueError naming the field; the config's own bounds stay in its ``__post_init__``."""
    for f in dataclasses.fields(cfg):
        if f.name in skip:
            continue
        v = getattr(cfg, f.name)
        if f.type == "bool":
            if not isinstance(v, bool):
                raise ValueError(f"{f.name}: expected true or false, got {v!r}")
        elif f.type == "int":
            if type(v) is not int or v < 1:
                raise ValueError(f"{f.name}: expected an int >= 1, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{f.name}: expected a finite number >= 0, got {v!r}")


def add_flags(parser, cls, skip: tuple[str, ...] = ()) -> None:
    """One ``--field-name`` option per field of config class ``cls`` (names in ``skip`` excepted), typed and
    defaulted as the field; a bool field is a switch (``type=bool`` would make ``--x False`` true)."""
    defaults = cls()
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            parser.add_argument(f"--{f.name.replace('_', '-')}", action="store_true", default=default)
        else:
            parser.add_argument(f"--{f.name.replace('_', '-')}", type=type(default), default=default)


def flag_values(args, cls, skip: tuple[str, ...] = ()) -> dict:
    """The parsed ``add_flags`` options of ``cls`` as field name -> value."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if f.name not in skip}
