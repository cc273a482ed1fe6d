"""Publishing a recipe's checkpoint: the last stage's weights, every stage's log, the command, the size limit."""

import json

import pytest

from bevdriver.publish import main, publish


def _stage(root, name, weights: bytes):
    (root / name / "checkpoint").mkdir(parents=True)
    (root / name / "checkpoint" / "weights.pt").write_bytes(weights)
    (root / name / "train_log.jsonl").write_text(f'{{"step": 1, "stage": "{name}"}}\n')


def test_publish_takes_the_stage_it_is_given(tmp_path):
    runs = tmp_path / "runs"
    _stage(runs, "encoder", b"e")
    _stage(runs, "pipeline", b"p")
    _stage(runs, "tune", b"t")  # a fine-tuning left from an earlier run is not taken unless asked for
    dest = publish(runs, tmp_path / "a", "make train-tiny")
    assert (dest / "weights.pt").read_bytes() == b"p" and not (dest / "tune_train_log.jsonl").exists()
    dest = publish(runs, tmp_path / "b", "make train-tiny TUNE_STEPS=5", "tune")
    assert (dest / "weights.pt").read_bytes() == b"t"
    assert {f.name for f in dest.glob("*_train_log.jsonl")} == {"encoder_train_log.jsonl", "pipeline_train_log.jsonl",
                                                                 "tune_train_log.jsonl"}
    assert (dest / "command.txt").read_text() == "make train-tiny TUNE_STEPS=5\n"
    _stage(runs, "safety", b"s")  # the safety heads, fitted on the fine-tuned checkpoint or on the pipeline's
    for init, tuned in ((runs / "tune" / "checkpoint", True), (runs / "pipeline" / "checkpoint", False)):
        (runs / "safety" / "run.json").write_text(json.dumps({"init": str(init)}))
        dest = publish(runs, tmp_path / f"c{tuned}", "make train-tiny SAFETY=1", "safety")
        assert (dest / "weights.pt").read_bytes() == b"s" and (dest / "safety_run.json").exists()
        assert (dest / "tune_train_log.jsonl").exists() == tuned and (dest / "safety_train_log.jsonl").exists()


def test_publish_refuses_a_checkpoint_over_30_mb_and_a_missing_one(tmp_path):
    with pytest.raises(FileNotFoundError):
        publish(tmp_path / "none", tmp_path / "x", "c")
    with pytest.raises(ValueError, match="stage"):
        publish(tmp_path / "none", tmp_path / "x", "c", "encoder")
    _stage(tmp_path / "big", "pipeline", bytes(31 << 20))
    with pytest.raises(ValueError, match="30 MB"):
        publish(tmp_path / "big", tmp_path / "y", "c")


def test_publish_command_line_errors_are_one_line(tmp_path, capsys):
    assert main([str(tmp_path / "none"), str(tmp_path / "x"), "c"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "no trained checkpoint" in err
