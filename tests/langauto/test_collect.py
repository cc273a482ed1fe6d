"""The recorder writes a dataset the Dataset class reads back; interrupted collections resume."""

import json
import shutil

import numpy as np
import pytest

from langauto.collect import CollectConfig, collect, collect_route
from langauto.routes import generate

pytestmark = [pytest.mark.sumo, pytest.mark.render]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    routes = generate("Town01", "tiny", 2, 3)
    collect(routes, root, CollectConfig(max_frames=160), workers=2, progress=False)
    assert not (root / "failed.json").exists()
    return root, routes


def test_frames_have_every_file_and_the_measurements(dataset):
    root, routes = dataset
    index = json.loads((root / "index.json").read_text())
    assert [e["route_id"] for e in index] == sorted(r.id for r in routes)
    frame = root / routes[0].id / "frames" / "000010"
    names = {p.name for p in frame.iterdir()}
    assert {"rgb_front.jpg", "rgb_left.jpg", "rgb_right.jpg", "rgb_rear.jpg", "depth_front.png", "semantic_left.png",
            "lidar.npy", "lidar_semantic.npy", "detection.npy", "birdview.png", "measurements.json",
            "actors.json"} <= names
    meas = json.loads((frame / "measurements.json").read_text())
    for key in ("x", "y", "theta", "speed", "target_speed", "command", "steer", "throttle", "brake", "weather_id",
                "is_junction", "is_vehicle_present", "is_pedestrian_present", "is_red_light_present",
                "should_brake", "future_waypoints", "future_known", "light_state"):
        assert key in meas
    assert len(meas["future_waypoints"]) == 50 and meas["future_known"] == 50
    assert json.loads((root / routes[0].id / "episode.json").read_text())["format"] == 2
    assert np.load(frame / "lidar.npy").dtype == np.float16
    assert not list((root / routes[0].id / "frames").glob("*.tmp"))


def test_future_waypoints_are_where_the_ego_went(dataset):
    root, routes = dataset
    frames = root / routes[0].id / "frames"
    a = json.loads((frames / "000020" / "measurements.json").read_text())
    b = json.loads((frames / "000030" / "measurements.json").read_text())
    c, s = np.cos(a["theta"]), np.sin(a["theta"])
    dx, dy = b["x"] - a["x"], b["y"] - a["y"]
    assert a["future_waypoints"][9] == pytest.approx((c * dx + s * dy, -s * dx + c * dy), abs=1e-6)


def test_clip_index_has_real_instructions(dataset):
    root, routes = dataset
    clips = json.loads((root / routes[0].id / "clips.json").read_text())["clips"]
    assert clips and all(2 <= (c["end"] - c["start"] + 1) / 10 <= 20 for c in clips)
    assert clips[0]["id"] == 60 and clips[0]["completed"]  # "start driving", done when the first instruction came
    nav = [c for c in clips if not c["misleading"]]
    assert all(c["shown_end"] >= c["end"] for c in nav)  # the last frame shown: past end where the 20 s cap cut
    assert all(c["shown_end"] == c["end"] for c in nav if c["completed"])
    assert all(a["shown_end"] < b["start"] for a, b in zip(nav, nav[1:]))
    assert all("[x]" not in c["text"] and "{" not in c["text"] for c in clips)


def test_dataset_reads_clips_into_tensors(dataset):
    torch = pytest.importorskip("torch")
    from bevdriver.data import ClipDataset, FrameDataset

    root, _ = dataset
    ds = ClipDataset(root, history=40, lidar_points=2048)
    assert len(ds) >= 2
    item = ds[0]
    assert item["rgb"].shape == (40, 4, 3, 120, 160) and item["rgb"].dtype == torch.uint8
    assert item["lidar"].shape == (40, 2048, 4) and item["waypoints"].shape == (40, 5, 2)
    assert isinstance(item["instruction"], str) and item["instruction"]
    done = 0
    for i in range(len(ds)):  # completion is marked on the last frame of clips whose instruction was done
        ep_dir, clip = ds.items[i]
        it = ds[i]
        n = int(it["valid"].sum())
        assert 1 <= n <= 40 and it["frame"][n - 1] == clip["end"]
        assert it["completed"].tolist() == [0] * (n - 1) + [1 if clip["completed"] else 0] + [0] * (40 - n)
        done += clip["completed"]
        for j in (0, n - 6):  # each frame's own waypoints: its own ego frame, 0.5 s later = 5 frames on
            a = json.loads((ep_dir / "frames" / f"{int(it['frame'][j]):06d}" / "measurements.json").read_text())
            b = json.loads((ep_dir / "frames" / f"{int(it['frame'][j]) + 5:06d}" / "measurements.json").read_text())
            c, s = np.cos(a["theta"]), np.sin(a["theta"])
            dx, dy = b["x"] - a["x"], b["y"] - a["y"]
            assert it["waypoints"][j, 0].tolist() == pytest.approx((c * dx + s * dy, -s * dx + c * dy), abs=1e-5)
    assert done >= 1
    frames = FrameDataset(root, lidar_points=2048)
    one = frames[10]
    assert one["detection"].shape == (20, 20, 7) and one["semantic"].shape == (120, 160)
    assert 0 <= one["light_state"].item() < 4 and one["frame"].item() == frames.index[10][1]


def test_an_interrupted_collection_resumes(dataset, tmp_path):
    root, routes = dataset
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    (copy / routes[1].id / "episode.json").unlink()  # as if killed mid-episode
    before = (copy / routes[0].id / "episode.json").stat().st_mtime_ns
    collect(routes, copy, CollectConfig(max_frames=160), workers=1, progress=False)
    assert (copy / routes[1].id / "episode.json").exists()
    assert (copy / routes[0].id / "episode.json").stat().st_mtime_ns == before  # the finished one is kept
    again = collect_route(routes[0], copy, CollectConfig(max_frames=160))
    assert again["frames"] == json.loads((root / routes[0].id / "episode.json").read_text())["frames"]


def test_a_broken_episode_record_is_named(tmp_path):
    from langauto.collect import write_index

    for content in ("[]", "{}", '{"route_id": 5, "frames": 1}'):
        (tmp_path / "r").mkdir(exist_ok=True)
        (tmp_path / "r" / "episode.json").write_text(content)
        with pytest.raises(ValueError, match=r"r/episode.json: expected"):
            write_index(tmp_path)


def test_a_collection_of_another_recorder_format_is_not_resumed(dataset, tmp_path):
    root, routes = dataset
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    ep = copy / routes[0].id / "episode.json"
    ep.write_text(json.dumps({**json.loads(ep.read_text()), "format": 1}))
    with pytest.raises(ValueError, match="another recorder format"):
        collect(routes, copy, CollectConfig(max_frames=160), workers=1, progress=False)
