"""The dataset contract: a recorded frame and the same live frame decode to identical arrays."""

import io
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from langauto import dataset as D


def _cameras(h=120, w=160, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = {}
    for i, c in enumerate(D.CAMERAS):
        base = np.stack([xx * 255 // w, yy * 255 // h, np.full_like(xx, 60 * i)], axis=-1)
        out[c] = np.clip(base + rng.integers(-20, 21, (h, w, 3)), 0, 255).astype(np.uint8)
    return out


def _lidar(p=1500, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([-80, -80, -2], [80, 80, 8], (p, 3))
    return np.column_stack([xyz, rng.uniform(0, 1, p)]).astype(np.float32)


def test_live_frame_is_exactly_the_recorded_round_trip(tmp_path):
    cams, lidar = _cameras(), _lidar()
    live = D.live_frame(cams, lidar)
    assert live.rgb.shape == (4, 120, 160, 3) and live.rgb.dtype == np.uint8
    assert live.lidar.shape == (1500, 4) and live.lidar.dtype == np.float32
    folder = D.frame_dir(tmp_path / "ep", 7)
    assert folder == tmp_path / "ep" / "frames" / "000007"
    D.write_frame(folder, D.encode_frame(cams, lidar))
    recorded = D.read_frame(folder)
    assert np.array_equal(recorded.rgb, live.rgb) and np.array_equal(recorded.lidar, live.lidar)
    assert np.array_equal(D.read_lidar(folder), live.lidar)  # the LiDAR alone, as the whole frame gives it
    assert not list(folder.parent.glob("*.tmp"))
    # lossy as recorded: JPEG close to the input, LiDAR the float16 values
    assert np.abs(live.rgb.astype(int) - np.stack([cams[c] for c in D.CAMERAS])).mean() < 12  # +-20 pixel noise
    assert np.array_equal(live.lidar, lidar.astype(np.float16).astype(np.float32))


def test_cameras_are_in_contract_order_and_files_have_the_contract_encodings():
    colours = {"front": (250, 0, 0), "left": (0, 250, 0), "right": (0, 0, 250), "rear": (250, 250, 0)}
    cams = {c: np.broadcast_to(np.array(col, np.uint8), (48, 64, 3)).copy() for c, col in colours.items()}
    files = D.encode_frame(cams, _lidar(10))
    assert set(files) == set(D.SENSOR_FILES) == {"rgb_front.jpg", "rgb_left.jpg", "rgb_right.jpg", "rgb_rear.jpg",
                                                 "lidar.npy"}
    rgb = D.decode_frame(files).rgb
    for i, c in enumerate(D.CAMERAS):
        assert np.abs(rgb[i].reshape(-1, 3).mean(0) - colours[c]).max() < 4
    ref = io.BytesIO()
    Image.fromarray(cams["front"]).save(ref, format="JPEG", quality=90)
    assert files["rgb_front.jpg"] == ref.getvalue()  # quality 90, Pillow's defaults otherwise
    assert np.load(io.BytesIO(files["lidar.npy"])).dtype == np.float16


@pytest.mark.parametrize("change, message", [
    (lambda c, l: c.pop("rear"), "missing \\['rear'\\]"),
    (lambda c, l: c.update(top=c["front"]), "unknown \\['top'\\]"),
    (lambda c, l: c.update(left=c["left"].astype(np.float32)), "cameras\\['left'\\]"),
    (lambda c, l: c.update(right=c["right"][:, :16]), "cameras\\['right'\\]"),
])
def test_encode_frame_rejects_what_is_not_a_frame(change, message):
    cams, lidar = _cameras(24, 32), _lidar(5)
    change(cams, lidar)
    with pytest.raises(ValueError, match=message):
        D.encode_frame(cams, lidar)


def test_lidar_and_missing_files_are_checked():
    with pytest.raises(ValueError, match="lidar"):
        D.encode_frame(_cameras(24, 32), np.zeros((5, 3), np.float32))
    files = D.encode_frame(_cameras(24, 32), _lidar(5))
    del files["lidar.npy"]
    with pytest.raises(KeyError, match="lidar.npy"):
        D.decode_frame(files)


def test_a_broken_lidar_file_names_itself(tmp_path):
    folder = D.frame_dir(tmp_path / "ep", 0)
    D.write_frame(folder, D.encode_frame(_cameras(24, 32), _lidar(5)))
    np.save(folder / D.LIDAR_FILE, np.zeros((5, 3), np.float16))
    with pytest.raises(D.FileError, match=r"lidar\.npy: .*expected \(P, 4\)"):
        D.read_lidar(folder)
    (folder / D.LIDAR_FILE).write_bytes(b"garbage")
    with pytest.raises(D.FileError, match=r"lidar\.npy"):
        D.read_lidar(folder)
    (folder / D.LIDAR_FILE).unlink()
    with pytest.raises(D.FileError, match=r"lidar\.npy"):
        D.read_lidar(folder)


def test_labels_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    depth = {c: rng.uniform(0, 650, (24, 32)).astype(np.float32) for c in D.LABEL_CAMERAS}
    sem = {c: rng.integers(0, 23, (24, 32)).astype(np.uint8) for c in D.LABEL_CAMERAS}
    det = rng.normal(size=D.DETECTION_SHAPE).astype(np.float32)
    bev = rng.integers(0, 23, (40, 40)).astype(np.uint8)
    folder = tmp_path / D.frame_name(3)
    D.write_frame(folder, D.encode_labels(depth, sem, rng.integers(0, 23, 9), det, bev))
    assert np.array_equal(D.read_semantic(folder, "left"), sem["left"])
    assert np.abs(D.read_depth(folder, "front") - depth["front"]).max() <= 0.01
    depth["front"][0, 0] = 1000.0  # the sky saturates
    D.write_frame(tmp_path / "sky", D.encode_labels(depth, sem, np.zeros(1), det, bev))
    assert D.read_depth(tmp_path / "sky", "front")[0, 0] == pytest.approx(655.35)
    got = D.read_detection(folder)
    assert got.dtype == np.float32 and np.array_equal(got, det.astype(np.float16).astype(np.float32))
    assert np.array_equal(D.read_birdview(folder), bev)
    assert np.load(folder / D.LIDAR_SEMANTIC_FILE).dtype == np.uint8


def test_a_waypoint_is_a_target_only_where_driven():
    assert D.waypoint_valid({}).tolist() == [True] * 5  # datasets before format 2
    assert D.waypoint_valid({"future_known": 12}).tolist() == [True, True, False, False, False]
    assert D.waypoint_valid({"future_known": 0}).tolist() == [False] * 5
    with pytest.raises(ValueError, match="future_known"):
        D.waypoint_valid({"future_known": "12"})


def test_waypoint_targets_pick_half_second_steps():
    future = [(0.1 * (k + 1) * 10, -0.5) for k in range(50)]  # k + 1 frames later: x = k + 1 m
    wp = D.waypoint_targets(future)
    assert wp.dtype == np.float32 and wp.shape == (5, 2)
    assert wp[:, 0].tolist() == [5.0, 10.0, 15.0, 20.0, 25.0] and (wp[:, 1] == -0.5).all()
    with pytest.raises(ValueError, match=r"expected \(50, 2\) future positions"):
        D.waypoint_targets(future[:40])


def test_frame_waypoints_pick_the_driven_or_the_centreline_target():
    driven = [(k + 1.0, -0.5) for k in range(50)]
    route = [(k + 1.0, 0.0) for k in range(50)]
    meas = {"future_waypoints": driven, "route_waypoints": route, "future_known": 12}
    wp, ok = D.frame_waypoints(meas)  # driven by default (LMDrive's target)
    assert (wp[:, 1] == -0.5).all() and ok.tolist() == [True, True, False, False, False]
    wp, ok = D.frame_waypoints(meas, "route")
    assert wp[:, 0].tolist() == [5.0, 10.0, 15.0, 20.0, 25.0] and (wp[:, 1] == 0.0).all() and ok.sum() == 2
    with pytest.raises(ValueError, match="'route_waypoints' missing .*before format 3"):
        D.frame_waypoints({"future_waypoints": driven}, "route")
    with pytest.raises(ValueError, match="waypoint_target: expected one of"):
        D.frame_waypoints(meas, "centre")


def test_fixed_points_pad_and_cut_evenly():
    pts = np.arange(40, dtype=np.float32).reshape(10, 4)
    padded, valid = D.fixed_points(pts, 16)
    assert padded.shape == (16, 4) and valid.tolist() == [True] * 10 + [False] * 6
    assert np.array_equal(padded[:10], pts) and not padded[10:].any()
    sweep = np.repeat(np.arange(32, dtype=np.float32), 300)[:, None] * np.ones(4, np.float32)  # 32 rings, ring-major
    cut, valid = D.fixed_points(sweep, 4096)
    assert valid.all() and len(np.unique(cut[:, 0])) == 32  # every ring kept, not just the first ones
    assert np.array_equal(cut, D.fixed_points(sweep, 4096)[0])  # deterministic


def test_light_classes():
    assert [D.light_class(s) for s in ("red", "yellow", "green", "none", "off")] == [0, 1, 2, 3, 3]
    with pytest.raises(ValueError, match="blue"):
        D.light_class("blue")


def test_the_contract_does_not_import_torch():
    code = "import sys, langauto.dataset, langauto.control; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_dataset_names_the_one_rig_its_episodes_were_rendered_with(tmp_path):
    import json

    from langauto.dataset import dataset_rig

    def index(*rigs):
        eps = [{"route_id": f"r{k}", "frames": 1, **({"rig": rig} if rig else {})} for k, rig in enumerate(rigs)]
        (tmp_path / "index.json").write_text(json.dumps(eps))

    index("lmdrive", "lmdrive")
    assert dataset_rig(tmp_path) == "lmdrive"
    index(None)  # recorded before episodes named their rig: the recorder's default
    assert dataset_rig(tmp_path) == "default"
    index("lmdrive", "default")
    with pytest.raises(ValueError, match="several rigs"):
        dataset_rig(tmp_path)
