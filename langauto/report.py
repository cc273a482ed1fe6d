"""Summaries of a results file: tables per tier and town (mean and 95 % interval: over repetitions
where there are several, else a bootstrap over routes), infraction breakdowns, Markdown + CSV, and
PNG plots."""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

# two-sided 95 % Student t quantiles by degrees of freedom (1..30); normal beyond
_T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]
INFRACTIONS = ("collision_pedestrian", "collision_vehicle", "collision_layout", "red_light", "stop_sign")


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (0 for a single value)."""
    n = len(values)
    if n == 0:
        return math.nan, math.nan
    m = sum(values) / n
    if n == 1:
        return m, 0.0
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    t = _T95[n - 2] if n - 1 <= len(_T95) else 1.96
    return m, t * sd / math.sqrt(n)


BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0


def bootstrap_ci(values: list[float], samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED
                 ) -> tuple[float, float]:
    """Mean and the half-width of the percentile bootstrap's 95 % interval of the mean (resampling the
    values, seeded: the same values give the same interval); 0 for a single value."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return math.nan, math.nan
    if len(v) == 1:
        return float(v[0]), 0.0
    means = v[np.random.default_rng(seed).integers(0, len(v), (samples, len(v)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(v.mean()), float((hi - lo) / 2)


def interval(rows: list[dict], key: str) -> tuple[float, float, str]:
    """Mean of ``key`` and the half-width of its 95 % interval, with where the interval comes from:
    'reps' (Student t over the repetitions' means) where there are several repetitions, 'routes' (a
    bootstrap over the routes' values, each route's mean over its repetitions) with one, 'none' for
    one route once."""
    reps = _rep_means(rows, key)
    if len(reps) > 1:
        return (*mean_ci(reps), "reps")
    by_route = defaultdict(list)
    for r in rows:
        by_route[r["route_id"]].append(r[key])
    per_route = [sum(v) / len(v) for _, v in sorted(by_route.items())]
    if len(per_route) < 2:
        return (*mean_ci(per_route), "none")
    return (*bootstrap_ci(per_route), "routes")


def _rep_means(rows: list[dict], key: str) -> list[float]:
    """One value per repetition: the mean over that repetition's routes (the interval is over repetitions)."""
    by_rep = defaultdict(list)
    for r in rows:
        by_rep[r["rep"]].append(r[key])
    return [sum(v) / len(v) for _, v in sorted(by_rep.items())]


def sandbox_of(row: dict) -> str:
    """What held a row's agent: in-process (ours), bwrap, or none (a plain process: no OS sandbox; rows
    from before the sandbox say nothing and had none)."""
    if row.get("isolation") == "in-process":
        return "in-process"
    return str(row.get("sandbox", "none"))


def scenarios_of(row: dict) -> str:
    """Whether a row's route had its scenario events on (rows from before the events say nothing and had none)."""
    return str(row.get("scenarios", "off"))


def summarise(rows: list[dict]) -> list[dict]:
    """One line per (access level, tier, town), per tier over all towns, and overall: rows of different
    access levels never share a line."""
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for r in rows:
        level = r.get("access", "unknown")
        groups[(level, r["tier"], r["town"])].append(r)
        groups[(level, r["tier"], "all")].append(r)
        groups[(level, "all", "all")].append(r)
    order = {"tiny": 0, "short": 1, "long": 2, "all": 3}
    out = []
    for (level, tier, town), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 9),
                                                                          kv[0][2] == "all", kv[0][2])):
        line = {"access": level, "tier": tier, "town": town, "routes": len({r["route_id"] for r in rs}),
                "reps": len({r["rep"] for r in rs})}
        for key, name in (("ds", "DS"), ("rc", "RC"), ("is", "IS")):
            m, ci, line["interval"] = interval(rs, key)
            line[name] = m
            line[f"{name}_ci95"] = ci
        km = sum(r["distance_m"] for r in rs) / 1000.0
        for inf in INFRACTIONS:
            n = sum(r["infractions"].get(inf, 0) for r in rs)
            line[inf] = n
            line[f"{inf}_per_km"] = n / km if km > 0 else 0.0
        shown = sum(r.get("misleading_shown", 0) for r in rs)
        line["misleading_compliance"] = (sum(r.get("misleading_complied", 0) for r in rs) / shown) if shown else math.nan
        reached = sum(v[0] for r in rs for v in r.get("following", {}).values())
        line["following"] = (sum(v[1] for r in rs for v in r.get("following", {}).values()) / reached
                             if reached else math.nan)
        for family in sorted({f for r in rs for f in r.get("following", {})}):
            n = sum(r.get("following", {}).get(family, [0, 0])[0] for r in rs)
            line[f"following_{family}"] = sum(r.get("following", {}).get(family, [0, 0])[1] for r in rs) / n
        line["controls_clamped"] = sum(r.get("controls_clamped", 0) for r in rs)
        for cls in sorted({c for r in rs for c in r.get("collision_classes", {})}):
            line[f"collisions_{cls}"] = sum(r.get("collision_classes", {}).get(cls, 0) for r in rs)
        for kind in sorted({k for r in rs for k in r.get("notices", {})}):  # shown, then in contact with its actor
            line[f"notices_{kind}"] = sum(r.get("notices", {}).get(kind, [0, 0])[0] for r in rs)
            line[f"notices_{kind}_contact"] = sum(r.get("notices", {}).get(kind, [0, 0])[1] for r in rs)
        for kind in sorted({k for r in rs for k in r.get("fired", {})}):  # scenario events that fired
            line[f"fired_{kind}"] = sum(r.get("fired", {}).get(kind, 0) for r in rs)
        line["sandbox"] = "/".join(sorted({sandbox_of(r) for r in rs}))
        line["scenarios"] = "/".join(sorted({scenarios_of(r) for r in rs}))
        line["completed"] = sum(1 for r in rs if r["status"] == "Completed")
        line["failed"] = len(rs) - line["completed"]
        out.append(line)
    return out


INTERVALS = ("'± over' says where the interval comes from: reps, Student t over the repetitions' means; routes "
             "(one repetition), a bootstrap over the routes; none: one route once.")


def markdown(summary: list[dict], title: str = "LangAuto-SUMO results") -> str:
    head = ("| access | tier | town | routes x reps | ± over | DS | RC | IS | ped | veh | layout | red | stop | "
            "infr./km | misleading ok | following | done | sandbox | events |")
    lines = [f"# {title}", "", head, "|" + "---|" * 19]
    for s in summary:
        per_km = sum(s[f"{k}_per_km"] for k in INFRACTIONS)
        mis = "n/a" if math.isnan(s["misleading_compliance"]) else f"{100 * s['misleading_compliance']:.0f}%"
        fol = "n/a" if math.isnan(s["following"]) else f"{100 * s['following']:.0f}%"
        lines.append(f"| {s['access']} | {s['tier']} | {s['town']} | {s['routes']} x {s['reps']} | {s['interval']} | "
                     f"{s['DS']:.1f} ± {s['DS_ci95']:.1f} | {s['RC']:.1f} ± {s['RC_ci95']:.1f} | "
                     f"{s['IS']:.3f} ± {s['IS_ci95']:.3f} | {s['collision_pedestrian']} | {s['collision_vehicle']} | "
                     f"{s['collision_layout']} | {s['red_light']} | {s['stop_sign']} | {per_km:.2f} | {mis} | {fol} | "
                     f"{s['completed']}/{s['completed'] + s['failed']} | {s['sandbox']} | {s['scenarios']} |")
    lines += ["", f"DS, RC in percent, IS in 0..1: mean ± half-width of the 95 % interval; {INTERVALS} Infractions "
                  "are counts over all "
                  "routes and repetitions. access: the agent's access level (sensors, labels, privileged); only "
                  "sensors rows are leaderboard rows. following: genuine navigation instructions carried out where "
                  "they asked, of those reached (per instruction family in summary.csv). sandbox: what held the agent "
                  "(bwrap; none: a plain process, which can read its user's files; in-process: ours). events: the "
                  "routes' scenario events on or off (how often each kind fired: fired_* in summary.csv)."]
    return "\n".join(lines) + "\n"


LEVELS = ("tier", "town", "all")


def table(runs: list[tuple[str, list[dict]]], by: str = "tier") -> str:
    """One Markdown table over several runs (``(name, rows)`` each, summarised apart): a line per run and
    access level per tier (``by="tier"``), per tier and town (``"town"``) or overall (``"all"``)."""
    if by not in LEVELS:
        raise ValueError(f"by {by!r}: expected one of {', '.join(LEVELS)}")
    lines = ["| agent | access | tier | town | routes x reps | ± over | DS | RC | IS | ped | veh | layout | red | "
             "stop | infr./km | done | sandbox | events |", "|" + "---|" * 18]
    for name, rows in runs:
        for s in summarise(rows):
            keep = {"tier": s["tier"] != "all" and s["town"] == "all", "town": s["tier"] != "all" and s["town"] != "all",
                    "all": s["tier"] == "all"}[by]
            if not keep:
                continue
            per_km = sum(s[f"{k}_per_km"] for k in INFRACTIONS)
            lines.append(f"| {name} | {s['access']} | {s['tier']} | {s['town']} | {s['routes']} x {s['reps']} | "
                         f"{s['interval']} | {s['DS']:.1f} ± {s['DS_ci95']:.1f} | {s['RC']:.1f} ± {s['RC_ci95']:.1f} | "
                         f"{s['IS']:.3f} ± {s['IS_ci95']:.3f} | {s['collision_pedestrian']} | "
                         f"{s['collision_vehicle']} | {s['collision_layout']} | {s['red_light']} | {s['stop_sign']} | "
                         f"{per_km:.2f} | {s['completed']}/{s['completed'] + s['failed']} | {s['sandbox']} | "
                         f"{s['scenarios']} |")
    return "\n".join(lines) + "\n"


def write_reports(rows: list[dict], out_dir: Path, title: str = "LangAuto-SUMO results") -> dict[str, Path]:
    out_dir = Path(out_dir)
    summary = summarise(rows)
    paths = {"md": out_dir / "summary.md", "csv": out_dir / "summary.csv"}
    paths["md"].write_text(markdown(summary, title))
    with paths["csv"].open("w", newline="") as f:
        names = list(dict.fromkeys(k for s in summary for k in s)) or ["access", "tier"]
        w = csv.DictWriter(f, fieldnames=names, restval="")
        w.writeheader()
        for s in summary:
            w.writerow({k: (round(v, 4) if isinstance(v, float) else v) for k, v in s.items()})
    paths.update(_plots(summary, out_dir))
    return paths


def bar_plots(lines: list[dict], labels: list[str], out_dir: Path, names: tuple[str, str], what: str) -> dict[str, Path]:
    """Two PNGs over summary ``lines`` (one bar each, ``labels`` under them): DS with its 95 % interval
    (``names[0]``) and infractions per km stacked by class (``names[1]``); ``what`` ends their titles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    width = (max(5, 0.8 * len(lines) + 2), 3.5)
    fig, ax = plt.subplots(figsize=width)
    ax.bar(range(len(lines)), [s["DS"] for s in lines], yerr=[s["DS_ci95"] for s in lines], color="#3b7dd8",
           capsize=3)
    ax.set_xticks(range(len(lines)), labels, fontsize=8)
    ax.set_ylabel("Driving score")
    ax.set_ylim(0, 105)
    ax.set_title(f"DS (95 % interval); {what}", fontsize=9)
    fig.tight_layout()
    out["ds_png"] = out_dir / names[0]
    fig.savefig(out["ds_png"], dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=width)
    bottom = [0.0] * len(lines)
    for inf in INFRACTIONS:
        vals = [s[f"{inf}_per_km"] for s in lines]
        ax.bar(range(len(lines)), vals, bottom=bottom, label=inf.replace("collision_", ""))
        bottom = [b + v for b, v in zip(bottom, vals)]
    ax.set_xticks(range(len(lines)), labels, fontsize=8)
    ax.set_ylabel("infractions per km")
    ax.legend(fontsize=7)
    ax.set_title(f"Infractions per km; {what}", fontsize=9)
    fig.tight_layout()
    out["infractions_png"] = out_dir / names[1]
    fig.savefig(out["infractions_png"], dpi=100)
    plt.close(fig)
    return out


def _plots(summary: list[dict], out_dir: Path) -> dict[str, Path]:
    towns = [s for s in summary if s["town"] != "all"]
    if not towns:
        return {}
    several = len({s["access"] for s in towns}) > 1
    labels = [f"{s['town']}\n{s['tier']}" + (f"\n{s['access']}" if several else "") for s in towns]
    levels = ", ".join(sorted({s["access"] for s in towns}))
    return bar_plots(towns, labels, out_dir, ("ds_per_town.png", "infractions_per_km.png"), f"access: {levels}")
