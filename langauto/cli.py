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
