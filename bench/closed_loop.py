"""Closed-loop benchmark: the tiny tier with the expert, one repetition, sensors off and on.

Reports wall time and simulated seconds per wall second for the whole tier (two workers, every
route in its own process, as `langauto run` does), once without sensors and once rendering the
default rig every step (what a sensor-driven agent costs). Target: the full tiny tier x 3
repetitions in <= 10 minutes on 2 cores; the last line estimates that from the sensors-on run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from langauto.routes import default_route_file, load_routes
from langauto.runner import RunConfig, run_benchmark


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--towns", nargs="+")
    args = ap.parse_args()
    routes = [r for r in load_routes(default_route_file("tiny")) if not args.towns or r.town in args.towns]
    out = {}
    for label, sensors in (("sensors off", False), ("sensors on", True)):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rows = run_benchmark(routes, RunConfig(render_sensors=sensors), Path(tmp), args.workers, progress=False)
            wall = time.perf_counter() - t0
        sim = sum(r["duration_s"] for r in rows)
        ds = sum(r["ds"] for r in rows) / len(rows)
        out[label] = wall
        print(f"{label:12s}: {len(rows)} routes in {wall:6.1f} s wall, {sim:7.1f} s simulated, "
              f"{sim / wall:5.1f} sim-s per wall-s, mean DS {ds:.1f}")
    print(f"tiny tier x 3 repetitions with sensors on: about {3 * out['sensors on'] / 60:.1f} min (target <= 10)")


if __name__ == "__main__":
    main()
