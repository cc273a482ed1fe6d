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


@pytest.mark.slow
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
                "should_brake", "future_waypoints", "future_known", "light_state", "route_s_m", "route_offset_m",
                "route_heading_rad", "route_waypoints", "disturbed", "plan_waypoints"):
        assert key in meas
    assert len(meas["future_waypoints"]) == 50 and meas["future_known"] == 50
    assert len(meas["route_waypoints"]) == 50 and len(meas["plan_waypoints"]) == 50
    assert 0.0 <= meas["target_speed"] <= 6.5  # the expert's own target, at most its cruise speed
    episode = json.loads((root / routes[0].id / "episode.json").read_text())
    assert episode["format"] == 4 and episode["rig"] == "default"
    assert np.load(frame / "lidar.npy").dtype == np.float16
    assert not list((root / routes[0].id / "frames").glob("*.tmp"))


@pytest.mark.slow  # reads the module's collection (a real one, about 10 s)
def test_future_waypoints_are_where_the_ego_went(dataset):
    root, routes = dataset
    frames = root / routes[0].id / "frames"
    a = json.loads((frames / "000020" / "measurements.json").read_text())
    b = json.loads((frames / "000030" / "measurements.json").read_text())
    c, s = np.cos(a["theta"]), np.sin(a["theta"])
    dx, dy = b["x"] - a["x"], b["y"] - a["y"]
    assert a["future_waypoints"][9] == pytest.approx((c * dx + s * dy, -s * dx + c * dy), abs=1e-6)


@pytest.mark.slow  # reads the module's collection (a real one, about 10 s)
def test_route_waypoints_are_the_future_positions_moved_onto_the_centreline(dataset):
    root, routes = dataset
    frames = root / routes[0].id / "frames"
    ms = [json.loads((frames / f"{k:06d}" / "measurements.json").read_text()) for k in range(0, 150)]
    assert max(abs(m["route_offset_m"]) for m in ms) < 1.5  # the expert keeps to its lane's centre
    for a in range(0, 100, 7):
        m = ms[a]
        c, s = np.cos(m["theta"]), np.sin(m["theta"])
        for k in (4, 9, 29):
            b = ms[a + k + 1]  # where the ego is k + 1 frames later, and its own distance from the centreline
            x, y = m["route_waypoints"][k]
            wx, wy = m["x"] + c * x - s * y, m["y"] + s * x + c * y  # the route waypoint in the world frame
            assert np.hypot(wx - b["x"], wy - b["y"]) == pytest.approx(abs(b["route_offset_m"]), abs=1e-3)
        assert ms[a + 1]["route_s_m"] >= m["route_s_m"] - 1e-6  # progress along the route, never back


@pytest.mark.slow
def test_disturbances_are_flagged_and_their_size_drawn_when_asked(dataset, tmp_path):
    root, routes = dataset

    def sizes(folder):
        ms = [json.loads(p.read_text()) for p in sorted((folder / routes[0].id / "frames").glob("*/measurements.json"))]
        push = [round(m["applied_steer"] - m["steer"], 9) for m in ms]
        assert all((p != 0) == m["disturbed"] for p, m in zip(push, ms))  # flagged exactly where applied
        return {abs(p) for p in push if p}

    assert sizes(root) == {0.12}  # the default: one size
    collect(routes[:1], tmp_path, CollectConfig(max_frames=160, disturb_every_s=2.0, disturb_s=0.5, disturb_steer=0.3,
                                                disturb_min_fraction=0.3), workers=1, progress=False)
    drawn = sizes(tmp_path)
    assert len(drawn) >= 3 and all(0.09 - 1e-9 <= d <= 0.3 + 1e-9 for d in drawn)
    assert json.loads((tmp_path / routes[0].id / "episode.json").read_text())["disturbances"]["disturb_steer"] == 0.3
    with pytest.raises(ValueError, match="collected with other disturbances"):  # a resume does not mix two settings
        collect(routes, tmp_path, CollectConfig(max_frames=160), workers=1, progress=False)


def test_on_route_projects_with_the_side_and_keeps_to_its_stretch():
    from langauto.collect import on_route, route_positions

    # a hairpin: 0..20 m east along y = 0, then back west along y = 4 (s 20 .. 44 by the 4 m turn)
    east = [(float(x), 0.0) for x in range(21)]
    west = [(float(x), 4.0) for x in range(20, -1, -1)]
    xy = np.array(east + west)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    m = {"x": 5.0, "y": 0.5, "theta": 0.0}
    assert on_route(m, xy, s, 4.0) == pytest.approx(5.0) and m["route_offset_m"] == pytest.approx(0.5)  # left: +
    m = {"x": 5.0, "y": 2.4, "theta": 0.0}  # nearer the return leg, but the search stays by last_s_m
    assert on_route(m, xy, s, 5.0) == pytest.approx(5.0) and m["route_offset_m"] == pytest.approx(2.4)
    assert m["route_heading_rad"] == pytest.approx(0.0)
    m = {"x": 5.0, "y": 3.5, "theta": -np.pi + 0.1}  # on the return leg (west), 0.5 m to its left, turned left
    assert on_route(m, xy, s, 38.0) == pytest.approx(39.0) and m["route_offset_m"] == pytest.approx(0.5)
    assert m["route_heading_rad"] == pytest.approx(0.1)
    m = {"x": 3.0, "y": -0.3, "theta": 0.0}
    on_route(m, xy, s, 3.0)
    later = [{"route_s_m": 3.0 + 0.5 * (k + 1)} for k in range(10)]  # 0.5 m per frame, then the episode ends
    wp = route_positions(m, later, xy, s)
    assert len(wp) == 50 and wp[0] == pytest.approx((0.5, 0.3)) and wp[49] == pytest.approx((5.0, 0.3))


@pytest.mark.slow  # reads the module's collection (a real one, about 10 s)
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


@pytest.mark.slow  # reads the module's collection (a real one, about 10 s)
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


@pytest.mark.slow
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


@pytest.mark.slow  # reads the module's collection (a real one, about 10 s)
def test_a_collection_of_another_recorder_format_is_not_resumed(dataset, tmp_path):
    root, routes = dataset
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    ep = copy / routes[0].id / "episode.json"
    ep.write_text(json.dumps({**json.loads(ep.read_text()), "format": 1}))
    with pytest.raises(ValueError, match="another recorder format"):
        collect(routes, copy, CollectConfig(max_frames=160), workers=1, progress=False)


@pytest.mark.slow
def test_plan_waypoints_reach_about_as_far_as_the_expert_then_drove(dataset):
    """On frames where the expert drove on undisturbed, its plan's position 2.5 s ahead (the last waypoint the
    model learns) and where it really was 2.5 s later agree to about a metre: the plan is its intention,
    and it carried it out (the plan knows the path's limits, not the yields and leaders still to come)."""
    root, routes = dataset
    gaps = []
    for ep in sorted(p for p in root.iterdir() if p.is_dir()):
        for frame in sorted((ep / "frames").iterdir())[:-60]:
            meas = json.loads((frame / "measurements.json").read_text())
            if meas["disturbed"] or meas["speed"] < 2.0:
                continue
            plan, went = np.array(meas["plan_waypoints"][24]), np.array(meas["future_waypoints"][24])
            gaps.append(float(np.hypot(*(plan - went))))
    assert len(gaps) > 100 and np.median(gaps) < 1.0


@pytest.mark.slow
def test_a_student_drives_the_expert_labels_every_frame_and_takes_over_off_the_route(tmp_path):
    from langauto.collect import CollectConfig, collect
    from langauto.routes import default_route_file, load_routes

    route = next(r for r in load_routes(default_route_file("tiny")) if r.town == "Town02")
    cfg = CollectConfig(max_frames=250, student="tests.langauto.agents_for_tests:DriftingAgent")
    (ep,) = collect([route], tmp_path, cfg, workers=1, progress=False)
    frames = sorted((tmp_path / route.id / "frames").iterdir())
    meas = [json.loads((f / "measurements.json").read_text()) for f in frames]
    drivers = [m["driver"] for m in meas]
    assert drivers[0] == "student" and "expert" in drivers  # the drift is caught: the expert takes over
    assert ep["student_frames"] == drivers.count("student") and ep["distillation"]["beta"] == 0.0
    student = [m for m in meas if m["driver"] == "student"]
    # the student's own answer is what was applied; the label is the expert's, which never asks for its drift
    assert all(m["applied_steer"] == 0.3 for m in student) and all(m["steer"] != 0.3 for m in student)
    rescued = [m for m in meas if m["driver"] == "expert"]
    assert all(m["applied_steer"] == m["steer"] for m in rescued)
    assert max(abs(m["route_offset_m"]) for m in meas) < 8.0  # never far off: the expert brings it back
    with pytest.raises(ValueError, match="another student"):
        collect([route], tmp_path, CollectConfig(max_frames=250), workers=1, progress=False)


@pytest.mark.slow
def test_a_collection_records_the_routes_scenario_events(tmp_path):
    from langauto.routes import default_route_file, load_routes

    route = next(r for r in load_routes(default_route_file("tiny")) if any(e.kind == "blocked_lane" for e in r.events))
    collect_route(route, tmp_path, CollectConfig(max_frames=20))
    frames = sorted((tmp_path / route.id / "frames").iterdir())
    events = [json.loads((f / "measurements.json").read_text())["events"] for f in frames]
    assert events[0] == ["blocked_lane"] and not any(events[1:])  # the broken-down car stands from the start
