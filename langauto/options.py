"""Command-line option types, checked where they are parsed (argparse's ``type=``), and the parser
whose mistakes are one line (shared by ``langauto`` and ``bevdriver``)."""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

from langauto.errors import UsageError


class Parser(argparse.ArgumentParser):
    """argparse, but a mistake is one line (``error: langauto run: argument --reps: ...``), not usage + error."""

    def error(self, message):  # noqa: D102 - argparse's hook
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def _number(kind, lo=None, hi=None, lo_open=False, what="a number"):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
            rng = f"{'(' if lo_open else '['}{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}" + (
                "]" if hi is not None else ")")
            raise argparse.ArgumentTypeError(f"expected {what} in {rng}, got {text!r}")
        return v

    parse.__name__ = what  # argparse names the type in its own messages
    return parse


positive_int = lambda hi=None: _number(int, 0, hi, lo_open=True, what="an integer")  # noqa: E731
nonneg_int = lambda hi=None: _number(int, 0, hi, what="an integer")  # noqa: E731
positive_float = lambda hi=None: _number(float, 0, hi, lo_open=True, what="a number")  # noqa: E731
nonneg_float = lambda hi=None: _number(float, 0, hi, what="a number")  # noqa: E731


MAX_ROUTE_SEED = 2**63 - 1


def route_seed(text: str):
    """``--route-seed``: ``random`` (drawn from the OS, kept from every agent until the run ends) or an
    integer in [0, 2^63 - 1]."""
    if text == "random":
        return text
    try:
        return _number(int, 0, MAX_ROUTE_SEED, what="an integer or 'random'")(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected 'random' or an integer in [0, {MAX_ROUTE_SEED}], got {text!r}"
                                         ) from None


def weather_name(text: str) -> str:
    from sumo_scenarios.weather import WEATHERS

    if text not in WEATHERS:
        raise argparse.ArgumentTypeError(f"unknown weather {text!r}: expected one of {', '.join(WEATHERS)}")
    return text


def map_ref(text: str) -> str:
    """A town name, or an existing .net.xml / .xodr file of that kind (checked, not built)."""
    from towns import BuildError, check_map_ref

    try:
        return check_map_ref(text)
    except BuildError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def existing_file(text: str) -> str:
    p = Path(text)
    if not text or not p.exists():
        raise argparse.ArgumentTypeError(f"{text!r}: no such file")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a folder, expected a file")
    if not os.access(p, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text}: not readable")
    return text


def existing_dir(text: str) -> str:
    p = Path(text)
    if not text or not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: no such folder")
    return text


def _writable_place(p: Path) -> None:
    """The nearest existing folder at or above ``p`` must be a writable folder (``p`` is made there)."""
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise argparse.ArgumentTypeError(f"{p}: cannot be made: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{p}: cannot be written: {probe} is not writable")


def out_dir(text: str) -> str:
    """A folder to write into: an existing writable folder, or one that can be made."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty name")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a file, expected a folder")
    _writable_place(p)
    return text


def out_file(*suffixes: str):
    def parse(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError("expected a file name, got an empty one")
        p = Path(text)
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: is a folder, expected a file name")
        if suffixes and p.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{text}: expected a file ending in {' or '.join(suffixes)}")
        _writable_place(p)
        return text

    parse.__name__ = "file"
    return parse


def agent_name(text: str) -> str:
    from langauto.agents import agent_spec

    try:
        agent_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def agent_option(text: str) -> tuple[str, object]:
    """KEY=VALUE (VALUE read as JSON when it parses, else as a string)."""
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY a Python name, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value
    except RecursionError:
        raise argparse.ArgumentTypeError(f"VALUE nested too deep in {text[:40]!r}...") from None


def run_dir(text: str) -> str:
    existing_dir(text)
    if not (Path(text) / "results.jsonl").is_file():
        raise argparse.ArgumentTypeError(f"{text}: no results.jsonl (not a langauto run folder)")
    return text


def run_or_sweep_dir(text: str) -> str:
    """A run folder (its results.jsonl) or a sweep's (its sweep.toml)."""
    existing_dir(text)
    if not (Path(text) / "results.jsonl").is_file() and not (Path(text) / "sweep.toml").is_file():
        raise argparse.ArgumentTypeError(f"{text}: no results.jsonl or sweep.toml (not a langauto run or sweep "
                                         "folder)")
    return text
