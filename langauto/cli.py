"""``langauto``: one command line with sub-commands (``langauto --help``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _towns_build(args) -> int:
    from towns import TOWN_NAMES, build_town, resolve_net
    from towns.compile import convert_opendrive

    if args.opendrive:
        print(convert_opendrive(Path(args.opendrive), Path(args.out) if args.out else None))
        return 0
    names = TOWN_NAMES if args.all or not args.name else [args.name]
    for name in names:
        files = build_town(name, Path(args.out) if args.out else None) if name in TOWN_NAMES else resolve_net(name)
        print(f"{name}: {files.net}" + (f"  {files.poly}" if files.poly else ""))
    return 0


def _towns_stats(args) -> int:
    from towns import TOWN_NAMES, resolve_net
    from towns.carla import CARLA, check
    from towns.netfile import net_stats

    refs = args.net or list(TOWN_NAMES)
    rows = []
    for ref in refs:
        files = resolve_net(ref)
        stats = net_stats(files.net)
        carla = CARLA.get(ref)
        rows.append({"town": ref, "ours": stats.as_dict(), "carla": vars(carla) if carla else None,
                     "failures": check(ref, stats) if carla else []})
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
    from towns import resolve_net

    scene = load_scene(resolve_net(args.name))
    out = Path(args.out or f"{args.name}.glb")
    out.parent.mkdir(parents=True, exist_ok=True)
    to_trimesh(scene).export(out)
    counts = {}
    from sumo_scenarios.sensors.semantic import NAMES

    for cls in scene.sem.tolist():
        counts[NAMES[cls]] = counts.get(NAMES[cls], 0) + 1
    print(f"wrote {out}: {len(scene.tris)} triangles (" + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ")")
    return 0


def _scenario_check(args) -> int:
    from sumo_scenarios.scenario import ScenarioError, load_scenario

    bad = 0
    for f in args.files:
        try:
            sc = load_scenario(f)
        except ScenarioError as exc:
            print(f"error: {exc}", file=sys.stderr)
            bad += 1
            continue
        kinds = ", ".join(e.kind for e in sc.events) or "no events"
        print(f"ok: {f}: {sc.map_ref}, seed {sc.seed}, {sc.duration_s:.0f} s, {kinds}")
    return 1 if bad else 0


def _demo(args) -> int:
    from langauto.demo import main as demo_main

    demo_main(Path(args.scenario) if args.scenario else None, Path(args.record) if args.record else None)
    return 0


def _render(args) -> int:
    from langauto.render import main as render_main

    render_main(args.town, args.scenario, args.weather, Path(args.out), args.step, args.rig,
                Path(args.record) if args.record else None)
    return 0


def _routes_make(args) -> int:
    from langauto.routes import DEFAULT_COUNTS, benchmark_routes, default_route_file, save_routes, training_routes
    from towns import TOWN_NAMES

    towns = tuple(args.towns or TOWN_NAMES)
    if args.split == "bench":
        tiers = [args.tier] if args.tier else list(DEFAULT_COUNTS)
        for tier in tiers:
            counts = {tier: args.count or DEFAULT_COUNTS[tier]}
            routes = benchmark_routes(towns, counts, args.seed)
            out = Path(args.out) if args.out and len(tiers) == 1 else (
                Path(args.out) / f"langauto_{tier}.json" if args.out else default_route_file(tier))
            save_routes(routes, out)
            print(f"{out}: {len(routes)} {tier} routes")
    else:
        routes = training_routes(towns, args.count or 2, args.seed, args.split, not args.no_holdout)
        out = Path(args.out or f"{args.split}_routes.json")
        save_routes(routes, out)
        print(f"{out}: {len(routes)} {args.split} routes")
    return 0


def _routes_show(args) -> int:
    from langauto.routes import default_route_file, load_routes

    path = Path(args.file) if args.file else default_route_file(args.tier or "tiny")
    for r in load_routes(path):
        if args.towns and r.town not in args.towns:
            continue
        turns = " ".join(f"{m.option}" + (f"@{m.junction}" if m.junction else "") +
                         (f"#{m.exit_number}" if m.exit_number else "") for m in r.manoeuvres
                         if m.option != "LANEFOLLOW")
        print(f"{r.id:<20} {r.town} {r.tier:<5} {r.length_m:7.1f} m  {r.weather:<16} {turns}")
    return 0


def _run(args) -> int:
    from langauto.instructions import PRESETS as INSTRUCTION_PRESETS
    from langauto.report import write_reports
    from langauto.routes import default_route_file, load_routes
    from langauto.runner import RunConfig, run_benchmark

    if args.route_seed is not None:  # fresh routes no agent has seen (the committed files are public)
        from langauto.routes import DEFAULT_COUNTS, benchmark_routes
        from towns import TOWN_NAMES

        towns = tuple(t for t in TOWN_NAMES if not args.towns or t in args.towns)
        routes = benchmark_routes(towns, {t: DEFAULT_COUNTS[t] for t in args.tier}, args.route_seed)
    else:
        files = [Path(args.routes)] if args.routes else [default_route_file(t) for t in args.tier]
        routes = [r for f in files for r in load_routes(f) if not args.towns or r.town in args.towns]
    if not routes:
        print("error: no routes selected", file=sys.stderr)
        return 2
    options = _agent_options(args)
    cfg = RunConfig(agent=args.agent, reps=args.reps, seed=args.seed,
                    instructions=INSTRUCTION_PRESETS[args.instructions], traffic_scale=args.traffic_scale,
                    pedestrians=args.pedestrians, rig=args.rig,
                    record_dir=str(Path(args.out) / "recordings") if args.record else "",
                    wall_timeout_s=args.wall_timeout_s, agent_options=options,
                    agent_step_timeout_s=args.agent_step_timeout_s,
                    agent_first_step_timeout_s=args.agent_first_step_timeout_s, episode_logs=args.episode_logs,
                    route_seed=args.route_seed)
    rows = run_benchmark(routes, cfg, Path(args.out), workers=args.workers, progress=not args.quiet,
                         backend=args.backend, address=args.address)
    paths = write_reports(rows, Path(args.out), f"LangAuto-SUMO: {args.agent}, {', '.join(args.tier)}")
    print(paths["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in [Path(args.out) / "results.jsonl", *paths.values()]))
    return 0


def _agent_options(args) -> dict:
    """--agent-option KEY=VALUE (VALUE read as JSON when it parses, else as a string); --checkpoint DIR."""
    import json

    options = {}
    for item in args.agent_option or []:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise SystemExit(f"error: --agent-option expects KEY=VALUE, got {item!r}")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    if args.checkpoint:
        options["checkpoint"] = str(Path(args.checkpoint).resolve())
    return options


def _rescore(args) -> int:
    from langauto.runner import rescore

    report = rescore(Path(args.dir))
    print(report.summary())
    return 0 if report.identical else 1


def _collect(args) -> int:
    from langauto.collect import CollectConfig, collect
    from langauto.routes import load_routes, training_routes
    from towns import TOWN_NAMES

    if args.routes:
        routes = load_routes(Path(args.routes))
    else:
        routes = training_routes(tuple(args.towns or TOWN_NAMES), args.count, args.seed, args.split,
                                 not args.no_holdout)
    cfg = CollectConfig(rig=args.rig, max_frames=args.max_frames)
    episodes = collect(routes, Path(args.out), cfg, workers=args.workers, split=args.split,
                       progress=not args.quiet)
    frames = sum(e["frames"] for e in episodes)
    clips = sum(e["clips"] for e in episodes)
    print(f"{args.out}: {len(episodes)} episodes, {frames} frames, {clips} instruction clips")
    return 0


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(prog="langauto", description="LangAuto on SUMO", formatter_class=fmt)
    sub = p.add_subparsers(dest="command", required=True)

    towns = sub.add_parser("towns", help="build the towns and compare them with CARLA's", formatter_class=fmt)
    tsub = towns.add_subparsers(dest="towns_command", required=True)
    b = tsub.add_parser("build", help="build one town (or --all) into the cache or --out", formatter_class=fmt)
    b.add_argument("name", nargs="?", help="Town01 ... Town10, or a .net.xml path")
    b.add_argument("--all", action="store_true", help="build all eight towns")
    b.add_argument("--out", help="copy NAME.net.xml and NAME.poly.xml here")
    b.add_argument("--opendrive", help="convert this .xodr map with netconvert instead")
    b.set_defaults(func=_towns_build)
    s = tsub.add_parser("stats", help="our figures next to CARLA's", formatter_class=fmt)
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.add_argument("--net", action="append", help="a town name or .net.xml/.xodr path (repeatable; default: all)")
    s.set_defaults(func=_towns_stats)
    g = tsub.add_parser("scene", help="export the town's 3-D sensor scene (trimesh) to .glb/.ply/.obj",
                        formatter_class=fmt)
    g.add_argument("name", help="Town01 ... Town10, or a .net.xml path")
    g.add_argument("--out", help="file to write (default NAME.glb)")
    g.set_defaults(func=_towns_scene)

    ro = sub.add_parser("routes", help="benchmark and training routes", formatter_class=fmt)
    rsub = ro.add_subparsers(dest="routes_command", required=True)
    rm = rsub.add_parser("make", help="generate route files (seeded)", formatter_class=fmt)
    rm.add_argument("--split", choices=["bench", "train", "val"], default="bench",
                    help="bench: the evaluation set (LangAuto counts); train/val: data collection routes")
    rm.add_argument("--tier", choices=["tiny", "short", "long"], help="only this tier (bench)")
    rm.add_argument("--towns", nargs="+", help="towns (default: all eight)")
    rm.add_argument("--count", type=int, help="routes per town and tier (default: 2 tiny, 2 short, 4 long)")
    rm.add_argument("--seed", type=int, default=0, help="generation seed (0: the committed files)")
    rm.add_argument("--no-holdout", action="store_true", help="let training routes use Town05")
    rm.add_argument("--out", help="file (or folder for several tiers); default: the committed benchmark files")
    rm.set_defaults(func=_routes_make)
    rs = rsub.add_parser("show", help="list a route file", formatter_class=fmt)
    rs.add_argument("file", nargs="?", help="a route JSON (default: the committed file of --tier)")
    rs.add_argument("--tier", choices=["tiny", "short", "long"])
    rs.add_argument("--towns", nargs="+")
    rs.set_defaults(func=_routes_show)

    run = sub.add_parser("run", help="run an agent closed-loop on benchmark routes and score it",
                         formatter_class=fmt)
    run.add_argument("--agent", default="expert", help="expert, baseline, bevdriver or package.module:Class")
    run.add_argument("--tier", nargs="+", choices=["tiny", "short", "long"], default=["tiny"], help="route tiers")
    run.add_argument("--towns", nargs="+", help="only these towns")
    run.add_argument("--routes", help="a route JSON instead of the committed benchmark files")
    run.add_argument("--reps", type=int, default=1, help="repetitions of each route")
    run.add_argument("--workers", type=int, default=1, help="routes run in parallel processes")
    run.add_argument("--seed", type=int, default=0, help="derives every random stream of the run")
    run.add_argument("--instructions", choices=["langauto", "no_mislead"], default="langauto",
                     help="instruction preset (no_mislead: no misleading instructions)")
    run.add_argument("--traffic-scale", type=float, default=0.5, help="share of LMDrive's background vehicles")
    run.add_argument("--pedestrians", type=int, default=40, help="pedestrians walking in the town")
    run.add_argument("--rig", choices=["default", "lmdrive"], default="default", help="sensor rig for sensor agents")
    run.add_argument("--record", action="store_true", help="one rerun file per route in OUT/recordings")
    run.add_argument("--backend", choices=["local", "ray"], default="local", help="local processes or Ray tasks")
    run.add_argument("--address", help="a Ray cluster address (with --backend ray)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--route-seed", type=int, help="generate fresh routes with this seed for the tiers and towns "
                     "asked for, instead of the committed (public) files; use a large secret number")
    run.add_argument("--episode-logs", action="store_true",
                     help="keep each route's per-step log in OUT/episodes (for langauto rescore)")
    run.add_argument("--agent-step-timeout-s", type=float, default=5.0,
                     help="an agent that does not answer a step within this fails its route")
    run.add_argument("--agent-first-step-timeout-s", type=float, default=120.0,
                     help="the same for starting the agent, its reset and its first step")
    run.add_argument("--wall-timeout-s", type=float, default=900.0,
                     help="a route's process running longer than this is killed (its log so far is scored)")
    run.add_argument("--agent-option", action="append", metavar="KEY=VALUE",
                     help="a keyword argument for the agent's class (repeatable; VALUE as JSON or a string)")
    run.add_argument("--checkpoint", help="the agent's checkpoint folder (bevdriver): --agent-option checkpoint=DIR")
    run.add_argument("--out", required=True, help="results folder (resumes what is already there)")
    run.set_defaults(func=_run)

    rsc = sub.add_parser("rescore", help="recompute every result row of a run from its episode logs alone",
                         formatter_class=fmt)
    rsc.add_argument("dir", help="a run folder written with --episode-logs")
    rsc.set_defaults(func=_rescore)

    co = sub.add_parser("collect", help="record a training dataset with the expert", formatter_class=fmt)
    co.add_argument("--split", choices=["train", "val"], default="train", help="train: no held-out weathers")
    co.add_argument("--towns", nargs="+", help="towns (default: all; training skips Town05)")
    co.add_argument("--count", type=int, default=1, help="routes per town and tier")
    co.add_argument("--routes", help="a route JSON instead of generated training routes")
    co.add_argument("--seed", type=int, default=0, help="route generation seed")
    co.add_argument("--no-holdout", action="store_true", help="let training use Town05")
    co.add_argument("--rig", choices=["default", "lmdrive"], default="default", help="sensor rig")
    co.add_argument("--max-frames", type=int, default=3000, help="per episode")
    co.add_argument("--workers", type=int, default=2, help="parallel processes")
    co.add_argument("--quiet", action="store_true")
    co.add_argument("--out", required=True, help="dataset folder (resumes what is already there)")
    co.set_defaults(func=_collect)

    sc = sub.add_parser("scenario", help="scenario files", formatter_class=fmt)
    ssub = sc.add_subparsers(dest="scenario_command", required=True)
    c = ssub.add_parser("check", help="validate scenario files against their networks", formatter_class=fmt)
    c.add_argument("files", nargs="+")
    c.set_defaults(func=_scenario_check)

    d = sub.add_parser("demo", help="drive a lane-following ego through a scenario and summarise",
                       formatter_class=fmt)
    d.add_argument("--scenario", help="a scenario TOML (default: sumo_scenarios/library/demo_town01.toml)")
    d.add_argument("--record", help="render the sensors every step and record the run to this .rrd (rerun)")
    d.set_defaults(func=_demo)

    r = sub.add_parser("render", help="a contact sheet of all sensors at one moment of a scenario",
                       formatter_class=fmt)
    r.add_argument("--town", help="a town (default Town01 when no --scenario is given)")
    r.add_argument("--scenario", help="a scenario TOML; the lane follower drives its ego")
    r.add_argument("--weather", help="a weather preset, e.g. HardRainNight (default: the scenario's)")
    r.add_argument("--step", type=int, default=50, help="how many 0.1 s steps to drive before the picture")
    r.add_argument("--rig", choices=["default", "lmdrive"], default="default", help="sensor rig preset")
    r.add_argument("--out", default="sheet.png", help="PNG to write")
    r.add_argument("--record", help="also record every step of the run to this .rrd (rerun)")
    r.set_defaults(func=_render)
    return p


def main(argv: list[str] | None = None) -> int:
    from sumo_scenarios.scenario import ScenarioError
    from towns import BuildError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ScenarioError, BuildError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
