"""The recipes as code: presets that say every stage, a run from nothing with a distillation round,
resumed stage by stage (its seconds counted over every run), and a folder that refuses another recipe."""

import dataclasses
import json

import pytest

from bevdriver.recipe import PRESETS, Recipe, Round, link_cache, recipe_from_dict, run_recipe, same_recipe, timed_stage
from bevdriver.train import TrainConfig
from langauto.collect import CollectConfig


def test_every_preset_says_every_stage_and_round_trips():
    for recipe in PRESETS.values():
        assert recipe_from_dict(json.loads(json.dumps(recipe.to_dict()))) == recipe
        assert recipe.encoder.stage == "encoder" and recipe.pipeline.stage == "pipeline"
    paper, tiny = PRESETS["paper"], PRESETS["tiny"]
    assert paper.pipeline.waypoint_target == "driven" and paper.pipeline.lateral_loss == "l1" and paper.tune is None
    assert paper.encoder.road_weight == 0 and paper.pipeline.max_speed_mps == 0 and not paper.collect.disturb_min_fraction < 1
    assert tiny.tune is not None and tiny.pipeline.waypoint_prior == "speed" and tiny.pipeline.max_speed_mps == 4.0
    assert PRESETS["tiny-dagger"].rounds[0].train.waypoint_target == "plan"  # a student's own path is no target
    e2e, town05 = PRESETS["tiny-e2e"], PRESETS["tiny-town05"]
    assert e2e.stages()[-1] == "e2e" and e2e.end_to_end.stage == "end_to_end"
    assert "Town05" in town05.towns and not town05.holdout_town05 and PRESETS["tiny"].holdout_town05
    from bevdriver.recipe import shared_stages

    assert shared_stages(e2e, tiny) == tiny.stages()  # tiny, then stage 3: with --reuse only stage 3 runs
    assert shared_stages(PRESETS["lmdrive-tiny"], tiny) == ["llm", "train", "encoder"]
    nospeed = PRESETS["tiny-nospeed"]  # the speed-input ablation: only the head's input differs from tiny
    assert {nospeed.pipeline.speed_input, nospeed.tune.speed_input, nospeed.pipeline.waypoint_prior} == {"off", "none"}
    assert dataclasses.replace(nospeed.pipeline, speed_input="on", waypoint_prior="speed") == tiny.pipeline
    assert shared_stages(nospeed, tiny) == ["llm", "train", "encoder"]
    assert shared_stages(PRESETS["tiny-nospeed-dagger"], nospeed) == nospeed.stages()  # only its round runs
    wide = PRESETS["tiny-wide"]  # more routes, on the rig of the model's own camera size
    assert wide.count == 3 and wide.collect.rig == "tiny" and shared_stages(wide, tiny) == ["llm"]
    mixed, wide_dagger = PRESETS["tiny-dagger-mixed"], PRESETS["tiny-wide-dagger"]  # the targets per episode
    assert shared_stages(mixed, tiny) == tiny.stages() and shared_stages(wide_dagger, wide) == wide.stages()
    assert mixed.rounds[0].train == dataclasses.replace(PRESETS["tiny-dagger"].rounds[0].train, waypoint_target="mixed")
    assert wide_dagger.rounds == mixed.rounds
    route = PRESETS["tiny-dagger-route"]  # the centreline target on the student's episodes too, nothing drawn more
    assert shared_stages(route, tiny) == tiny.stages()
    assert route.rounds[0].train == dataclasses.replace(mixed.rounds[0].train, waypoint_target="route", brake_repeat=1,
                                                        go_repeat=1)
    # a setting that a stage never reads (a default changed since a folder was written) keeps its stages alike
    drift = dataclasses.replace(wide, encoder=dataclasses.replace(wide.encoder, lateral_loss="l1", max_speed_mps=0.0,
                                                                  waypoint_target="driven"),
                                pipeline=dataclasses.replace(wide.pipeline, road_weight=0.0, lane_weight=0.0))
    assert same_recipe(drift, wide) and shared_stages(wide_dagger, drift) == wide.stages()
    assert not same_recipe(dataclasses.replace(wide, pipeline=dataclasses.replace(wide.pipeline, lateral_loss="l1")), wide)
    assert not same_recipe(dataclasses.replace(wide, encoder=dataclasses.replace(wide.encoder, lane_weight=0.0)), wide)
    assert not same_recipe(wide_dagger, wide) and not same_recipe(e2e, tiny) and same_recipe(tiny, tiny)
    assert shared_stages(town05, tiny) == ["llm"]  # another collection, so another encoder
    old = {k: v for k, v in tiny.to_dict().items() if k not in ("end_to_end", "holdout_town05")}
    assert recipe_from_dict(old) == tiny  # a record from before those fields is the same recipe
    with pytest.raises(ValueError, match="unknown Recipe keys"):
        recipe_from_dict({**tiny.to_dict(), "epochs": 3})
    with pytest.raises(ValueError, match="pipeline stage"):
        Round(seed=1, train=TrainConfig(stage="encoder"))
    with pytest.raises(ValueError, match="no student"):
        dataclasses.replace(tiny, collect=CollectConfig(student="baseline"))


SMALL = dict(batch_size=2, history=8, clip_stride=8, lidar_points=1024, warmup_steps=1, log_every=1, threads=1,
             workers=0, save_every=100)


@pytest.mark.sumo
@pytest.mark.render
@pytest.mark.slow
def test_a_recipe_runs_from_nothing_through_a_distillation_round_and_resumes(tmp_path):
    pipe = TrainConfig(stage="pipeline", steps=2, waypoint_target="plan", **SMALL)
    micro = Recipe("micro", "a test's", encoder=TrainConfig(stage="encoder", steps=2, **SMALL), pipeline=pipe,
                   rounds=(Round(seed=3, train=dataclasses.replace(pipe, brake_repeat=2), max_frames=40),),
                   llm_steps=1, towns=("Town01",), collect=CollectConfig(max_frames=60, rig="tiny"), workers=1)
    last = run_recipe(micro, tmp_path, progress=False)
    assert last == tmp_path / "round1" / "checkpoint" and (last / "weights.pt").exists()
    assert json.loads((last / "config.json").read_text())["rig"] == "tiny"  # the tiny rig's data, all through
    record = json.loads((tmp_path / "recipe.json").read_text())
    assert list(record["stages"]) == micro.stages() == ["llm", "train", "encoder", "pipeline", "round1"]
    for name in ("encoder", "pipeline", "round1"):  # at least its training's time (a kill's resumed runs too)
        wall_s = json.loads((tmp_path / name / "train_log.jsonl").read_text().splitlines()[-1])["wall_s"]
        assert record["stages"][name]["seconds"] >= wall_s > 0
    index = json.loads((tmp_path / "round1" / "data" / "index.json").read_text())
    student = [json.loads((tmp_path / "round1" / "data" / e["route_id"] / "episode.json").read_text()) for e in index]
    assert student and all(e["distillation"]["student"] == "bevdriver" for e in student)
    assert all(e["distillation"]["student_options"]["checkpoint"] == str((tmp_path / "pipeline" / "checkpoint").resolve())
               for e in student)
    run = json.loads((tmp_path / "round1" / "run.json").read_text())
    assert run["data"] == [str((tmp_path / "train").resolve()), str((tmp_path / "round1" / "data").resolve())]
    assert run["init"] == str(tmp_path / "pipeline" / "checkpoint")
    # run again: every stage is there, nothing runs (the record and the checkpoint unchanged)
    stamp = (last / "weights.pt").stat().st_mtime_ns
    assert run_recipe(micro, tmp_path, progress=False) == last
    assert (last / "weights.pt").stat().st_mtime_ns == stamp
    assert json.loads((tmp_path / "recipe.json").read_text()) == record
    with pytest.raises(ValueError, match="another recipe"):
        run_recipe(dataclasses.replace(micro, llm_steps=2), tmp_path, progress=False)
    # the LMDrive-style variant on the same data and encoder: those stages linked, the LLM frozen without LoRA
    import torch

    from bevdriver.checkpoint import load_checkpoint

    frozen = dataclasses.replace(micro, name="micro-frozen", rounds=(),
                                 pipeline=dataclasses.replace(pipe, llm_train="frozen"),
                                 end_to_end=TrainConfig(stage="end_to_end", steps=1, llm_train="frozen", **SMALL))
    last = run_recipe(frozen, tmp_path / "frozen", progress=False, reuse=tmp_path)
    assert last == tmp_path / "frozen" / "e2e" / "checkpoint"  # stage 3 last, from the images
    for name in ("llm", "train", "encoder"):
        assert (tmp_path / "frozen" / name).is_symlink()
    assert json.loads((tmp_path / "frozen" / "recipe.json").read_text())["stages"]["encoder"]["reused"]
    source_tokens = sorted((tmp_path / "pipeline" / "features").glob("*/*.pt"))
    assert source_tokens  # the shared encoder's tokens were not computed again: the same files, hard-linked
    assert ({p.name for p in (tmp_path / "frozen" / "pipeline" / "features").iterdir()}
            == {p.name for p in (tmp_path / "pipeline" / "features").iterdir()})  # under the same encoder's hash
    for f in source_tokens:
        assert (tmp_path / "frozen" / "pipeline" / "features" / f.parent.name / f.name).samefile(f)
    model, _meta = load_checkpoint(last)
    assert model.cfg.llm.lora is False and not any("lora_" in n for n, _p in model.llm.named_parameters())
    base, _ = load_checkpoint(tmp_path / "encoder" / "checkpoint")
    llm_base = {n.replace(".base_layer", ""): p for n, p in base.llm.get_base_model().named_parameters()
                if "lora_" not in n}
    for n, p in model.llm.named_parameters():  # the LLM's weights are the pretrained ones, untouched
        assert torch.equal(p, llm_base[n]), n
    assert not torch.equal(model.proj.weight, base.proj.weight)  # what the frozen layout trains did move
    assert any(not torch.equal(a, b) for a, b in zip(model.encoder.state_dict().values(),
                                                    base.encoder.state_dict().values()))  # stage 3 moved the encoder


def test_link_cache_links_only_the_token_files_a_cache_lacks(tmp_path):
    src, dst = tmp_path / "a" / "features", tmp_path / "b" / "features"
    for key, name in (("enc1", "ep1.pt"), ("enc1", "ep2.pt"), ("enc2", "ep1.pt")):
        (src / key).mkdir(parents=True, exist_ok=True)
        (src / key / name).write_bytes(f"{key}/{name}".encode())
    (src / "enc1" / "ep3.tmp").write_bytes(b"half written")  # not a finished token file
    (dst / "enc1").mkdir(parents=True)
    (dst / "enc1" / "ep2.pt").write_bytes(b"its own")
    assert link_cache(src, dst) == 2
    assert (dst / "enc1" / "ep1.pt").samefile(src / "enc1" / "ep1.pt")
    assert (dst / "enc2" / "ep1.pt").read_bytes() == b"enc2/ep1.pt"
    assert (dst / "enc1" / "ep2.pt").read_bytes() == b"its own"  # what it had stays
    assert not (dst / "enc1" / "ep3.tmp").exists()
    assert link_cache(src, dst) == 0 and link_cache(tmp_path / "none", dst) == 0


def test_link_cache_copies_where_it_cannot_link(tmp_path, monkeypatch):
    import errno
    from pathlib import Path

    def cross_device(self, target):
        raise OSError(errno.EXDEV, "Invalid cross-device link")

    src, dst = tmp_path / "a", tmp_path / "b"
    (src / "enc1").mkdir(parents=True)
    (src / "enc1" / "ep1.pt").write_bytes(b"tokens")
    monkeypatch.setattr(Path, "hardlink_to", cross_device)
    assert link_cache(src, dst) == 1
    copied = dst / "enc1" / "ep1.pt"
    assert copied.read_bytes() == b"tokens" and not copied.samefile(src / "enc1" / "ep1.pt")
    assert list((dst / "enc1").iterdir()) == [copied]  # no temporary file left


def test_a_stage_cut_short_counts_its_seconds_over_every_run(tmp_path):
    import subprocess
    import sys
    import time

    clock = tmp_path / ".train.seconds"
    # killed (SIGKILL: no finally runs) while its clock beats every 50 ms
    child = subprocess.Popen([sys.executable, "-c", "import time; from bevdriver.recipe import timed_stage; "
                              f"timed_stage({str(clock)!r}, lambda: time.sleep(60), every_s=0.05)"])
    deadline = time.monotonic() + 60
    while not (clock.is_file() and float(clock.read_text()) >= 0.3) and time.monotonic() < deadline:
        time.sleep(0.05)
    child.kill()
    child.wait()
    killed_s = float(clock.read_text())
    assert killed_s >= 0.3

    def crash():
        time.sleep(0.2)
        raise RuntimeError("a crash")

    with pytest.raises(RuntimeError, match="a crash"):
        timed_stage(clock, crash, every_s=30.0)
    assert float(clock.read_text()) >= killed_s + 0.2  # written when it raised, too
    seconds = timed_stage(clock, lambda: time.sleep(0.1))
    assert seconds >= killed_s + 0.3 and not clock.exists()
