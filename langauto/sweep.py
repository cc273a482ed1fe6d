"""``langauto sweep FILE.toml``: the cells of a comparison in one file, each cell an ordinary
``langauto run`` results folder (resumable, skipped when done), run one after another on the local
pool or, with ``--backend ray``, on a Ray cluster; ``langauto report SWEEP_DIR`` makes its tables.

A sweep file (every key is checked before anything runs; docs/sweeps.md)::

    name = "smoke"            # the folder: out/sweeps/NAME unless --out says
    reps = 1                  # any cell key at the top is every cell's default
    tiers = ["tiny"]
    towns = ["Town01"]

    [[cells]]
    name = "expert"
    agent = "expert"

    [[cells]]
    name = "baseline"
    agent = "baseline"
    vary = { instructions = ["langauto", "no_mislead"] }  # a cell per value: baseline-no_mislead, ...

    [[tables]]
    title = "Default vs no-mislead"
    cells = ["baseline-*"]    # names or shell patterns, in the order given

The folder holds ``sweep.toml`` (the file as run), ``sweep.json`` (each cell's state: pending,
running, done, failed with its error), ``cells/NAME/`` (the cells' run folders) and
``train/RECIPE/`` (the recipes a cell's ``train`` names, run first with ``bevdriver recipe``).
"""

from __future__ import annotations

import fnmatch
import itertools
import json
import re
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from langauto.errors import InputError, one_line
from langauto.runner import read_results

TIERS = ("tiny", "short", "long")
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.=+-]{0,79}$")


@dataclass(frozen=True)
class Cell:
    """One cell: an agent on a route set with an instruction setting, as ``langauto run`` runs it."""

    name: str
    agent: str
    tiers: tuple[str, ...] = ("tiny",)
    towns: tuple[str, ...] = ()  # () = every town of the tiers
    reps: int = 3
    instructions: str = "langauto"  # a preset of langauto.instructions.PRESETS
    frequency: float = 1.0  # --instruction-frequency
    route_seed: int | None = None  # fresh routes of this seed instead of the committed files
    scenarios: bool = True
    checkpoint: str = ""  # the agent's checkpoint folder (bevdriver)
    train: str = ""  # a bevdriver recipe run first: its checkpoint is this cell's
    reuse: str = ""  # with train: another recipe trained in this sweep whose shared stages it links (--reuse)
    agent_options: tuple[tuple[str, object], ...] = ()
    varied: tuple[str, ...] = ()  # the keys this cell's ``vary`` set (its table rows say them)

    def run_argv(self, out: Path, workers: int, backend: str, address: str | None,
                 checkpoint: str = "") -> list[str]:
        """The ``langauto run`` arguments of this cell writing into ``out``."""
        argv = ["--agent", self.agent, "--tier", *self.tiers, "--reps", str(self.reps),
                "--instructions", self.instructions, "--instruction-frequency", repr(float(self.frequency)),
                "--scenarios", "on" if self.scenarios else "off", "--workers", str(workers), "--quiet",
                "--out", str(out), "--backend", backend]
        if address:
            argv += ["--address", address]
        if self.towns:
            argv += ["--towns", *self.towns]
        if self.route_seed is not None:
            argv += ["--route-seed", str(self.route_seed)]
        if checkpoint or self.checkpoint:
            argv += ["--checkpoint", checkpoint or self.checkpoint]
        for key, value in self.agent_options:
            argv += ["--agent-option", f"{key}={json.dumps(value)}"]
        return argv


@dataclass(frozen=True)
class Table:
    title: str
    cells: tuple[str, ...]  # cell names, in row order
    tiers: tuple[str, ...] = ()  # () = every tier the cells ran


@dataclass(frozen=True)
class Sweep:
    name: str
    cells: tuple[Cell, ...]
    tables: tuple[Table, ...] = ()
    workers: int = 2
    source: str = ""  # the file it was read from
    text: str = ""  # the file's text (written into the sweep's folder)

    def cell(self, name: str) -> Cell:
        return next(c for c in self.cells if c.name == name)


CELL_KEYS = {"name", "agent", "tiers", "towns", "reps", "instructions", "frequency", "route_seed", "scenarios",
             "checkpoint", "train", "reuse", "agent_options", "vary"}
DEFAULT_KEYS = CELL_KEYS - {"name", "agent", "vary"} | {"agent"}
TOP_KEYS = {"name", "workers", "cells", "tables"} | DEFAULT_KEYS
TABLE_KEYS = {"title", "cells", "tiers"}


def _fail(where: str, what: str) -> InputError:
    return InputError(f"{where}: {what}")


def _strings(where: str, v, allowed: tuple[str, ...] | None = None) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise _fail(where, f"expected a string or a list of strings, got {v!r}")
    if allowed:
        bad = [x for x in v if x not in allowed]
        if bad:
            raise _fail(where, f"unknown {', '.join(map(repr, bad))}: expected {', '.join(allowed)}")
    return tuple(v)


def _cell(where: str, d: dict) -> Cell:
    """A Cell from its table (the defaults already merged in); types checked, names in the message."""
    unknown = sorted(set(d) - CELL_KEYS)
    if unknown:
        raise _fail(where, f"unknown key(s) {', '.join(unknown)}: expected {', '.join(sorted(CELL_KEYS))}")
    for key in ("name", "agent"):
        if not isinstance(d.get(key), str) or not d[key]:
            raise _fail(f"{where}.{key}", "required: a string")
    if not NAME.match(d["name"]):
        raise _fail(f"{where}.name", f"{d['name']!r}: letters, digits and _.=+- only (it names a folder)")
    kw: dict = {"name": d["name"], "agent": d["agent"]}
    if "tiers" in d:
        kw["tiers"] = _strings(f"{where}.tiers", d["tiers"], TIERS)
    if "towns" in d:
        kw["towns"] = _strings(f"{where}.towns", d["towns"])
    for key, kind in (("reps", int), ("route_seed", int)):
        if key in d:
            if not isinstance(d[key], int) or isinstance(d[key], bool) or d[key] < (1 if key == "reps" else 0):
                raise _fail(f"{where}.{key}", f"expected an integer {'>= 1' if key == 'reps' else '>= 0'}, "
                                              f"got {d[key]!r}")
            kw[key] = d[key]
    if "frequency" in d:
        if not isinstance(d["frequency"], (int, float)) or isinstance(d["frequency"], bool):
            raise _fail(f"{where}.frequency", f"expected a number, got {d['frequency']!r}")
        kw["frequency"] = float(d["frequency"])
    for key in ("instructions", "checkpoint", "train", "reuse"):
        if key in d:
            if not isinstance(d[key], str):
                raise _fail(f"{where}.{key}", f"expected a string, got {d[key]!r}")
            kw[key] = d[key]
    if "scenarios" in d:
        if not isinstance(d["scenarios"], bool):
            raise _fail(f"{where}.scenarios", f"expected true or false, got {d['scenarios']!r}")
        kw["scenarios"] = d["scenarios"]
    if "agent_options" in d:
        if not isinstance(d["agent_options"], dict):
            raise _fail(f"{where}.agent_options", "expected a table of KEY = VALUE")
        kw["agent_options"] = tuple(sorted(d["agent_options"].items()))
    cell = Cell(**kw)
    if cell.train and cell.checkpoint:
        raise _fail(where, "give train or checkpoint, not both (a trained cell's checkpoint is its recipe's)")
    if cell.reuse and not cell.train:
        raise _fail(f"{where}.reuse", "only with train (the recipe whose stages are linked from another's folder)")
    if cell.train and cell.agent != "bevdriver":
        raise _fail(f"{where}.train", f"a recipe trains a bevdriver checkpoint; the cell's agent is {cell.agent!r}")
    return cell


def _expand(where: str, d: dict) -> list[dict]:
    """A cell table with ``vary = {key = [values]}``: one table per combination, named NAME-value[-value]."""
    vary = d.get("vary")
    if vary is None:
        return [d]
    if not isinstance(vary, dict) or not vary:
        raise _fail(f"{where}.vary", "expected a table of KEY = [values]")
    for key, values in vary.items():
        if key not in CELL_KEYS - {"name", "vary"}:
            raise _fail(f"{where}.vary", f"unknown key {key!r}")
        if not isinstance(values, list) or not values:
            raise _fail(f"{where}.vary.{key}", "expected a non-empty list of values")
    base = {k: v for k, v in d.items() if k != "vary"}
    out = []
    for combo in itertools.product(*vary.values()):
        suffix = "-".join(f"{k}={v}" if isinstance(v, (int, float)) and not isinstance(v, bool)
                          else "+".join(map(str, v)) if isinstance(v, list) else str(v) for k, v in zip(vary, combo))
        out.append({**base, **dict(zip(vary, combo)), "name": f"{base.get('name', '')}-{suffix}",
                    "_varied": tuple(vary)})
    return out


def parse_sweep(text: str, source: str = "sweep") -> Sweep:
    """A Sweep from a sweep file's text; every mistake is one InputError naming its place."""
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(source, f"not TOML: {exc}") from None
    unknown = sorted(set(d) - TOP_KEYS)
    if unknown:
        raise _fail(source, f"unknown key(s) {', '.join(unknown)}: expected {', '.join(sorted(TOP_KEYS))}")
    if not isinstance(d.get("name"), str) or not NAME.match(d["name"]):
        raise _fail(f"{source}: name", "required: letters, digits and _.=+- (it names the sweep's folder)")
    workers = d.get("workers", 2)
    if not isinstance(workers, int) or isinstance(workers, bool) or not 1 <= workers <= 64:
        raise _fail(f"{source}: workers", f"expected an integer in [1, 64], got {workers!r}")
    cells_d = d.get("cells")
    if not isinstance(cells_d, list) or not cells_d or not all(isinstance(c, dict) for c in cells_d):
        raise _fail(f"{source}: cells", "required: one [[cells]] table or more")
    defaults = {k: v for k, v in d.items() if k in DEFAULT_KEYS}
    cells = []
    for k, cd in enumerate(cells_d):
        where = f"{source}: cells[{k}]" + (f" ({cd['name']})" if isinstance(cd.get("name"), str) else "")
        for one in _expand(where, cd):
            varied = one.pop("_varied", ())
            cells.append(replace(_cell(where, {**defaults, **one}), varied=varied))
    trained = {c.train for c in cells if c.train}
    for k, c in enumerate(cells):
        if c.reuse and (c.reuse not in trained or c.reuse == c.train):
            raise _fail(f"{source}: cell {c.name}: reuse", f"{c.reuse!r} is no other recipe a cell of this sweep "
                                                           f"trains (trained: {', '.join(sorted(trained))})")
        if c.reuse and not any(e.train == c.reuse for e in cells[:k]):
            raise _fail(f"{source}: cell {c.name}: reuse", f"the cell that trains {c.reuse!r} must come before it")
    names = [c.name for c in cells]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise _fail(f"{source}: cells", f"cell name(s) {', '.join(twice)} given twice")
    tables = []
    for k, td in enumerate(d.get("tables", [])):
        where = f"{source}: tables[{k}]"
        if not isinstance(td, dict) or sorted(set(td) - TABLE_KEYS):
            raise _fail(where, f"expected a table with {', '.join(sorted(TABLE_KEYS))}")
        if not isinstance(td.get("title"), str):
            raise _fail(f"{where}.title", "required: a string")
        chosen = []
        for pattern in _strings(f"{where}.cells", td.get("cells", [])):
            hit = [n for n in names if fnmatch.fnmatchcase(n, pattern) and n not in chosen]
            if not hit and not any(fnmatch.fnmatchcase(n, pattern) for n in names):
                raise _fail(f"{where}.cells", f"{pattern!r} names no cell (cells: {', '.join(names)})")
            chosen += hit
        tables.append(Table(td["title"], tuple(chosen), _strings(f"{where}.tiers", td.get("tiers", []), TIERS)))
    return Sweep(d["name"], tuple(cells), tuple(tables), workers, source, text)


def load_sweep(path: Path) -> Sweep:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such sweep file")
    return parse_sweep(path.read_text(), str(path))


def recipe_names() -> tuple[str, ...]:
    """The bevdriver recipes a cell's ``train`` may name (the bevdriver package, looked up by name as the
    ``bevdriver`` agent is: langauto does not import it)."""
    import importlib

    return tuple(sorted(importlib.import_module("bevdriver.recipe").PRESETS))


@dataclass
class SweepState:
    """``sweep.json``: per cell its status (pending, training, running, done, failed), the run's arguments,
    its wall time and its error."""

    path: Path
    cells: dict = field(default_factory=dict)

    @classmethod
    def read(cls, path: Path) -> "SweepState":
        cells = json.loads(path.read_text()).get("cells", {}) if path.exists() else {}
        return cls(path, cells)

    def set(self, name: str, **kw) -> None:
        self.cells[name] = {**self.cells.get(name, {}), **kw}
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"cells": self.cells}, indent=1, sort_keys=True))
        tmp.replace(self.path)


def check_sweep(sweep: Sweep, out: Path, check_run, workers: int, backend: str, address: str | None) -> None:
    """Everything that can be checked before anything runs: each cell's ``langauto run`` arguments
    (``check_run(argv)`` raises on a bad one), the recipes named, and ``out`` not another sweep's."""
    recipes = None
    for c in sweep.cells:
        if c.train:
            recipes = recipes if recipes is not None else recipe_names()
            if c.train not in recipes:
                raise _fail(f"{sweep.source}: cell {c.name}: train", f"unknown recipe {c.train!r}: expected "
                                                                      f"{', '.join(recipes)}")
        try:  # a trained cell's checkpoint does not exist yet: checked without it
            check_run(c.run_argv(out / "cells" / c.name, workers, backend, address))
        except Exception as exc:
            raise _fail(f"{sweep.source}: cell {c.name}", one_line(exc)) from None
    before = out / "sweep.toml"
    if before.exists():
        name = tomllib.loads(before.read_text()).get("name")
        if name != sweep.name:
            raise InputError(f"{out}: holds the sweep {name!r}, not {sweep.name!r}: use another --out")


def _train(recipe: str, folder: Path, log, reuse: Path | None = None) -> str:
    """Run (or resume) a bevdriver recipe into ``folder`` (linking ``reuse``'s shared stages); its last
    checkpoint folder."""
    exe = Path(sys.executable).with_name("bevdriver")
    cmd = [str(exe) if exe.exists() else "bevdriver", "recipe", recipe, "--out", str(folder), "--quiet"]
    if reuse is not None:
        cmd += ["--reuse", str(reuse)]
    log(f"  training: {' '.join(cmd)}")
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"bevdriver recipe {recipe} failed: {one_line(done.stderr)[-400:]}")
    return done.stdout.strip().splitlines()[-1]


def cell_ds(folder: Path) -> str:
    rows = read_results(folder / "results.jsonl")
    return f"DS {sum(r['ds'] for r in rows) / len(rows):.1f} over {len(rows)} rows" if rows else "no rows"


def run_sweep(sweep: Sweep, out: Path, run_cell, check_run, *, workers: int | None = None, backend: str = "local",
              address: str | None = None, log=print) -> dict[str, str]:
    """Run every cell not done yet (``run_cell(argv)`` is ``langauto run``: its exit code), in file order;
    returns each cell's status. A failing cell is recorded with its error and the others go on."""
    out = Path(out)
    workers = workers or sweep.workers
    check_sweep(sweep, out, check_run, workers, backend, address)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    (out / "sweep.toml").write_text(sweep.text)
    state = SweepState.read(out / "sweep.json")
    trained: dict[str, str] = {}
    n = len(sweep.cells)
    for k, c in enumerate(sweep.cells, 1):
        folder = out / "cells" / c.name
        head = f"[{k}/{n}] {c.name}"
        before = state.cells.get(c.name, {})
        try:
            ckpt = ""
            if c.train:
                if trained.get(c.train) == "":
                    raise RuntimeError(f"the recipe {c.train!r} failed above")
                if c.train not in trained:
                    state.set(c.name, status="training")
                    log(f"{head}: training {c.train}")
                    if c.reuse and not trained.get(c.reuse):  # the recipe it links from (an earlier cell's) failed
                        raise RuntimeError(f"reuse {c.reuse!r}: that recipe's training failed")
                    trained[c.train] = _train(c.train, out / "train" / c.train, log,
                                              out / "train" / c.reuse if c.reuse else None)
                ckpt = trained[c.train]
            argv = c.run_argv(folder, workers, backend, address, ckpt)
            if before.get("status") == "done" and before.get("argv") == argv and (folder / "results.jsonl").exists():
                state.set(c.name, status="done")  # (back from "training", where its recipe was only looked at)
                log(f"{head}: done (skipped: {cell_ds(folder)})")
                continue
            state.set(c.name, status="running", argv=argv, error="")
            log(f"{head}: running ({c.agent}, {' '.join(c.tiers)} x {c.reps})")
            t0 = time.perf_counter()
            code = run_cell(argv)
            wall = round(time.perf_counter() - t0, 1)
            if code == 130:  # interrupted (Ctrl-C): the sweep stops, the cell resumes next time
                state.set(c.name, status="pending")
                raise KeyboardInterrupt
            if code != 0:
                said = [ln for ln in (folder / "run.log").read_text().splitlines() if ln.strip()] \
                    if (folder / "run.log").exists() else []
                raise RuntimeError(f"langauto run exited {code}" + (f": {said[-1].strip()}" if said else ""))
            state.set(c.name, status="done", wall_s=wall)
            log(f"{head}: done in {wall:.0f} s ({cell_ds(folder)})")
        except Exception as exc:  # one cell's failure is that cell's; the sweep goes on
            state.set(c.name, status="failed", error=one_line(exc))
            log(f"{head}: failed: {one_line(exc)}")
            if c.train and c.train not in trained:  # its recipe failed: the cells that need it fail at once
                trained[c.train] = ""
    statuses = {c.name: state.cells.get(c.name, {}).get("status", "pending") for c in sweep.cells}
    done = sum(s == "done" for s in statuses.values())
    failed = [x for x, s in statuses.items() if s == "failed"]
    log(f"{sweep.name}: {done} of {n} cells done" + (f", failed: {', '.join(failed)}" if failed else ""))
    return statuses
