"""BEVDriver's training recipes as code: ``bevdriver recipe NAME --out DIR`` runs every stage of a named
preset, from nothing to a checkpoint, and resumes where it was killed.

A :class:`Recipe` says every stage's settings:

1. the tiny LLM (``llm_steps`` causal-LM pre-training steps) -> ``DIR/llm``;
2. the expert's training collection (``towns``, ``count`` routes per town and tier, ``collect``'s
   disturbances) -> ``DIR/train``;
3. stage 1, the encoder (``encoder``) -> ``DIR/encoder``;
4. stage 2, the pipeline on the frozen encoder's cached tokens (``pipeline``) -> ``DIR/pipeline``;
5. optionally a fine-tuning on the same cache (``tune``) -> ``DIR/tune``;
6. distillation rounds (``rounds``): the last checkpoint drives (``langauto collect --student
   bevdriver``), the expert labels every frame -> ``DIR/roundK/data``; the pipeline trains on from
   that checkpoint on every collection so far (``DIR/train`` and each earlier round's), the earlier
   frames' tokens read from the cache -> ``DIR/roundK``.

``DIR/recipe.json`` holds the recipe, the code's commit and each finished stage's wall time (over every run
a kill resumed: ``DIR/.STAGE.seconds`` keeps the count while a stage runs); a stage
whose checkpoint is there is skipped, a half-done one resumes (training from its ``state.pt``, a
collection from its finished episodes). The result stays in ``DIR``: publishing it as the committed
checkpoint is its own command (``bevdriver publish DIR``).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from bevdriver.train import TrainConfig, train
from langauto import dataset as D
from langauto.collect import CollectConfig
from sumo_scenarios.configs import from_known

TINY_TOWNS = ("Town01", "Town02", "Town03", "Town04", "Town06", "Town07", "Town10")  # every town but Town05
RECOVERY = CollectConfig(disturb_every_s=5.0, disturb_s=1.0, disturb_steer=0.3, disturb_min_fraction=0.3)
TRAINING = dict(threads=2, workers=0)  # the 2-core machine: nothing else runs beside a training stage


@dataclass(frozen=True)
class Round:
    """One distillation round: the routes its student drives and how the pipeline trains on after it."""

    seed: int  # the training routes' generation seed (another set than the expert's collection)
    train: TrainConfig  # stage 2 from the previous checkpoint, on every collection so far
    beta: float = 0.2  # each step the expert drives with this probability (DAgger's mixing)
    max_frames: int = 600  # per episode: the student's own states, at its step rate
    takeover_m: float = 2.0

    def __post_init__(self):
        if self.train.stage != "pipeline":
            raise ValueError(f"Round.train: expected a pipeline stage, got {self.train.stage!r}")


@dataclass(frozen=True)
class Recipe:
    name: str
    about: str
    encoder: TrainConfig
    pipeline: TrainConfig
    tune: TrainConfig | None = None
    rounds: tuple[Round, ...] = ()
    llm_steps: int = 300
    end_to_end: TrainConfig | None = None  # stage 3 after the others: the encoder trained by the driving loss too
    towns: tuple[str, ...] = TINY_TOWNS
    holdout_town05: bool = True  # the collection never drives Town05 (LangAuto's holdout), even if towns has it
    count: int = 1  # routes per town and tier in the expert's collection
    collect: CollectConfig = RECOVERY
    workers: int = 2  # collection processes

    def __post_init__(self):
        for field, stage in (("encoder", "encoder"), ("pipeline", "pipeline"), ("tune", "pipeline"),
                             ("end_to_end", "end_to_end")):
            cfg = getattr(self, field)
            if cfg is not None and cfg.stage != stage:
                raise ValueError(f"Recipe.{field}: expected the {stage} stage, got {cfg.stage!r}")
        if self.collect.student:
            raise ValueError("Recipe.collect: the expert's collection has no student (rounds have)")

    def to_dict(self) -> dict:
        """Plain JSON data (recipe.json); ``recipe_from_dict`` gives the same recipe back."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def stages(self) -> list[str]:
        """The stage folders in order (each a folder of the recipe's DIR)."""
        return (["llm", "train", "encoder", "pipeline"] + (["tune"] if self.tune else [])
                + [f"round{k}" for k in range(1, len(self.rounds) + 1)] + (["e2e"] if self.end_to_end else []))


def _pipeline(**kw) -> TrainConfig:
    return TrainConfig(stage="pipeline", batch_size=8, history=16, **TRAINING, **kw)


_ENCODER = TrainConfig(stage="encoder", steps=2500, batch_size=16, road_weight=1.0, lane_weight=1.0, **TRAINING)
_OURS = dict(lateral_loss="l2", waypoint_prior="speed", waypoint_target="route", max_speed_mps=4.0)
_PAPER = dict(lateral_loss="l1", longitudinal_loss="l1", waypoint_prior="none", waypoint_target="driven",
              max_speed_mps=0.0)
_NOSPEED = {**_OURS, "waypoint_prior": "none", "speed_input": "off"}


def _tiny_stages(steps: int = 2500, encoder_steps: int = 2500, **head) -> dict:
    """tiny's three training stages (``encoder_steps`` of stage 1, ``steps`` of stage 2, 1,000 of fine-tuning
    with both errors squared), with ``head``'s stage-2 settings (default ours) in both of the last two."""
    head = head or _OURS
    return dict(encoder=dataclasses.replace(_ENCODER, steps=encoder_steps), pipeline=_pipeline(steps=steps, **head),
                tune=_pipeline(steps=1000, warmup_steps=50, longitudinal_loss="l2", **head))


def _round(head: dict, target: str = "plan", **repeats) -> Round:
    """One distillation round on seed 1's routes: 1,500 stage-2 steps with ``head``'s settings, the plan as the
    target (a student's own path is none; ``mixed``: on the student's episodes only), both errors squared,
    ``repeats``' window kinds drawn more."""
    return Round(seed=1, train=_pipeline(steps=1500, warmup_steps=50, longitudinal_loss="l2", **repeats,
                                         **{**head, "waypoint_target": target}))


PRESETS: dict[str, Recipe] = {r.name: r for r in (
    Recipe("paper", "the paper's plain settings: the four pre-training losses, L1 on the driven waypoints, no "
           "speed prior, no speed cap, no fine-tuning, the expert's usual small disturbances",
           encoder=dataclasses.replace(_ENCODER, road_weight=0.0, lane_weight=0.0),
           pipeline=_pipeline(steps=2500, **_PAPER), collect=CollectConfig()),
    Recipe("tiny", "the committed checkpoint's: the road and lane targets, the recovery collection, centreline "
           "targets with the speed prior and a 4 m/s cap, then both coordinates' errors squared", **_tiny_stages()),
    Recipe("lmdrive-tiny", "the LMDrive-style comparison: tiny's data, encoder, stages and budget, with the LLM frozen "
           "and no LoRA (only the Q-Former's query side, the projection and the heads learn)",
           **_tiny_stages(llm_train="frozen", **_OURS)),
    Recipe("tiny-e2e", "the end-to-end ablation: tiny, then 500 steps of stage 3 (the encoder unfrozen and trained by "
           "the driving loss from the images) at tiny's fine-tuning settings", **_tiny_stages(),
           end_to_end=dataclasses.replace(_pipeline(steps=500, warmup_steps=50, longitudinal_loss="l2", **_OURS),
                                          stage="end_to_end")),
    Recipe("tiny-town05", "the Town05-holdout ablation: tiny with Town05's routes in the collection too",
           **_tiny_stages(), towns=TINY_TOWNS + ("Town05",), holdout_town05=False),
    Recipe("tiny-nospeed", "the speed-input ablation: tiny with a waypoint head that never reads the ego speed (and so "
           "no speed prior): how fast to go must come from what the frames show", **_tiny_stages(**_NOSPEED)),
    Recipe("tiny-nospeed-dagger", "tiny-nospeed, then one distillation round driven by its checkpoint: the expert's "
           "plan as the target, braking windows and starts drawn twice",
           **_tiny_stages(**_NOSPEED), rounds=(_round(_NOSPEED, brake_repeat=2, go_repeat=2),)),
    Recipe("tiny-wide", "tiny on three times the routes (3 per town and tier) rendered on the tiny rig (the cameras "
           "at the model's own 128 x 96), with 3,000 steps of stage 1 and of stage 2",
           **_tiny_stages(steps=3000, encoder_steps=3000),
           count=3, collect=dataclasses.replace(RECOVERY, rig="tiny")),
    Recipe("tiny-dagger", "tiny, then one distillation round driven by its checkpoint: the expert's plan as the "
           "target (it stops where the expert stops), braking windows drawn twice and starts 4 times",
           **_tiny_stages(), rounds=(_round(_OURS, brake_repeat=2, go_repeat=4),)),
    Recipe("tiny-dagger-mixed", "tiny-dagger with the targets per episode: the centreline target on the expert's own "
           "collection (where it stood it drives off later), the plan only on the episodes the student drove",
           **_tiny_stages(), rounds=(_round(_OURS, "mixed", brake_repeat=2, go_repeat=4),)),
    Recipe("tiny-dagger-route", "tiny, then one distillation round driven by its checkpoint with the centreline "
           "target on every episode (the student's drift leads back to the lane, at the pace the car went: it stops "
           "only where the car stood), no braking or start windows drawn more",
           **_tiny_stages(), rounds=(_round(_OURS, "route"),)),
    Recipe("tiny-wide-dagger", "tiny-wide, then tiny-dagger-mixed's round driven by its checkpoint (on 3 routes per "
           "town and tier, rendered on the tiny rig)",
           **_tiny_stages(steps=3000, encoder_steps=3000), count=3, collect=dataclasses.replace(RECOVERY, rig="tiny"),
           rounds=(_round(_OURS, "mixed", brake_repeat=2, go_repeat=4),)),
)}


def recipe_from_dict(d: dict) -> Recipe:
    """A Recipe from its ``to_dict`` (recipe.json); unknown keys raise."""
    d = dict(d)
    for key in ("encoder", "pipeline", "tune", "end_to_end"):
        if d.get(key) is not None:
            d[key] = TrainConfig.from_dict(d[key])
    d["rounds"] = tuple(from_known(Round, {**r, "train": TrainConfig.from_dict(r["train"])}, "Round")
                        for r in d.get("rounds", ()))
    d["towns"] = tuple(d.get("towns", TINY_TOWNS))
    if "collect" in d:
        d["collect"] = CollectConfig.from_dict(d["collect"])
    return from_known(Recipe, d, "Recipe")


def _recipe_of(record: dict) -> Recipe | None:
    try:
        return recipe_from_dict(record.get("recipe", {}))
    except (ValueError, TypeError, KeyError):
        return None


def _write_record(out: Path, record: dict) -> None:
    tmp = out / "recipe.json.tmp"
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(out / "recipe.json")


def _record(out: Path) -> dict:
    f = out / "recipe.json"
    return D.read_json(f) if f.exists() else {}


def shared_stages(recipe: Recipe, other: Recipe) -> list[str]:
    """The leading stages two recipes run alike (the same settings for them and for every stage before):
    llm (its steps), train (towns, holdout, count, collection, workers), encoder, pipeline, tune and the
    rounds, in that order."""
    same = [("llm", recipe.llm_steps == other.llm_steps),
            ("train", (recipe.towns, recipe.holdout_town05, recipe.count, recipe.collect, recipe.workers)
             == (other.towns, other.holdout_town05, other.count, other.collect, other.workers)),
            ("encoder", _reads(recipe.encoder, False) == _reads(other.encoder, False)),
            ("pipeline", _reads(recipe.pipeline) == _reads(other.pipeline))]
    if recipe.tune is not None or other.tune is not None:
        same.append(("tune", recipe.tune is not None and _reads(recipe.tune) == _reads(other.tune)))
    for k, rnd in enumerate(recipe.rounds, 1):
        same.append((f"round{k}", k <= len(other.rounds) and _round_reads(other.rounds[k - 1]) == _round_reads(rnd)))
    if len(other.rounds) > len(recipe.rounds):
        same.append((f"round{len(recipe.rounds) + 1}", False))
    if recipe.end_to_end is not None or other.end_to_end is not None:
        same.append(("e2e", recipe.end_to_end is not None and _reads(recipe.end_to_end) == _reads(other.end_to_end)))
    return [name for name, _ok in itertools.takewhile(lambda kv: kv[1], same)]


def _reads(cfg: TrainConfig | None, from_init: bool = True) -> dict | None:
    """What a stage's training reads (``TrainConfig.read_settings``): stages 2-3 of a recipe start from the
    stage before. A setting the stage never reads (a default changed since) keeps a finished stage the same."""
    return None if cfg is None else cfg.read_settings(from_init)


def _round_reads(rnd: Round) -> dict:
    return {**dataclasses.asdict(rnd), "train": _reads(rnd.train)}


def same_recipe(recipe: Recipe, other: Recipe) -> bool:
    """The same name and every stage run alike (``shared_stages``): a folder of one resumes as the other."""
    return recipe.name == other.name and shared_stages(recipe, other) == recipe.stages() == other.stages()


def reuse_stages(recipe: Recipe, out: Path, source: Path) -> list[str]:
    """Link into ``out`` the finished stages of the recipe folder ``source`` that ``recipe`` would run alike
    (``shared_stages``); returns their names. A stage folder ``out`` has of its own (not a link to
    ``source``'s) ends the linking there: what it holds is this recipe's."""
    src = _record(Path(source))
    if not src:
        raise ValueError(f"{source}: no recipe.json (not a recipe's folder)")
    linked = []
    for name in shared_stages(recipe, recipe_from_dict(src["recipe"])):
        if name not in src["stages"]:
            break
        target, origin = out / name, (Path(source) / name).resolve()
        if target.is_symlink() and target.resolve() == origin:
            linked.append(name)
            continue
        if target.exists() or target.is_symlink():
            break
        target.symlink_to(origin, target_is_directory=True)
        linked.append(name)
    return linked


def link_cache(source: Path, cache: Path) -> int:
    """Hard-link into ``cache`` the token files of another recipe folder's cache ``source`` that it lacks
    (both ``<encoder hash>/<episode>.pt``: a file is only ever read for its own encoder and episode, so
    the shared encoder's tokens are not computed again); a copy where a hard link cannot be made.
    Sharing the files is safe because ``train.cache_features`` never rewrites one in place (it writes a
    temporary file and renames it over). Returns how many were linked or copied."""
    n = 0
    for f in sorted(Path(source).glob("*/*.pt")) if Path(source).is_dir() else []:
        target = Path(cache) / f.parent.name / f.name
        if target.exists():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            target.hardlink_to(f)
        except OSError:
            shutil.copyfile(f, target.with_suffix(".tmp"))
            target.with_suffix(".tmp").replace(target)
        n += 1
    return n


def timed_stage(clock: Path, fn, every_s: float = 30.0) -> float:
    """Run ``fn()``; returns its seconds over every run a kill or crash cut short: ``clock`` holds those
    seconds while the stage runs (rewritten every ``every_s``, and when it raises), is read back when the
    stage starts again and removed when it finishes."""
    clock = Path(clock)
    before = float(clock.read_text()) if clock.is_file() else 0.0
    t0 = time.perf_counter()

    def write() -> float:
        spent = before + time.perf_counter() - t0
        tmp = clock.with_name(clock.name + ".tmp")
        tmp.write_text(f"{spent:.1f}")
        tmp.replace(clock)
        return spent

    stop = threading.Event()

    def heartbeat() -> None:
        while not stop.wait(every_s):  # (a kill leaves the last of these)
            write()

    beat = threading.Thread(target=heartbeat, daemon=True)
    beat.start()
    try:
        fn()
    finally:
        stop.set()
        beat.join()
        spent = write()
    clock.unlink()
    return spent


def _training_wall_s(folder: Path) -> float:
    """A training stage's seconds over every run a kill resumed (its log's last ``wall_s``; 0 without)."""
    log = folder / "train_log.jsonl"
    lines = log.read_text().splitlines() if log.is_file() else []
    return float(json.loads(lines[-1]).get("wall_s", 0.0)) if lines else 0.0


def run_recipe(recipe: Recipe, out: Path, progress: bool = True, reuse: Path | None = None) -> Path:
    """Run (or resume) every stage of ``recipe`` in ``out``; returns the last stage's checkpoint folder.
    ``reuse``: another recipe's folder whose finished stages this one shares (``reuse_stages``) are linked
    instead of run again (the LMDrive-style recipe on tiny's data and encoder); a linked encoder brings its
    token cache along (``link_cache``)."""
    from bevdriver.llm import make_tiny_llm_folder
    from langauto.collect import collect
    from langauto.provenance import code_commit
    from langauto.routes import training_routes

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder (--out is the recipe's folder)")
    out.mkdir(parents=True, exist_ok=True)
    record = _record(out)
    known = _recipe_of(record) if record else None  # (a record written before a field existed has its default)
    if record and (known is None or not same_recipe(known, recipe)):
        raise ValueError(f"{out} holds a run of another recipe ({record.get('name')!r} with other settings): "
                         "use a new --out folder")
    record = record or {"name": recipe.name, "recipe": recipe.to_dict(), "commit": code_commit(), "stages": {}}
    if reuse is not None:
        linked = reuse_stages(recipe, out, reuse)
        for name in linked:
            record["stages"].setdefault(name, {"seconds": 0.0, "commit": code_commit(),
                                               "reused": str(Path(reuse).resolve())})
        _write_record(out, record)  # now: a rerun without --reuse must not train into the links
        if "encoder" in linked and "pipeline" not in linked:
            link_cache(Path(reuse) / "pipeline" / "features", out / "pipeline" / "features")

    def done(stage: str, seconds: float) -> None:
        record["stages"][stage] = {"seconds": round(seconds, 1), "commit": code_commit()}
        _write_record(out, record)

    def stage(name: str, fn) -> None:
        if name in record["stages"]:
            return
        seconds = timed_stage(out / f".{name}.seconds", fn)
        done(name, max(seconds, _training_wall_s(out / name)))

    stage("llm", lambda: make_tiny_llm_folder(out / "llm", steps=recipe.llm_steps))
    stage("train", lambda: collect(training_routes(recipe.towns, recipe.count, 0, "train", recipe.holdout_town05),
                                   out / "train", recipe.collect, workers=recipe.workers, progress=progress))
    encoder = dataclasses.replace(recipe.encoder, llm_path=str((out / "llm").resolve()))
    stage("encoder", lambda: train(encoder, out / "train", out / "encoder", progress=progress))
    cache = out / "pipeline" / "features"
    stage("pipeline", lambda: train(recipe.pipeline, out / "train", out / "pipeline",
                                    init=str(out / "encoder" / "checkpoint"), progress=progress))
    last = out / "pipeline" / "checkpoint"
    if recipe.tune is not None:
        stage("tune", lambda: train(recipe.tune, out / "train", out / "tune", init=str(last), progress=progress,
                                    cache=cache))
        last = out / "tune" / "checkpoint"
    data = [out / "train"]
    for k, rnd in enumerate(recipe.rounds, 1):
        folder, student = out / f"round{k}", last
        cfg = dataclasses.replace(recipe.collect, student="bevdriver", beta=rnd.beta, takeover_m=rnd.takeover_m,
                                  max_frames=rnd.max_frames, student_options={"checkpoint": str(student.resolve())})
        data.append(folder / "data")

        def one_round(folder=folder, cfg=cfg, rnd=rnd, student=student, data=tuple(data)):
            collect(training_routes(recipe.towns, recipe.count, rnd.seed, "train", recipe.holdout_town05),
                    folder / "data", cfg, workers=recipe.workers, progress=progress)
            train(rnd.train, list(data), folder, init=str(student), progress=progress, cache=cache)

        stage(f"round{k}", one_round)
        last = folder / "checkpoint"
    if recipe.end_to_end is not None:  # from the images (no token cache: the encoder is what trains)
        stage("e2e", lambda: train(recipe.end_to_end, data, out / "e2e", init=str(last), progress=progress))
        last = out / "e2e" / "checkpoint"
    return last


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    from langauto.options import Parser

    p = Parser(prog="bevdriver recipe", description=__doc__.splitlines()[0])
    p.add_argument("name", nargs="?", choices=sorted(PRESETS), help="the recipe (--list: what each is)")
    p.add_argument("--out", help="the recipe's folder (resumes what is there)")
    p.add_argument("--list", action="store_true", help="print every recipe's stages and settings")
    p.add_argument("--reuse", metavar="DIR", help="another recipe's folder: the stages this recipe runs alike "
                   "(llm, collection, encoder) are linked from it, not run again")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    if a.list:
        for r in PRESETS.values():
            print(f"{r.name}: {r.about}\n  stages: {' '.join(r.stages())}")
        return 0
    if not a.name or not a.out:
        p.error("NAME and --out are required (or --list)")
    print(run_recipe(PRESETS[a.name], Path(a.out), progress=not a.quiet, reuse=Path(a.reuse) if a.reuse else None))
    return 0
