"""bevdriver's error boundary: bad checkpoints, datasets, run folders and options end in one ``error:`` line.

Each case runs the real command (``bevdriver.cli.main``) on a broken copy of a real input: exit 1 (2 for
a wrong command line), exactly one line on stderr naming the file (and the field where there is one),
never a traceback.
"""

import json
import shutil
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from bevdriver.cli import main as bevdriver  # noqa: E402
from bevdriver.publish import main as publish  # noqa: E402
from tests.bevdriver.test_data import N, _pose, _sensor_frame  # noqa: E402
from langauto import dataset as D  # noqa: E402
from langauto.collect import future_positions, write_frame_record  # noqa: E402


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A tiny dataset (one 80-frame episode written by the recorder's writer) and a checkpoint copy without
    its weights (each case adds its own)."""
    root = tmp_path_factory.mktemp("bad")
    ep = root / "data" / "route_a"
    meas = []
    for k in range(N):
        x, y, theta = _pose(k)
        meas.append({"x": x, "y": y, "theta": theta, "speed": 5.0, "light_state": "none", "is_stop_sign_present": False,
                     "is_junction": False, "should_brake": False})
    for k in range(N):
        meas[k]["future_waypoints"], meas[k]["future_known"] = future_positions(meas[k], meas[k + 1:])
        write_frame_record(D.frame_dir(ep, k), _sensor_frame(k), meas[k], {"vehicles": [], "walkers": [], "lights": []})
    (ep / "clips.json").write_text(json.dumps({"clips": [{"start": 0, "end": 30, "text": "turn left", "id": 0,
                                                          "family": "Turn-01", "misleading": False, "completed": True}]}))
    (root / "data" / "index.json").write_text(json.dumps([{"route_id": "route_a", "frames": N}]))
    tiny = Path(__file__).parents[2] / "bevdriver" / "checkpoints" / "tiny"
    (root / "ck").mkdir()
    shutil.copytree(tiny / "llm", root / "ck" / "llm")
    shutil.copy(tiny / "config.json", root / "ck" / "config.json")
    (root / "weights.pt").symlink_to(tiny / "weights.pt")
    (root / "a_file").write_text("x")
    return root


def _broken(root, tmp_path, where: str, name: str, content):
    """A copy of the dataset ('data') or the checkpoint ('ck') with ``name`` replaced by ``content``
    (bytes, a JSON value, a callable on the parsed JSON, or 'DIR' for a folder)."""
    dest = tmp_path / where
    shutil.copytree(root / where, dest, symlinks=True)
    if where == "ck":
        shutil.copy(root / "weights.pt", dest / "weights.pt")
    f = dest / name
    if content == "DIR":
        f.unlink()
        f.mkdir()
    elif isinstance(content, bytes):
        f.write_bytes(content)
    elif callable(content):
        f.write_text(json.dumps(content(json.loads(f.read_text()))))
    else:
        f.write_text(json.dumps(content))
    return dest


def _one_error(capsys, phrase):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and "it/s]" not in ln]  # transformers' loading bar
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert phrase in lines[0], lines[0]


def _weights(kind):
    def make(f):
        if kind == "list":
            torch.save([1, 2], f)
        elif kind == "shape":
            torch.save({"encoder.image_pos": torch.zeros(3, 3)}, f)
    return make


CHECKPOINTS = [  # (file in the checkpoint, its content, a phrase of the error)
    ("config.json", [], "config.json: expected a JSON object"),
    ("config.json", {}, "config.json: missing field 'model'"),
    ("config.json", b"", "config.json"),
    ("config.json", "DIR", "config.json"),
    ("config.json", lambda c: {**c, "lidar_points": None}, "lidar_points"),
    ("config.json", lambda c: {**c, "model": {**c["model"], "llm": {**c["model"]["llm"], "path": "/nonexistent"}}},
     "model.llm.path"),
    ("weights.pt", b"garbage", "weights.pt"),
    ("weights.pt", b"", "weights.pt"),
    ("weights.pt", "list", "weights.pt: expected a dict of named tensors"),
    ("weights.pt", "shape", "encoder.image_pos (3, 3)"),
]


@pytest.mark.parametrize("name,content,phrase", CHECKPOINTS, ids=[f"{n}-{i}" for i, (n, _c, _p) in enumerate(CHECKPOINTS)])
def test_a_broken_checkpoint_is_one_error_line(root, tmp_path, capsys, name, content, phrase):
    if content in ("list", "shape"):
        ck = _broken(root, tmp_path, "ck", "config.json", lambda c: c)
        _weights(content)(ck / name)
    else:
        ck = _broken(root, tmp_path, "ck", name, content)
    assert bevdriver(["eval-open-loop", "--checkpoint", str(ck), "--data", str(root / "data")]) == 1
    _one_error(capsys, phrase)


DATASETS = [  # (file in the dataset, its content, a phrase of the error)
    ("index.json", {"a": 1}, "index.json: expected a JSON list"),
    ("index.json", [{}], "index.json: expected a list of"),
    ("index.json", "DIR", "index.json"),
    ("route_a/clips.json", [], "clips.json: expected a JSON object"),
    ("route_a/clips.json", {}, "field 'clips'"),
    ("route_a/clips.json", {"clips": [{"start": "0", "end": 3, "text": "x"}]}, "clip 0: expected integer"),
    ("route_a/clips.json", {"clips": [{"start": 30, "end": 3, "text": "x"}]}, "start <= end"),
    ("route_a/clips.json", {"clips": [{"start": 0, "end": 3}]}, "'text'"),
    ("route_a/clips.json", {"clips": [{"start": 0, "shown_end": 3, "text": "x"}]}, "clip 0: expected integer"),
    ("route_a/frames/000000/measurements.json", lambda m: {k: v for k, v in m.items() if k != "speed"},
     "000000: missing field 'speed'"),
    ("route_a/frames/000000/measurements.json", [], "measurements.json: expected a JSON object"),
    ("route_a/frames/000000/measurements.json", lambda m: {**m, "speed": "fast"}, "000000"),
    ("route_a/frames/000000/rgb_front.jpg", b"hello", "000000"),
]


@pytest.mark.parametrize("name,content,phrase", DATASETS, ids=[f"{n.split('/')[-1]}-{i}" for i, (n, _c, _p) in enumerate(DATASETS)])
def test_a_broken_dataset_is_one_error_line(root, tmp_path, capsys, name, content, phrase):
    data = _broken(root, tmp_path, "data", name, content)
    ck = _broken(root, tmp_path, "ck", "config.json", lambda c: c)
    assert bevdriver(["eval-open-loop", "--checkpoint", str(ck), "--data", str(data)]) == 1
    _one_error(capsys, phrase)


def test_bad_run_folders_and_options_are_one_error_line(root, tmp_path, capsys):
    d = str(root / "data")
    assert bevdriver(["train-encoder", "--data", d, "--out", str(root / "a_file"), "--steps", "1"]) == 1
    _one_error(capsys, "a_file: exists and is not a folder")
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("[1]")
    assert bevdriver(["train-encoder", "--data", d, "--out", str(run), "--steps", "1"]) == 1
    _one_error(capsys, "run.json: expected a JSON object")
    assert bevdriver(["build-llm", str(root / "a_file"), "--steps", "1"]) == 1  # refused before any training
    _one_error(capsys, "a_file: exists and is not a folder")
    for flag, value in (("--history", "0"), ("--history", "41"), ("--max-windows", "-1"), ("--out", str(tmp_path))):
        with pytest.raises(SystemExit) as exit_:
            bevdriver(["eval-open-loop", "--checkpoint", "x", "--data", d, flag, value])
        assert exit_.value.code == 2
        assert flag in capsys.readouterr().err


def test_publish_never_deletes_what_it_publishes(root, tmp_path, capsys):
    from tests.bevdriver.test_publish import _recipe

    runs = _recipe(tmp_path / "runs")
    src = runs / "tune" / "checkpoint"
    for dest in (src, runs / "tune", runs, src / "inside", runs / "encoder"):
        assert publish([str(runs), "--dest", str(dest)]) == 1
        _one_error(capsys, "would replace the run it publishes from")
        assert (src / "weights.pt").read_bytes() == b"t" and (runs / "encoder" / "train_log.jsonl").exists()
    assert publish([str(runs), "--dest", str(root / "a_file")]) == 1
    _one_error(capsys, "a_file: exists and is not a folder")
    (runs / "recipe.json").write_text("[]")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "kept").write_text("k")
    assert publish([str(runs), "--dest", str(tmp_path / "out")]) == 1
    _one_error(capsys, "recipe.json: expected a JSON object")
    assert (tmp_path / "out" / "kept").exists()  # checked before DEST was replaced


@pytest.mark.slow
def test_a_corrupt_feature_cache_file_is_computed_again(root, tmp_path):
    from bevdriver.checkpoint import load_checkpoint
    from bevdriver.train import cache_features, cache_name, encoder_hash

    ck = _broken(root, tmp_path, "ck", "config.json", lambda c: c)
    model, _meta = load_checkpoint(ck)
    ep = root / "data" / "route_a"
    first = cache_features(model, root / "data", tmp_path / "cache", 64, progress=False)[ep][0]
    f = tmp_path / "cache" / encoder_hash(model) / cache_name(ep)
    assert f.exists()
    for junk in (b"junk", b""):
        f.write_bytes(junk)
        again = cache_features(model, root / "data", tmp_path / "cache", 64, progress=False)[ep][0]
        assert torch.equal(again, first)


def test_recipe_and_publish_options_are_one_error_line(capsys):
    for argv, phrase in ((["recipe"], "NAME and --out are required"), (["recipe", "nope", "--out", "x"], "invalid choice"),
                         (["publish"], "the following arguments are required")):
        assert bevdriver(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and phrase in err


def test_train_lane_on_broken_input_is_one_error_line(root, tmp_path, capsys):
    out = str(tmp_path / "lane")
    # the fixture's frames are written before recorder format 3: no centreline labels
    assert bevdriver(["train-lane", "--data", str(root / "data"), "--out", out, "--steps", "1", "--quiet"]) == 1
    _one_error(capsys, "000000/measurements.json: missing field 'route_offset_m'")
    data = _broken(root, tmp_path, "data", "route_a/frames/000000/measurements.json",
                   lambda m: {**m, "route_offset_m": 0.0, "route_heading_rad": 0.0})
    (data / "route_a" / "frames" / "000000" / D.LIDAR_FILE).write_bytes(b"junk")
    assert bevdriver(["train-lane", "--data", str(data), "--out", out, "--steps", "1", "--stride", "100"]) == 1
    _one_error(capsys, "000000/lidar.npy")
    assert bevdriver(["train-lane", "--data", str(root / "nothing"), "--out", out]) == 1
    _one_error(capsys, "no index.json")
    assert bevdriver(["train-lane", "--data", str(root / "data"), "--out", out, "--pose-p", "2"]) == 1
    _one_error(capsys, "pose_p")
