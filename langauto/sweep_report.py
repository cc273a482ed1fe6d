"""``langauto report SWEEP_DIR``: a sweep's tables (Markdown, CSV, PNG) and each cell in the CARLA
leaderboard's results layout.

Each table of the sweep file (or, without any, one of every cell) has a row per cell and tier: DS,
RC and IS with their 95 % interval and where it comes from (over repetitions where there are
several, a bootstrap over routes with one: ``langauto.report.interval``), misleading compliance,
the navigation instructions followed and infractions per km. Under it, per tier, whether the best
row's DS interval clears every other's: only then is it bold. Cells that vary ``frequency`` give
the DS-vs-frequency table and plot.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from langauto.leaderboard import write_results_json
from langauto.report import INFRACTIONS, INTERVALS, bar_plots, summarise
from langauto.runner import read_results
from langauto.sweep import Cell, Sweep, SweepState, Table, parse_sweep

ORDER = {"tiny": 0, "short": 1, "long": 2}


def _lines(rows: list[dict]) -> dict[str, dict]:
    """tier -> its summary line (every town, every access level the rows have: the first)."""
    return {s["tier"]: s for s in summarise(rows) if s["tier"] != "all" and s["town"] == "all"}


def _pct(v: float) -> str:
    return "n/a" if math.isnan(v) else f"{100 * v:.0f}%"


def _verdict(tier: str, entries: list[tuple[str, dict]]) -> tuple[str, str]:
    """(the cell whose DS interval clears every other's, or ''; the sentence saying so)."""
    if len(entries) < 2:
        return "", ""
    bare = [name for name, s in entries if s["interval"] == "none"]
    if bare:  # one route once has no interval at all: nothing to compare with
        return "", f"{tier}: no interval for {', '.join(bare)} (one route once): no winner on this evidence"
    ranked = sorted(entries, key=lambda e: -e[1]["DS"])
    (best, b), rest = ranked[0], ranked[1:]
    overlap = [name for name, s in rest if s["DS"] + s["DS_ci95"] >= b["DS"] - b["DS_ci95"]]
    if overlap:
        return "", (f"{tier}: {best}'s DS interval ({b['DS']:.1f} ± {b['DS_ci95']:.1f}) overlaps "
                    f"{', '.join(overlap)}'s: no winner on this evidence")
    return best, f"{tier}: {best} is above every other row (its DS interval clears theirs)"


def table_md(table: Table, runs: dict[str, list[dict]], sweep: Sweep) -> list[str]:
    out = [f"## {table.title}", "",
           "| cell | agent | access | tier | routes x reps | ± over | DS | RC | IS | misleading ok | following | "
           "infr./km | done |", "|" + "---|" * 13]
    by_tier: dict[str, list[tuple[str, dict]]] = {}
    for name in table.cells:
        for tier, s in _lines(runs.get(name, [])).items():
            if not table.tiers or tier in table.tiers:
                by_tier.setdefault(tier, []).append((name, s))
    notes = []
    for tier in sorted(by_tier, key=lambda t: ORDER.get(t, 9)):
        winner, note = _verdict(tier, by_tier[tier])
        for name, s in by_tier[tier]:
            ds = f"{s['DS']:.1f} ± {s['DS_ci95']:.1f}"
            per_km = sum(s[f"{k}_per_km"] for k in INFRACTIONS)
            out.append(f"| {name} | {sweep.cell(name).agent} | {s['access']} | {tier} | {s['routes']} x {s['reps']} | "
                       f"{s['interval']} | {f'**{ds}**' if name == winner else ds} | {s['RC']:.1f} ± {s['RC_ci95']:.1f} | "
                       f"{s['IS']:.3f} ± {s['IS_ci95']:.3f} | {_pct(s['misleading_compliance'])} | "
                       f"{_pct(s['following'])} | {per_km:.2f} | {s['completed']}/{s['completed'] + s['failed']} |")
        if note:
            notes.append(f"- {note}")
    missing = [n for n in table.cells if not runs.get(n)]
    if missing:
        notes.append(f"- no rows yet: {', '.join(missing)}")
    return out + ([""] + notes if notes else []) + [""]


def _curve_key(c: Cell) -> tuple:
    return (c.agent, c.checkpoint, c.train, c.instructions, c.tiers, c.towns, c.route_seed, c.scenarios,
            json.dumps(c.agent_options, sort_keys=True))


def _curve_label(key: tuple, keys: list[tuple]) -> str:
    """``agent (instructions)``, with whatever else tells this curve from the others (tiers, checkpoint, ...)."""
    names = ("agent", "checkpoint", "train", "instructions", "tiers", "towns", "route_seed", "scenarios", "options")
    differ = [i for i in range(len(names)) if len({k[i] for k in keys}) > 1 and i not in (0, 3)]
    extra = [f"{names[i]} {'+'.join(key[i]) if isinstance(key[i], tuple) else key[i]}" for i in differ]
    return f"{key[0]} ({', '.join([key[3], *extra])})"


def frequency_curves(sweep: Sweep, runs: dict[str, list[dict]]) -> dict[str, list[tuple[float, dict, str]]]:
    """For cells that vary ``frequency``: per group of otherwise equal cells (those that keep frequency 1
    too; named by their agent and instructions), (frequency, the cell's overall summary line, its name) by
    frequency."""
    groups: dict[tuple, list[tuple[float, dict, str]]] = {}
    varied = {_curve_key(c) for c in sweep.cells if "frequency" in c.varied}
    for c in sweep.cells:  # with the cells of the same settings that keep the default frequency
        if _curve_key(c) in varied and runs.get(c.name):
            line = next(s for s in summarise(runs[c.name]) if s["tier"] == "all")
            pts = groups.setdefault(_curve_key(c), [])
            if all(f != c.frequency for f, _s, _n in pts):
                pts.append((c.frequency, line, c.name))
    return {_curve_label(k, list(groups)): sorted(v, key=lambda e: e[0]) for k, v in groups.items()}


def sweep_report(out: Path) -> tuple[str, dict[str, Path]]:
    """Write ``out/report/`` (report.md, cells.csv, PNGs) and ``out/cells/*/leaderboard.json``; returns the
    Markdown and the paths written."""
    out = Path(out)
    sweep = parse_sweep((out / "sweep.toml").read_text(), str(out / "sweep.toml"))
    state = SweepState.read(out / "sweep.json")  # (read before the leaderboard files, which say if a cell is done)
    runs, paths = {}, {}
    for c in sweep.cells:
        f = out / "cells" / c.name / "results.jsonl"
        runs[c.name] = read_results(f) if f.exists() else []
        if runs[c.name]:  # a cell not done yet is an unfinished entry (its progress counts what it has)
            done = state.cells.get(c.name, {}).get("status") == "done"
            paths[f"leaderboard_{c.name}"] = write_results_json(runs[c.name], f.parent / "leaderboard.json",
                                                                finished=done)
    md = [f"# Sweep {sweep.name}", "", "| cell | agent | status | rows | wall (s) |", "|---|---|---|---|---|"]
    for c in sweep.cells:
        st = state.cells.get(c.name, {})
        md.append(f"| {c.name} | {c.agent} | {st.get('status', 'pending')}"
                  f"{': ' + st['error'] if st.get('error') else ''} | {len(runs[c.name])} | {st.get('wall_s', '')} |")
    md.append("")
    for table in sweep.tables or (Table("All cells", tuple(c.name for c in sweep.cells)),):
        md += table_md(table, runs, sweep)
    curves = frequency_curves(sweep, runs)
    if curves:
        md += ["## DS vs instruction frequency", "", "| agent (instructions) | frequency | DS | ± over | cell |",
               "|---|---|---|---|---|"]
        for label, pts in curves.items():
            md += [f"| {label} | x{f:g} | {s['DS']:.1f} ± {s['DS_ci95']:.1f} | {s['interval']} | {name} |"
                   for f, s, name in pts]
        md.append("")
    md += [f"DS, RC in percent, IS in 0..1: mean ± half-width of the 95 % interval; {INTERVALS} Each cell is also "
           "in the CARLA leaderboard's results layout: cells/NAME/leaderboard.json.", ""]
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    text = "\n".join(md)
    (rep / "report.md").write_text(text)
    paths["md"] = rep / "report.md"
    paths["csv"] = _csv(sweep, runs, rep / "cells.csv")
    paths.update(_plots(sweep, runs, curves, rep))
    return text, paths


def _csv(sweep: Sweep, runs: dict[str, list[dict]], path: Path) -> Path:
    lines = [{"cell": c.name, "agent": c.agent, "instructions": c.instructions, "frequency": c.frequency, **s}
             for c in sweep.cells for s in summarise(runs[c.name]) if s["town"] == "all"] if runs else []
    with path.open("w", newline="") as f:
        names = list(dict.fromkeys(k for line in lines for k in line)) or ["cell"]
        w = csv.DictWriter(f, fieldnames=names, restval="")
        w.writeheader()
        for line in lines:
            w.writerow({k: (round(v, 4) if isinstance(v, float) else v) for k, v in line.items()})
    return path


def _plots(sweep: Sweep, runs: dict[str, list[dict]], curves: dict, rep: Path) -> dict[str, Path]:
    bars = [(c.name, tier, s) for c in sweep.cells for tier, s in sorted(_lines(runs[c.name]).items(),
                                                                          key=lambda kv: ORDER.get(kv[0], 9))]
    out = bar_plots([s for _n, _t, s in bars], [f"{n}\n{t}" for n, t, _s in bars], rep,
                    ("ds_per_tier.png", "infractions_per_km.png"), "per cell and tier") if bars else {}
    if curves:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.6))
        for label, pts in curves.items():
            ax.errorbar([f for f, _s, _n in pts], [s["DS"] for _f, s, _n in pts],
                        yerr=[s["DS_ci95"] for _f, s, _n in pts], marker="o", capsize=3, label=label)
        ax.set_xlabel("instructions per manoeuvre (x LangAuto's)")
        ax.set_ylabel("Driving score")
        ax.set_ylim(0, 105)
        ax.legend(fontsize=7)
        fig.tight_layout()
        out["frequency_png"] = rep / "ds_vs_frequency.png"
        fig.savefig(out["frequency_png"], dpi=100)
        plt.close(fig)
    return out
