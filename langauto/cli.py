"""``langauto``: one command line with sub-commands (``langauto --help``).

One error boundary: a mistake in the command line ends in one ``error: ...`` line on stderr and
exit 2; bad input (a file that is not what it should be, a scenario that does not fit its network)
in one ``error: ...`` line and exit 1. ``--debug`` (anywhere on the line) adds the traceback. Options
are checked where they are parsed (their ``type=``), before anything runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from langauto.errors import InputError, UsageError, one_line, reported
from langauto.options import (Parser, agent_name, agent_option, existing_dir, existing_file, map_ref, nonneg_float,
                              nonneg_int, out_dir, out_file, positive_float, positive_int, route_seed, run_dir, run_or_sweep_dir,
                              weather_name)

RIGS = ("default", "tiny", "lmdrive")  # sumo_scenarios.sensors.rig.PRESETS' names (a test keeps them the same)
MAX_REPS = 1000
MAX_WORKERS = 256


def check_agent_importable(name: str, where: str = "langauto run: argument --agent") -> None:
    """Import ``--agent``'s module and find its class in a throw-away process (never in the harness's),
    so a typo fails the command at once instead of every route; UsageError otherwise."""
    import subprocess

    from langauto.agents import BUILTIN, IN_PROCESS, agent_spec

    if name in IN_PROCESS:
        return
    module, _, cls = agent_spec(name).partition(":")
    env = dict(os.environ)
    paths = [os.getcwd(), *(p for p in sys.path if p and os.path.isdir(p))]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    code = ("import importlib, sys\n"
            "m = importlib.import_module(sys.argv[1])\n"
            "c = getattr(m, sys.argv[2], None)\n"
            "sys.exit(0 if isinstance(c, type) else 3)\n")
    try:
        proc = subprocess.run([sys.executable, "-c", code, module, cls], env=env, capture_output=True, text=True,
                              timeout=120, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise UsageError(f"{where}: importing {module} took more than 120 s") from None
    if proc.returncode == 3:
        raise UsageError(f"{where}: module {module} has no class {cls!r}")
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["it failed"])[-1]
        hint = " (the bevdriver agent is not installed)" if name in BUILTIN else ""
        raise UsageError(f"{where}: cannot import {module}{hint}: {last}")


def check_agent_starts(cfg) -> str | None:
    """Start ``cfg``'s agent once with its options (through the process boundary, as a route would) and
    close it, so an agent that cannot start (an unknown option, a broken checkpoint) fails the command
    with one error instead of every route; UsageError otherwise. Returns the rig the agent declares
    it was trained on (None: any)."""
    from langauto.agents.process import AgentFailure, start_agent

    try:
        agent = start_agent(cfg.agent, cfg.agent_options, cfg.agent_step_timeout_s, cfg.agent_first_step_timeout_s,
                            cfg.sandbox)
        agent.close()
        return agent.rig
    except AgentFailure as exc:
        raise UsageError(f"langauto run: the agent {cfg.agent!r} does not start: "
                         f"{(exc.detail.strip().splitlines() or ['(no message)'])[0]}") from None  # not its traceback
    except Exception as exc:  # one of ours, built in this process
        raise UsageError(f"langauto run: the agent {cfg.agent!r} does not start: {type(exc).__name__}: "
                         f"{one_line(exc)}") from None


def _stored_rig(out: Path) -> str | None:
    """The rig a resumed run folder was started with (its config.json), if any."""
    try:
        rig = json.loads((out / "config.json").read_text())["run"]["rig"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return rig if isinstance(rig, str) else None


def _towns_build(args) -> int:
    import shutil

    from towns import TOWN_NAMES, build_town, is_map_file, map_label, resolve_net
    from towns.compile import convert_opendrive

    if args.opendrive:
        if args.name or args.all:
            raise UsageError("langauto towns build: give a NAME, --all or --opendrive FILE, not several")
        print(convert_opendrive(Path(args.opendrive), Path(args.out) if args.out else None))
        return 0
    if args.name and args.all:
        raise UsageError("langauto towns build: give a NAME or --all, not both")
    names = TOWN_NAMES if args.all or not args.name else [args.name]
    for name in names:
        if name in TOWN_NAMES:
            files = build_town(name, Path(args.out) if args.out else None)
        elif name.endswith(".xodr"):
            net = convert_opendrive(Path(name), Path(args.out) if args.out else None)
            files = resolve_net(net)
        else:
            files = resolve_net(name)
            from towns.netfile import read_net

            read_net(files.net)  # a file that is not a readable network fails here
            if args.out and is_map_file(name):
                out = Path(args.out)
                out.mkdir(parents=True, exist_ok=True)
                label = map_label(name)
                shutil.copyfile(files.net, out / f"{label}.net.xml")
                if files.poly:
                    shutil.copyfile(files.poly, out / f"{label}.poly.xml")
                files = resolve_net(out / f"{label}.net.xml")
        print(f"{map_label(name)}: {files.net}" + (f"  {files.poly}" if files.poly else ""))
    return 0


def _towns_stats(args) -> int:
    from towns import TOWN_NAMES, map_label, resolve_net
    from towns.carla import CARLA, check
    from towns.netfile import net_stats

    refs = args.net or list(TOWN_NAMES)
    rows = []
    for ref in refs:
        files = resolve_net(ref)
        stats = net_stats(files.net)
        carla = CARLA.get(ref)
        rows.append({"town": map_label(ref), "net": str(files.net), "ours": stats.as_dict(),
                     "carla": vars(carla) if carla else None, "failures": check(ref, stats) if carla else []})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    head = f"{'town':<8} {'extent m':>17} {'inters.':>9} {'signals':>9} {'lane-km':>11} {'max ln':>7} " \
           f"{'crossings':>10} {'rb':>3} {'stop':>5}  check"
    print(head)
    print("-" * len(head))
    for r in rows:
        o, c = r["ours"], r["carla"]

        def pair(key, fmt="{:.0f}"):
            ours = fmt.format(o[key])
            return ours if c is None else f"{ours}/{fmt.format(c[key])}"

        extent = f"{o['extent_x_m']:.0f}x{o['extent_y_m']:.0f}" + (
            "" if c is None else f"/{c['extent_x_m']:.0f}x{c['extent_y_m']:.0f}")
        status = "n/a" if c is None else ("ok" if not r["failures"] else "FAIL: " + "; ".join(r["failures"]))
        print(f"{r['town']:<8} {extent:>17} {pair('intersections'):>9} {pair('signalised'):>9} "
              f"{pair('lane_km', '{:.1f}'):>11} {pair('max_lanes_per_direction'):>7} {pair('crossings'):>10} "
              f"{o['roundabouts']:>3} {o['stop_junctions']:>5}  {status}")
    print("\nours/CARLA; extent and counts must lie within +/-35 % of CARLA's, max lanes equal.")
    return 0 if all(not r["failures"] for r in rows) else 1


def _towns_scene(args) -> int:
    from sumo_scenarios.sensors.scene import load_scene, to_trimesh
    from towns import map_label, resolve_net

    scene = load_scene(resolve_net(args.name))
    out = Path(args.out or f"{map_label(args.name)}.glb")
    out.parent.mkdir(parents=True, exist_ok=True)
    to_trimesh(scene).export(out)
    counts = {}
    from sumo_scenarios.sensors.semantic import NAMES

    for cls in scene.sem.tolist():
        counts[NAMES[cls]] = counts.get(NAMES[cls], 0) + 1
    print(f"wrote {out}: {len(scene.tris)} triangles (" + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ")")
    return 0


def _scenario_check(args) -> int:
    """Every file gets its verdict (ok / error, and warnings); exit 1 if any failed."""
    import traceback

    from sumo_scenarios.scenario import ScenarioError, load_scenario

    bad = 0
    for f in args.files:
        try:
            sc = load_scenario(f)
        except ScenarioError as exc:
            print(f"error: {one_line(exc)}", file=sys.stderr)
            bad += 1
            continue
        except Exception as exc:  # an unforeseen failure on one file must not leave the others unchecked
            if args.debug:
                traceback.print_exc()
            print(f"error: {f}: {one_line(f'{type(exc).__name__}: {exc}')}", file=sys.stderr)
            bad += 1
            continue
        for w in sc.warnings:
            print(f"warning: {one_line(w)}", file=sys.stderr)
        kinds = ", ".join(e.kind for e in sc.events) or "no events"
        print(f"ok: {f}: {sc.map_ref}, seed {sc.seed}, {sc.duration_s:.0f} s, {kinds}"
              + (f" ({len(sc.warnings)} warning{'s' if len(sc.warnings) > 1 else ''})" if sc.warnings else ""))
    if len(args.files) > 1:
        print(f"{len(args.files) - bad} of {len(args.files)} files ok")
    return 1 if bad else 0


def _demo(args) -> int:
    from langauto.demo import main as demo_main

    demo_main(Path(args.scenario) if args.scenario else None, Path(args.record) if args.record else None, args.agent)
    return 0


def _render(args) -> int:
    from langauto.render import _same_map, main as render_main

    if args.town and args.scenario:
        from sumo_scenarios.scenario import load_scenario

        sc = load_scenario(args.scenario, check_net=False)
        if not _same_map(sc.map_ref, args.town):
            raise UsageError(f"langauto render: --town {args.town} but {args.scenario} drives in {sc.map_ref}: "
                             "give one of them")

    render_main(args.town, args.scenario, args.weather, Path(args.out), args.step, args.rig,
                Path(args.record) if args.record else None)
    return 0


def _routes_make(args) -> int:
    from langauto.routes import DEFAULT_COUNTS, benchmark_routes, default_route_file, save_routes, training_routes
    from towns import TOWN_NAMES, is_map_file

    towns = tuple(args.towns or TOWN_NAMES)
    if args.split == "bench":
        tiers = [args.tier] if args.tier else list(DEFAULT_COUNTS)
        if not args.out and any(is_map_file(t) for t in towns):
            raise UsageError("langauto routes make: routes on your own maps need --out (the default overwrites the "
                             "committed benchmark files)")
        one_file = bool(args.out) and len(tiers) == 1
        _check_out(args.out, one_file)
        for tier in tiers:
            counts = {tier: args.count or DEFAULT_COUNTS[tier]}
            routes = benchmark_routes(towns, counts, args.seed)
            out = Path(args.out) if one_file else (
                Path(args.out) / f"langauto_{tier}.json" if args.out else default_route_file(tier))
            save_routes(routes, out)
            print(f"{out}: {len(routes)} {tier} routes")
    else:
        _check_out(args.out, True)
        routes = training_routes(towns, args.count or 2, args.seed, args.split, not args.no_holdout)
        if not routes:
            raise UsageError(f"langauto routes make: no {args.split} routes: the towns asked for are held out "
                             "(add --no-holdout)")
        out = Path(args.out or f"{args.split}_routes.json")
        save_routes(routes, out)
        print(f"{out}: {len(routes)} {args.split} routes")
    return 0


def _check_out(out: str | None, one_file: bool) -> None:
    if not out:
        return
    try:
        (out_file(".json") if one_file else out_dir)(out)
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"langauto routes make: argument --out: {exc}") from None


def _routes_show(args) -> int:
    from langauto.routes import default_route_file, load_routes
    from towns import map_label

    path = Path(args.file) if args.file else default_route_file(args.tier or "tiny")
    routes = load_routes(path)
    if not routes:
        raise InputError(f"{path}: no routes in the file")
    wanted = {map_label(t) for t in args.towns or ()}
    for r in routes:
        if args.towns and r.town not in args.towns and map_label(r.town) not in wanted:
            continue
        turns = " ".join(f"{m.option}" + (f"@{m.junction}" if m.junction else "") +
                         (f"#{m.exit_number}" if m.exit_number else "") for m in r.manoeuvres
                         if m.option != "LANEFOLLOW")
        print(f"{r.id:<20} {map_label(r.town)} {r.tier:<5} {r.length_m:7.1f} m  {r.weather:<16} {turns}")
    return 0


def _select(routes, towns) -> list:
    from towns import map_label

    if not towns:
        return list(routes)
    wanted = set(towns) | {map_label(t) for t in towns}
    return [r for r in routes if r.town in wanted or map_label(r.town) in wanted]


def _scenario_routes(paths: list[str]) -> list:
    """Each scenario file named (a folder: its *.toml files, sorted) as a benchmark route; each checked
    now, and two of one name refused (a row per scenario, keyed by its name)."""
    from langauto.routes import scenario_task

    files = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.toml"))
            if not found:
                raise InputError(f"{p}: no scenario files (*.toml) in the folder")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such scenario file or folder")
    routes, seen = [], {}
    for f in files:
        route = scenario_task(f)
        if route.id in seen:
            raise InputError(f"{f}: scenario name {route.id!r} is also {seen[route.id]}'s: a suite needs one name each")
        seen[route.id] = f
        routes.append(route)
    return routes


def _sandbox(mode: str, agent: str) -> str:
    """``--sandbox``, resolved once for the run: bwrap or none (auto: bwrap where it works, said once if not)."""
    from langauto.agents import IN_PROCESS
    from langauto.agents.sandbox import bwrap_problem, resolve

    if agent in IN_PROCESS:
        return "none"  # ours, in the route's process: no worker to put in a sandbox
    try:
        chosen = resolve(mode)
    except ValueError as exc:
        raise UsageError(f"langauto run: argument --sandbox: {exc}") from None
    if mode == "auto" and chosen == "none":
        print(f"langauto run: no sandbox: {bwrap_problem()}; the agent runs as a plain process, which can read "
              "its user's files (--sandbox none: the same, without this note)", file=sys.stderr)
    return chosen


def _drawn_seed(out: Path) -> int:
    """``--route-seed random``'s seed: drawn from the OS for a new run folder, read back from the
    config.json of one that ended (``route_seed_drawn``); a folder whose random run was stopped before
    its end has no seed to read (it was never written down): refused."""
    import secrets

    from langauto.dataset import read_json
    from langauto.options import MAX_ROUTE_SEED
    from langauto.runner import read_results

    config = out / "config.json"
    before = read_json(config) if config.exists() else {}
    if isinstance(before.get("route_seed_drawn"), int) and not isinstance(before["route_seed_drawn"], bool):
        return before["route_seed_drawn"]
    if (out / "results.jsonl").exists() and read_results(out / "results.jsonl"):
        raise UsageError(f"langauto run: argument --route-seed: {out} holds a run that was stopped before its end "
                         "(a random seed is written down only when the run ends, so its routes cannot be made "
                         "again): use a new --out folder")
    return secrets.randbelow(MAX_ROUTE_SEED + 1)


def _run(args) -> int:
    from langauto.instructions import PRESETS as INSTRUCTION_PRESETS
    from langauto.report import sandbox_of, write_reports
    from langauto.routes import default_route_file, load_routes
    from langauto.runner import RunConfig, pending_runs, read_results, run_benchmark

    if args.address and args.backend != "ray":
        raise UsageError("langauto run: argument --address: only with --backend ray")
    if args.route_seed is not None and args.routes:
        raise UsageError("langauto run: give --routes or --route-seed, not both")
    if args.scenario and (args.routes or args.route_seed is not None or args.towns):
        raise UsageError("langauto run: argument --scenario: the scenario files are the routes (no --routes, "
                         "--route-seed or --towns with it)")
    drawn = _drawn_seed(Path(args.out)) if args.route_seed == "random" else None
    if args.scenario:
        routes = _scenario_routes(args.scenario)
    elif args.route_seed is not None:  # fresh routes no agent has seen (the committed files are public)
        from langauto.routes import DEFAULT_COUNTS, benchmark_routes
        from towns import TOWN_NAMES

        towns = tuple(args.towns or TOWN_NAMES)
        routes = benchmark_routes(towns, {t: DEFAULT_COUNTS[t] for t in args.tier},
                                  drawn if drawn is not None else args.route_seed)
    else:
        files = [Path(args.routes)] if args.routes else [default_route_file(t) for t in args.tier]
        routes = _select([r for f in files for r in load_routes(f)], args.towns)
    if not routes:
        raise UsageError("langauto run: no routes selected (check --towns, --tier and --routes)")
    check_agent_importable(args.agent)  # before any route runs
    options = _agent_options(args)
    cfg = RunConfig(agent=args.agent, reps=args.reps, seed=args.seed,
                    instructions=dataclasses.replace(INSTRUCTION_PRESETS[args.instructions],
                                                     frequency=args.instruction_frequency),
                    traffic_scale=args.traffic_scale,
                    pedestrians=args.pedestrians, rig=args.rig or _stored_rig(Path(args.out)) or "default",
                    record_dir=str(Path(args.out) / "recordings") if args.record else "",
                    wall_timeout_s=args.wall_timeout_s, agent_options=options,
                    agent_step_timeout_s=args.agent_step_timeout_s,
                    agent_first_step_timeout_s=args.agent_first_step_timeout_s, episode_logs=args.episode_logs,
                    route_seed=args.route_seed, video_dir=str(Path(args.out) / "videos") if args.video else "",
                    sandbox=_sandbox(args.sandbox, args.agent), scenarios=args.scenarios == "on")
    if args.sandbox == "bwrap":  # asked for (a leaderboard run): no row of the folder may have run without it
        results = Path(args.out) / "results.jsonl"
        bare = [r for r in (read_results(results) if results.is_file() else [])
                if sandbox_of(r) not in ("bwrap", "in-process")]
        if bare:
            raise UsageError(f"langauto run: argument --sandbox: {args.out} holds {len(bare)} rows whose agent ran "
                             "without bubblewrap: use a new --out folder for a --sandbox bwrap run (--sandbox auto "
                             "resumes it, each row saying what held its agent)")
    if not args.address and pending_runs(routes, cfg.reps, Path(args.out)):  # before any route runs (a cluster's
        trained_on = check_agent_starts(cfg)  # workers, not this machine, start it there; a finished run resumes
        if trained_on and args.rig and args.rig != trained_on and not args.rig_override:  # with none)
            raise UsageError(f"langauto run: argument --rig: the agent {args.agent!r} was trained on the "
                             f"{trained_on!r} rig, not {args.rig!r}: leave --rig out (it renders the agent's "
                             "rig), or add --rig-override to render another one")
        if trained_on and not args.rig:
            cfg = dataclasses.replace(cfg, rig=trained_on)
    rows = run_benchmark(routes, cfg, Path(args.out), workers=args.workers, progress=not args.quiet,
                         backend=args.backend, address=args.address, drawn_seed=drawn)
    tiers = "scenario files" if args.scenario else ", ".join(args.tier)
    paths = write_reports(rows, Path(args.out), f"LangAuto-SUMO: {args.agent}, {tiers}")
    print(paths["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in [Path(args.out) / "results.jsonl", *paths.values()]))
    return 0


def _report(args) -> int:
    sweeps = [d for d in args.runs if (Path(d) / "sweep.toml").is_file()]
    if sweeps and len(args.runs) > 1:
        raise UsageError("langauto report: a sweep folder is reported alone (its cells are its runs)")
    if sweeps:
        from langauto.sweep_report import sweep_report

        text, paths = sweep_report(Path(sweeps[0]))
        print(text)
        print("wrote " + ", ".join(str(p) for k, p in paths.items() if not k.startswith("leaderboard_"))
              + f" and {sum(k.startswith('leaderboard_') for k in paths)} cells' leaderboard.json")
        return 0
    print(report_of(args.runs, args.by), end="")
    return 0


def _sweep(args) -> int:
    from langauto.sweep import load_sweep, run_sweep

    if args.address and args.backend != "ray":
        raise UsageError("langauto sweep: argument --address: only with --backend ray")
    sweep = load_sweep(Path(args.file))
    out = Path(args.out or Path("out") / "sweeps" / sweep.name)

    imported: set[str] = set()

    def check_run(argv: list[str]) -> None:  # the cell's arguments and its agent's class, before anything runs
        parsed = build_parser().parse_args(["run", *argv])
        if parsed.agent not in imported:  # (each agent once: a bevdriver import takes seconds)
            check_agent_importable(parsed.agent)
            imported.add(parsed.agent)

    def run_cell(argv: list[str]) -> int:  # the cell's table and messages go to its run.log, the sweep's lines here
        import contextlib

        folder = Path(argv[argv.index("--out") + 1])
        folder.mkdir(parents=True, exist_ok=True)
        with (folder / "run.log").open("a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
            return main(["run", *argv])

    statuses = run_sweep(sweep, out, run_cell, check_run, workers=args.workers, backend=args.backend,
                         address=args.address)
    print(f"report: langauto report {out}")
    return 0 if all(s == "done" for s in statuses.values()) else 1


def report_of(run_dirs: list[str], by: str = "tier") -> str:
    """``langauto report``'s table: each run folder's results.jsonl summarised apart, one table."""
    from langauto.report import table
    from langauto.runner import read_results

    runs = []
    for d in run_dirs:
        rows = read_results(Path(d) / "results.jsonl")
        if not rows:
            raise InputError(f"{d}: results.jsonl has no rows")
        agents = sorted({str(r.get("agent", "?")) for r in rows})
        runs.append(("+".join(agents), rows))
    return table(runs, by)


def _agent_options(args) -> dict:
    """--agent-option KEY=VALUE (parsed by :func:`agent_option`); --checkpoint DIR."""
    options = dict(args.agent_option or [])
    if args.checkpoint:
        options["checkpoint"] = str(Path(args.checkpoint).resolve())
    return options


def _rescore(args) -> int:
    from langauto.runner import rescore

    report = rescore(Path(args.dir))
    print(report.summary())
    return 0 if report.identical else 1


def video_input(text: str) -> str:
    """An episode log (.jsonl / .jsonl.gz) or a rerun recording (.rrd)."""
    existing_file(text)
    if not (text.endswith((".jsonl", ".jsonl.gz")) or Path(text).suffix == ".rrd"):
        raise argparse.ArgumentTypeError(f"{text}: expected an episode log (.jsonl or .jsonl.gz) or a .rrd recording")
    return text


def _video(args) -> int:
    from langauto.video import video_from_log, video_from_rrd

    src = Path(args.input)
    name = src.name.removesuffix(".gz").removesuffix(".jsonl").removesuffix(".rrd") + ".mp4"
    out = Path(args.out) if args.out else src.with_name(name)
    try:
        path, frames = (video_from_rrd if src.suffix == ".rrd" else video_from_log)(src, out)
    except (json.JSONDecodeError, KeyError, TypeError, EOFError, UnicodeDecodeError) as exc:
        raise InputError(f"{src}: not an episode log ({type(exc).__name__}: {exc})") from None
    print(f"wrote {path}: {frames} frames, {frames / 10:.1f} s, {path.stat().st_size / 1e6:.2f} MB")
    return 0


def _collect(args) -> int:
    from langauto.collect import CollectConfig, collect
    from langauto.routes import load_routes, training_routes
    from towns import TOWN_NAMES

    if args.routes:
        routes = _select(load_routes(Path(args.routes)), args.towns)
    else:
        routes = training_routes(tuple(args.towns or TOWN_NAMES), args.count, args.seed, args.split,
                                 not args.no_holdout)
    if not routes:
        raise UsageError("langauto collect: no routes selected (Town05 is held out of training: --no-holdout)")
    if args.student_option and not args.student:
        raise UsageError("langauto collect: argument --student-option: only with --student")
    if args.student:
        check_agent_importable(args.student, "langauto collect: argument --student")
    cfg = CollectConfig(rig=args.rig, max_frames=args.max_frames, disturb_every_s=args.disturb_every_s,
                        disturb_s=args.disturb_s, disturb_steer=args.disturb_steer,
                        disturb_min_fraction=args.disturb_min_fraction, student=args.student or "",
                        student_options=dict(args.student_option or []), beta=args.beta,
                        takeover_m=args.takeover_m)
    episodes = collect(routes, Path(args.out), cfg, workers=args.workers, split=args.split,
                       progress=not args.quiet)
    frames = sum(e["frames"] for e in episodes)
    clips = sum(e["clips"] for e in episodes)
    print(f"{args.out}: {len(episodes)} episodes, {frames} frames, {clips} instruction clips")
    return 0


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    common = Parser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="print the traceback of an error")
    p = Parser(prog="langauto", description="LangAuto on SUMO", formatter_class=fmt, parents=[common])
    sub = p.add_subparsers(dest="command", required=True)
    kw = {"formatter_class": fmt, "parents": [common]}

    towns = sub.add_parser("towns", help="build the towns and compare them with CARLA's", formatter_class=fmt)
    tsub = towns.add_subparsers(dest="towns_command", required=True)
    b = tsub.add_parser("build", help="build one town (or --all) into the cache or --out", **kw)
    b.add_argument("name", nargs="?", type=map_ref, help="Town01 ... Town10, or a .net.xml/.xodr path")
    b.add_argument("--all", action="store_true", help="build all eight towns")
    b.add_argument("--out", type=out_dir, help="copy NAME.net.xml and NAME.poly.xml here")
    b.add_argument("--opendrive", type=existing_file, help="convert this .xodr map with netconvert instead")
    b.set_defaults(func=_towns_build)
    s = tsub.add_parser("stats", help="our figures next to CARLA's", **kw)
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.add_argument("--net", action="append", type=map_ref,
                   help="a town name or .net.xml/.xodr path (repeatable; default: all)")
    s.set_defaults(func=_towns_stats)
    g = tsub.add_parser("scene", help="export the town's 3-D sensor scene (trimesh) to .glb/.ply/.obj", **kw)
    g.add_argument("name", type=map_ref, help="Town01 ... Town10, or a .net.xml/.xodr path")
    g.add_argument("--out", type=out_file(".glb", ".ply", ".obj"), help="file to write (default NAME.glb)")
    g.set_defaults(func=_towns_scene)

    ro = sub.add_parser("routes", help="benchmark and training routes", formatter_class=fmt)
    rsub = ro.add_subparsers(dest="routes_command", required=True)
    rm = rsub.add_parser("make", help="generate route files (seeded)", **kw)
    rm.add_argument("--split", choices=["bench", "train", "val"], default="bench",
                    help="bench: the evaluation set (LangAuto counts); train/val: data collection routes")
    rm.add_argument("--tier", choices=["tiny", "short", "long"], help="only this tier (bench)")
    rm.add_argument("--towns", nargs="+", type=map_ref, help="towns or .net.xml/.xodr maps (default: all eight)")
    rm.add_argument("--count", type=positive_int(100),
                    help="routes per town and tier (default: 2 tiny, 2 short, 4 long)")
    rm.add_argument("--seed", type=nonneg_int(), default=0, help="generation seed (0: the committed files)")
    rm.add_argument("--no-holdout", action="store_true", help="let training routes use Town05")
    rm.add_argument("--out", help="file (or folder for several tiers); default: the committed benchmark files")
    rm.set_defaults(func=_routes_make)
    rs = rsub.add_parser("show", help="list a route file", **kw)
    rs.add_argument("file", nargs="?", type=existing_file, help="a route JSON (default: the committed file of --tier)")
    rs.add_argument("--tier", choices=["tiny", "short", "long"])
    rs.add_argument("--towns", nargs="+")
    rs.set_defaults(func=_routes_show)

    run = sub.add_parser("run", help="run an agent closed-loop on benchmark routes and score it", **kw)
    run.add_argument("--agent", default="expert", type=agent_name,
                     help="expert, baseline, bevdriver or package.module:Class")
    run.add_argument("--tier", nargs="+", choices=["tiny", "short", "long"], default=["tiny"], help="route tiers")
    run.add_argument("--towns", nargs="+", type=map_ref, help="only these towns (or .net.xml/.xodr maps)")
    run.add_argument("--routes", type=existing_file, help="a route JSON instead of the committed benchmark files")
    run.add_argument("--reps", type=positive_int(MAX_REPS), default=1, help="repetitions of each route")
    run.add_argument("--workers", type=positive_int(MAX_WORKERS), default=1, help="routes run in parallel processes")
    run.add_argument("--seed", type=nonneg_int(), default=0, help="derives every random stream of the run")
    run.add_argument("--instructions", choices=["langauto", "no_mislead"], default="langauto",
                     help="instruction preset (no_mislead: no misleading instructions)")
    run.add_argument("--instruction-frequency", type=nonneg_float(4.0), default=1.0, metavar="X",
                     help="instructions per manoeuvre, in [0, 4]: 0.5 gives half of them one, 2 gives each again "
                     "as a reminder before its manoeuvre (docs/benchmark.md); 1, the default, is LangAuto's")
    run.add_argument("--traffic-scale", type=nonneg_float(4.0), default=0.5,
                     help="share of LMDrive's background vehicles, in [0, 4]")
    run.add_argument("--pedestrians", type=nonneg_int(1000), default=40, help="pedestrians walking in the town")
    run.add_argument("--rig", choices=RIGS,
                     help="sensor rig (default: the one the agent was trained on, if it says; else default)")
    run.add_argument("--rig-override", action="store_true",
                     help="render --rig even where the agent was trained on another rig")
    run.add_argument("--record", action="store_true", help="one rerun file per route in OUT/recordings")
    run.add_argument("--video", action="store_true",
                     help="one MP4 per route in OUT/videos: the cameras, birdview, LiDAR and a heads-up strip")
    run.add_argument("--backend", choices=["local", "ray"], default="local", help="local processes or Ray tasks")
    run.add_argument("--address", help="a Ray cluster address (with --backend ray)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--route-seed", type=route_seed,
                     help="generate fresh routes for the tiers and towns asked for, instead of the committed "
                     "(public) files: 'random' (a leaderboard run: drawn from the OS, given to no agent or route "
                     "process, written to OUT/config.json when the run ends) or a number, to make a set again")
    run.add_argument("--scenario", nargs="+", metavar="FILE",
                     help="scenario files (or folders of them, e.g. sumo_scenarios/library/) driven as benchmark "
                     "routes: each its own ego route, traffic and events, with generated instructions; a row each")
    run.add_argument("--scenarios", choices=("on", "off"), default="on",
                     help="the routes' scenario events (walkers and cyclists stepping out, a leader braking, a "
                     "red-light runner, a cut-in: docs/benchmark.md); off: traffic and walkers only. Rows say which")
    run.add_argument("--sandbox", choices=("auto", "bwrap", "none"), default="auto",
                     help="run the agent's process in bubblewrap (its own PID namespace, no network, a private /tmp, "
                     "read-only code and its own files only); auto: where bwrap works here")
    run.add_argument("--episode-logs", action="store_true",
                     help="keep each route's per-step log in OUT/episodes (for langauto rescore)")
    run.add_argument("--agent-step-timeout-s", type=positive_float(3600.0), default=5.0,
                     help="an agent that does not answer a step within this fails its route")
    run.add_argument("--agent-first-step-timeout-s", type=positive_float(86400.0), default=120.0,
                     help="the same for starting the agent, its reset and its first step")
    run.add_argument("--wall-timeout-s", type=positive_float(7 * 86400.0), default=900.0,
                     help="a route's process running longer than this is killed (its log so far is scored)")
    run.add_argument("--agent-option", action="append", metavar="KEY=VALUE", type=agent_option,
                     help="a keyword argument for the agent's class (repeatable; VALUE as JSON or a string)")
    run.add_argument("--checkpoint", type=existing_dir,
                     help="the agent's checkpoint folder (bevdriver): --agent-option checkpoint=DIR")
    run.add_argument("--out", required=True, type=out_dir, help="results folder (resumes what is already there)")
    run.set_defaults(func=_run)

    rsc = sub.add_parser("rescore", help="recompute every result row of a run from its episode logs alone", **kw)
    rsc.add_argument("dir", type=run_dir, help="a run folder written with --episode-logs")
    rsc.set_defaults(func=_rescore)

    rep = sub.add_parser("report", help="one score table over run folders (how the docs' tables are made)", **kw)
    rep.add_argument("runs", nargs="+", type=run_or_sweep_dir,
                     help="run folders (each with its results.jsonl), or one sweep folder (langauto sweep): its "
                     "tables, plots and leaderboard files")
    rep.add_argument("--by", choices=["tier", "town", "all"], default="tier",
                     help="a line per run per tier, per tier and town, or one per run")
    rep.set_defaults(func=_report)

    sw = sub.add_parser("sweep", help="run the cells of a sweep file (docs/sweeps.md), each a results folder", **kw)
    sw.add_argument("file", type=existing_file, help="a sweep TOML (e.g. sweeps/smoke.toml)")
    sw.add_argument("--out", type=out_dir, help="the sweep's folder (default out/sweeps/NAME; resumes what is there)")
    sw.add_argument("--workers", type=positive_int(64), help="route processes per cell (default: the file's, or 2)")
    sw.add_argument("--backend", choices=["local", "ray"], default="local", help="local processes or Ray tasks")
    sw.add_argument("--address", help="a Ray cluster address (with --backend ray)")
    sw.set_defaults(func=_sweep)

    vi = sub.add_parser("video", help="an MP4 of a route from its episode log (top-down) or rerun recording", **kw)
    vi.add_argument("input", type=video_input, help="OUT/episodes/ROUTE_repN.jsonl.gz (--episode-logs) or a .rrd")
    vi.add_argument("--out", type=out_file(".mp4"), help="the MP4 to write (default: beside INPUT)")
    vi.set_defaults(func=_video)

    co = sub.add_parser("collect", help="record a training dataset with the expert", **kw)
    co.add_argument("--split", choices=["train", "val"], default="train", help="train: no held-out weathers")
    co.add_argument("--towns", nargs="+", type=map_ref,
                    help="towns or .net.xml/.xodr maps (default: all; training skips Town05)")
    co.add_argument("--count", type=positive_int(100), default=1, help="routes per town and tier")
    co.add_argument("--routes", type=existing_file, help="a route JSON instead of generated training routes")
    co.add_argument("--seed", type=nonneg_int(), default=0, help="route generation seed")
    co.add_argument("--no-holdout", action="store_true", help="let training use Town05")
    co.add_argument("--rig", choices=RIGS, default="default", help="sensor rig")
    co.add_argument("--max-frames", type=positive_int(10**6), default=3000, help="per episode")
    co.add_argument("--disturb-every-s", type=positive_float(3600.0), default=8.0,
                    help="the expert's steering disturbances: about this often")
    co.add_argument("--disturb-s", type=positive_float(60.0), default=0.8, help="... lasting this long")
    co.add_argument("--disturb-steer", type=nonneg_float(1.0), default=0.12, help="... of this size (0: none)")
    co.add_argument("--disturb-min-fraction", type=positive_float(1.0), default=1.0,
                    help="< 1: each disturbance's size drawn from this fraction of --disturb-steer up to it")
    co.add_argument("--student", type=agent_name,
                    help="on-policy distillation: this agent drives, the expert labels every frame and takes over")
    co.add_argument("--student-option", type=agent_option, action="append", metavar="KEY=VALUE",
                    help="a keyword argument for the student (repeatable), e.g. checkpoint=DIR")
    co.add_argument("--beta", type=nonneg_float(1.0), default=0.0,
                    help="with --student: each step the expert drives with this probability")
    co.add_argument("--takeover-m", type=positive_float(50.0), default=2.0,
                    help="with --student: the expert drives while the car is this far off the route, until 0.5 m")
    co.add_argument("--workers", type=positive_int(MAX_WORKERS), default=2, help="parallel processes")
    co.add_argument("--quiet", action="store_true")
    co.add_argument("--out", required=True, type=out_dir, help="dataset folder (resumes what is already there)")
    co.set_defaults(func=_collect)

    sc = sub.add_parser("scenario", help="scenario files", formatter_class=fmt)
    ssub = sc.add_subparsers(dest="scenario_command", required=True)
    c = ssub.add_parser("check", help="validate scenario files against their networks (each gets a verdict)", **kw)
    c.add_argument("files", nargs="+")
    c.set_defaults(func=_scenario_check)

    d = sub.add_parser("demo", help="drive the baseline (or the expert) through a scenario and summarise", **kw)
    d.add_argument("--agent", choices=["baseline", "expert"], default="baseline",
                   help="who drives the scenario's ego route (through the rollout, as in langauto run)")
    d.add_argument("--scenario", type=existing_file,
                   help="a scenario TOML (default: sumo_scenarios/library/demo_town01.toml)")
    d.add_argument("--record", type=out_file(".rrd"),
                   help="render the sensors every step and record the run to this .rrd (rerun)")
    d.set_defaults(func=_demo)

    r = sub.add_parser("render", help="a contact sheet of all sensors at one moment of a scenario", **kw)
    r.add_argument("--town", type=map_ref, help="a town or .net.xml/.xodr map (default Town01 without --scenario)")
    r.add_argument("--scenario", type=existing_file, help="a scenario TOML; the baseline drives its ego")
    r.add_argument("--weather", type=weather_name, help="a weather preset, e.g. HardRainNight (default: the scenario's)")
    r.add_argument("--step", type=nonneg_int(36000), default=50,
                   help="how many 0.1 s steps to drive before the picture (at most the scenario's duration)")
    r.add_argument("--rig", choices=RIGS, default="default", help="sensor rig preset")
    r.add_argument("--out", type=out_file(".png"), default="sheet.png", help="PNG to write")
    r.add_argument("--record", type=out_file(".rrd"), help="also record every step of the run to this .rrd (rerun)")
    r.set_defaults(func=_render)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; every user mistake ends in one ``error:`` line (exit 2 usage, 1 input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv

    def command() -> int:
        args = build_parser().parse_args(argv)
        args.debug = getattr(args, "debug", False) or debug
        return args.func(args)

    return reported(command, debug)


if __name__ == "__main__":
    sys.exit(main())
