"""Put a trained recipe's checkpoint where the agent finds it, with what made it.

``python -m bevdriver.publish RUNS_DIR DEST "COMMAND" [STAGE]``: copies ``RUNS_DIR/STAGE/checkpoint``
(STAGE: ``pipeline``, the default, ``tune`` when the recipe fine-tuned the pipeline, or ``safety``
when it fitted the safety heads on one of those) to DEST and beside it the training logs of every
stage (the LLM's pre-training, the encoder, the pipeline, the fine-tuning, the safety heads), their
loss curves and ``command.txt`` (the exact command); refuses if DEST would pass 30 MB (the limit for
a committed checkpoint).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from langauto import dataset as D

LIMIT_BYTES = 30 << 20


STAGES = ("pipeline", "tune", "safety")


def _on_tune(runs: Path) -> bool:
    """Whether the safety heads were fitted on the fine-tuned checkpoint (their run.json's ``init``)."""
    run = runs / "safety" / "run.json"
    if not run.exists():
        return False
    init = D.read_json(run).get("init", "")
    if not isinstance(init, str):
        raise ValueError(f"{run}: field 'init': expected the checkpoint folder's path, got {init!r}")
    return Path(init).parent.name == "tune"


def publish(runs: Path, dest: Path, command: str, stage: str = "pipeline") -> Path:
    runs, dest = Path(runs), Path(dest)
    if stage not in STAGES:
        raise ValueError(f"stage: expected one of {', '.join(STAGES)}, got {stage!r}")
    src = runs / stage / "checkpoint"
    if not (src / "weights.pt").exists():
        raise FileNotFoundError(f"{src}: no trained checkpoint")
    if dest.exists() and not dest.is_dir():
        raise ValueError(f"{dest}: exists and is not a folder (DEST is the checkpoint folder, replaced)")
    stages = ["llm", "encoder", "pipeline"] + (["tune"] if stage == "tune" or (stage == "safety" and _on_tune(runs))
                                               else []) + (["safety"] if stage == "safety" else [])
    target = dest.resolve()
    for read in [runs / name for name in stages]:  # DEST is replaced: it must not be, hold or lie in what is read
        r = read.resolve()
        if target == r or target in r.parents or r in target.parents:
            raise ValueError(f"{dest}: would replace the run it publishes from ({read}): choose another DEST")
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(src, dest)
    for name in stages:
        for f, out in (("pretrain_log.jsonl", f"{name}_train_log.jsonl"), ("train_log.jsonl", f"{name}_train_log.jsonl"),
                       ("loss.png", f"{name}_loss.png"), ("run.json", f"{name}_run.json")):
            if (runs / name / f).exists():
                shutil.copy(runs / name / f, dest / out)
    (dest / "command.txt").write_text(command.strip() + "\n")
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    if size > LIMIT_BYTES:
        raise ValueError(f"{dest}: {size / 2**20:.1f} MB, over the 30 MB a committed checkpoint may have")
    print(f"{dest}: {size / 2**20:.1f} MB")
    return dest


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m bevdriver.publish", description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, help="the recipe's folder (llm/, encoder/, pipeline/, tune/)")
    p.add_argument("dest", type=Path, help="where the checkpoint goes (replaced)")
    p.add_argument("command", help="the exact command that made it, for command.txt")
    p.add_argument("stage", nargs="?", default="pipeline", choices=STAGES)
    a = p.parse_args(argv)
    publish(a.runs, a.dest, a.command, a.stage)
    return 0


if __name__ == "__main__":
    sys.exit(main())
