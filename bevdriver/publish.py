"""Put a recipe's checkpoint where the agent finds it, with what made it: an explicit step, never part of training.

``bevdriver publish DIR [--dest bevdriver/checkpoints/tiny] [--results RUN ...]``: DIR is a finished
``bevdriver recipe`` folder (its ``recipe.json``). Copies its last stage's checkpoint to DEST, beside it
every stage's training log, loss curve and run settings, and writes ``manifest.json``:

- ``recipe``, ``about``, ``settings`` (every stage's), ``command`` (the one that remakes it);
- ``commit`` (the code the recipe ran), ``stages`` (each stage's wall time), ``wall_minutes``;
- ``data``: each collection's episodes and frames;
- ``checkpoint``: the content hash (``bevdriver.checkpoint.content_hash``) that every result row of
  the agent carries;
- ``rows``: the headline rows of the given results folders (``langauto run`` output of this very
  checkpoint: a row of another checkpoint is refused), one line per tier.

Refuses a DEST over 30 MB (the limit for a committed checkpoint), a DEST that is or holds DIR, and an
unfinished recipe.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from langauto import dataset as D

LIMIT_BYTES = 30 << 20
DEFAULT_DEST = Path(__file__).parent / "checkpoints" / "tiny"
LOGS = ("pretrain_log.jsonl", "pretrain.json", "train_log.jsonl", "loss.png", "run.json")


def _data_of(runs: Path, stages: list[str]) -> dict:
    out = {}
    for folder in [runs / "train"] + [runs / s / "data" for s in stages if s.startswith("round")]:
        index = folder / "index.json"
        if index.exists():
            eps = D.read_json(index, list)
            out[str(folder.relative_to(runs))] = {"episodes": len(eps), "frames": sum(int(e.get("frames", 0)) for e in eps)}
    return out


def headline_rows(results: list[Path], checkpoint: str) -> list[dict]:
    """Per results folder, its tier lines (DS / RC / IS with 95 % intervals); every row must name ``checkpoint``."""
    from langauto.report import summarise
    from langauto.runner import read_results

    out = []
    for run in results:
        rows = read_results(Path(run) / "results.jsonl")
        if not rows:
            raise ValueError(f"{run}: no results.jsonl rows")
        other = {r.get("agent_provenance", {}).get("checkpoint", "none") for r in rows} - {checkpoint}
        if other:
            raise ValueError(f"{run}: rows of another checkpoint ({', '.join(sorted(other))}, not {checkpoint})")
        for line in summarise(rows):
            if line["town"] == "all" and line["tier"] != "all":
                out.append({"results": str(run), "tier": line["tier"], "routes": line["routes"], "reps": line["reps"],
                            **{k: round(line[k], 3) for k in ("DS", "DS_ci95", "RC", "RC_ci95", "IS", "IS_ci95")},
                            "completed": line["completed"], "of": line["completed"] + line["failed"],
                            "scenarios": sorted({str(r.get("scenarios", "none")) for r in rows})})
    return out


def publish(runs: Path, dest: Path = DEFAULT_DEST, results: list[Path] = ()) -> Path:
    from bevdriver.checkpoint import content_hash
    from bevdriver.recipe import recipe_from_dict

    runs, dest = Path(runs), Path(dest)
    record_file = runs / "recipe.json"
    if not record_file.exists():
        raise FileNotFoundError(f"{runs}: no recipe.json (expected a `bevdriver recipe NAME --out DIR` folder)")
    record = D.read_json(record_file)
    with D.reading(record_file):
        recipe = recipe_from_dict(record["recipe"])
    stages = recipe.stages()
    missing = [s for s in stages if s not in record.get("stages", {})]
    if missing:
        raise ValueError(f"{runs}: the recipe is not finished (stages left: {', '.join(missing)}): run it again")
    src = runs / stages[-1] / "checkpoint"
    if not (src / "weights.pt").exists():
        raise FileNotFoundError(f"{src}: no trained checkpoint")
    if dest.exists() and not dest.is_dir():
        raise ValueError(f"{dest}: exists and is not a folder (DEST is the checkpoint folder, replaced)")
    target, r = dest.resolve(), runs.resolve()
    if target == r or target in r.parents or r in target.parents:
        raise ValueError(f"{dest}: would replace the run it publishes from ({runs}): choose another DEST")
    checkpoint = content_hash(src)
    rows = headline_rows([Path(p) for p in results], checkpoint)  # before DEST is touched
    seconds = {s: record["stages"][s]["seconds"] for s in stages}
    manifest = {"recipe": recipe.name, "about": recipe.about, "command": f"bevdriver recipe {recipe.name} --out DIR",
                "commit": record.get("commit", "unknown"), "stages": seconds,
                "wall_minutes": round(sum(seconds.values()) / 60.0, 1), "data": _data_of(runs, stages),
                "checkpoint": checkpoint, "rows": rows, "settings": record["recipe"]}
    staged = dest.parent / f".{dest.name}.publishing"  # built beside DEST; DEST is replaced only when it passes
    if staged.exists():
        shutil.rmtree(staged)
    shutil.copytree(src, staged)
    for name in stages:
        for f in LOGS:
            if (runs / name / f).exists():
                shutil.copy(runs / name / f, staged / f"{name}_{f}")
    (staged / "manifest.json").write_text(json.dumps(manifest, indent=1))
    size = sum(f.stat().st_size for f in staged.rglob("*") if f.is_file())
    if size > LIMIT_BYTES:
        shutil.rmtree(staged)
        raise ValueError(f"{src}: {size / 2**20:.1f} MB, over the 30 MB a committed checkpoint may have")
    if dest.exists():
        shutil.rmtree(dest)
    staged.replace(dest)
    print(f"{dest}: {size / 2**20:.1f} MB, checkpoint {checkpoint}")
    return dest


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    from langauto.options import Parser

    p = Parser(prog="bevdriver publish", description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, help="a finished `bevdriver recipe` folder")
    p.add_argument("--dest", type=Path, default=DEFAULT_DEST, help="where the checkpoint goes (replaced)")
    p.add_argument("--results", type=Path, nargs="+", default=[], help="results folders of this checkpoint: "
                   "their tier lines go into the manifest")
    a = p.parse_args(argv)
    publish(a.runs, a.dest, a.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
