"""``bevdriver``: build the tiny LLM, train the three stages, evaluate open loop.

```
bevdriver build-llm OUT                     the tiny Llama + BPE tokenizer as a local HF folder
bevdriver train-encoder --data D --out RUN  stage 1 (bevdriver.train encoder)
bevdriver train --data D --init CKPT --out RUN [--end-to-end]   stage 2 (or the stage-3 ablation)
bevdriver train-safety --data D --init CKPT --out RUN           the optional safety heads (bevdriver.safety)
bevdriver train-lane --data D [D ...] --out RUN                 the optional LiDAR lane head (bevdriver.lane)
bevdriver eval-open-loop --checkpoint CKPT --data VAL          ADE / FDE / completion accuracy
bevdriver recipe NAME --out DIR             a named recipe (bevdriver.recipe), every stage, resumable
bevdriver publish DIR [--dest D]            DIR's checkpoint as the committed one, with its manifest
```
Every training option of :class:`bevdriver.train.TrainConfig` is a flag (``--steps``, ``--batch-size`` ...).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from langauto.errors import guarded
from langauto.options import out_file, positive_int


def main(argv: list[str] | None = None) -> int:
    """Run one command; a bad input or option ends in one ``error:`` line (``--debug``: the traceback)."""
    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    if argv and argv[0] == "train-encoder":
        from bevdriver.train import _main as train_main  # the bodies: this main is the error boundary

        return train_main(["encoder", *argv[1:]])
    if argv and argv[0] == "train":
        from bevdriver.train import _main as train_main

        rest = [a for a in argv[1:] if a != "--end-to-end"]
        return train_main(["end_to_end" if "--end-to-end" in argv else "pipeline", *rest])
    if argv and argv[0] == "train-safety":
        from bevdriver.train_safety import _main as safety_main

        return safety_main(argv[1:])
    if argv and argv[0] == "train-lane":
        from bevdriver.train_lane import _main as lane_main

        return lane_main(argv[1:])
    if argv and argv[0] == "recipe":
        from bevdriver.recipe import _main as recipe_main

        return recipe_main(argv[1:])
    if argv and argv[0] == "publish":
        from bevdriver.publish import _main as publish_main

        return publish_main(argv[1:])
    if argv and argv[0] == "build-llm":
        from bevdriver.llm import _main as llm_main

        return llm_main(argv[1:])
    p = argparse.ArgumentParser(prog="bevdriver", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    for name, text in (("build-llm", "the tiny LLM as a local HF folder"), ("train-encoder", "stage 1"),
                       ("train", "stage 2 (--end-to-end: the stage-3 ablation)"),
                       ("train-safety", "the optional safety heads on a trained checkpoint's encoder"),
                       ("train-lane", "the optional LiDAR lane head, on recorded frames"),
                       ("recipe", "a named training recipe, every stage, from nothing (resumable)"),
                       ("publish", "a recipe's checkpoint as the committed one, with its manifest")):
        sub.add_parser(name, help=text, add_help=False)
    ev = sub.add_parser("eval-open-loop", help="ADE/FDE of the waypoints and completion accuracy on a dataset",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ev.add_argument("--checkpoint", required=True)
    ev.add_argument("--data", required=True, help="a dataset folder (the validation split)")
    ev.add_argument("--history", type=positive_int(40), default=16, help="frames per window (1-40)")
    ev.add_argument("--max-windows", type=positive_int(10**9), help="evaluate only this many windows")
    ev.add_argument("--waypoint-target", choices=("driven", "route", "plan"), default="driven",
                    help="errors against the driven positions (LMDrive's) or the centreline ones (recorder format 3)")
    ev.add_argument("--out", type=out_file(".json"), help="also write the figures as JSON here")
    a = p.parse_args(argv)
    from bevdriver.evaluate import eval_open_loop, write_report

    result = eval_open_loop(a.checkpoint, a.data, a.history, max_windows=a.max_windows,
                            waypoint_target=a.waypoint_target)
    print(json.dumps(result, indent=1))
    if a.out:
        write_report(result, Path(a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
