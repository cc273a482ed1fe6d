"""Publishing a recipe's checkpoint: the last stage's weights, every stage's log, the manifest, the size limit."""

import json

import pytest

from bevdriver.checkpoint import content_hash
from bevdriver.publish import main, publish
from bevdriver.recipe import PRESETS


def _recipe(root, name="tiny", weights=b"t", finished=None):
    """A recipe folder as ``bevdriver recipe`` leaves it (stage folders with a checkpoint and logs)."""
    recipe = PRESETS[name]
    stages = recipe.stages()
    for s in stages:
        (root / s / "checkpoint").mkdir(parents=True)
        (root / s / "checkpoint" / "config.json").write_text(json.dumps({"stage": s}))
        (root / s / "checkpoint" / "weights.pt").write_bytes(weights if s == stages[-1] else s.encode())
        (root / s / "train_log.jsonl").write_text(f'{{"step": 1, "stage": "{s}"}}\n')
    (root / "train" / "index.json").write_text(json.dumps([{"route_id": "a", "frames": 10}, {"route_id": "b", "frames": 5}]))
    done = stages if finished is None else stages[:finished]
    (root / "recipe.json").write_text(json.dumps({"name": name, "recipe": recipe.to_dict(), "commit": "abc",
                                                  "stages": {s: {"seconds": 60.0, "commit": "abc"} for s in done}}))
    return root


def test_publish_takes_the_last_stage_with_every_log_and_a_manifest(tmp_path):
    runs = _recipe(tmp_path / "runs")
    dest = publish(runs, tmp_path / "ck")
    assert (dest / "weights.pt").read_bytes() == b"t"  # the fine-tuning: tiny's last stage
    assert {f.name for f in dest.glob("*_train_log.jsonl")} == {f"{s}_train_log.jsonl" for s in PRESETS["tiny"].stages()}
    m = json.loads((dest / "manifest.json").read_text())
    assert m["recipe"] == "tiny" and m["commit"] == "abc" and m["command"] == "bevdriver recipe tiny --out DIR"
    assert m["wall_minutes"] == len(PRESETS["tiny"].stages()) * 1.0 and m["data"] == {"train": {"episodes": 2, "frames": 15}}
    assert m["checkpoint"] == content_hash(dest) == content_hash(runs / "tune" / "checkpoint")
    assert m["rows"] == [] and m["settings"] == PRESETS["tiny"].to_dict()


def test_publish_refuses_an_unfinished_recipe_a_big_checkpoint_and_rows_of_another(tmp_path):
    with pytest.raises(FileNotFoundError, match="recipe.json"):
        publish(tmp_path / "none", tmp_path / "x")
    with pytest.raises(ValueError, match="not finished"):
        publish(_recipe(tmp_path / "half", finished=3), tmp_path / "x")
    dest = publish(_recipe(tmp_path / "ok"), tmp_path / "ck")
    with pytest.raises(ValueError, match="30 MB"):
        publish(_recipe(tmp_path / "big", weights=bytes(31 << 20)), dest)
    assert (dest / "weights.pt").read_bytes() == b"t"  # the published checkpoint is still there
    run = tmp_path / "results"
    run.mkdir()
    (run / "results.jsonl").write_text(json.dumps({"route_id": "r", "rep": 0, "ds": 50.0, "rc": 100.0, "is": 0.5,
                                                 "agent_provenance": {"checkpoint": "0"}}) + "\n")
    with pytest.raises(ValueError, match="another checkpoint"):
        publish(tmp_path / "ok", dest, [run])
    assert (dest / "weights.pt").read_bytes() == b"t"


def test_publish_command_line_errors_are_one_line(tmp_path, capsys):
    assert main([str(tmp_path / "none"), "--dest", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "recipe.json" in err
