"""The renderer on a small real scene: a straight two-way road built with netconvert."""

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sumo_scenarios.sensors import semantic as S
from sumo_scenarios.sensors.labels import detection_grid
from sumo_scenarios.sensors.raycast import require_embree
from sumo_scenarios.sensors.render import Sensors
from sumo_scenarios.sensors.rig import CameraConfig, LidarConfig, RigConfig, lmdrive
from sumo_scenarios.sensors.scene import load_scene
from sumo_scenarios.state import Actor, EgoState, WorldState
from sumo_scenarios.weather import HELD_OUT, WEATHERS, look, split_weathers
from towns.compile import compile_spec
from towns.spec import NetSpec

pytestmark = [pytest.mark.render, pytest.mark.sumo]


@pytest.fixture(scope="module")
def road():
    """A 400 m two-lane road along +x with sidewalks, between x=0 and x=400."""
    s = NetSpec("TestRoad")
    s.node("a", 0.0, 0.0)
    s.node("b", 400.0, 0.0)
    s.road("a", "b", lanes=1, sidewalk_m=2.0)
    return compile_spec(s)


def state(x=100.0, y=-1.6, yaw=0.0, actors=(), step=0):
    ego = EgoState(x, y, yaw, 0.0, 0.0, 0.0, 4.9, 2.1, "a_b", 1, x, True)
    return WorldState(step, step / 10, ego, tuple(actors), (), (), (), (), ("a_b",))


def car_ahead(dist_m: float, ego_x=100.0, y=-1.6) -> Actor:
    return Actor("car", "vehicle", ego_x + dist_m, y, 0.0, 3.0, 4.6, 1.9)


def test_embree_is_required_and_present():
    rtcore_scene, mesh_construction = require_embree()
    assert hasattr(rtcore_scene, "EmbreeScene") and hasattr(mesh_construction, "TriangleMesh")


def test_front_camera_sees_road_below_and_sky_above(road):
    frame = Sensors(road, RigConfig()).render(state())
    sem = frame.cameras["front"].semantic
    h = sem.shape[0]
    w = sem.shape[1]
    lower, upper = sem[int(h * 0.6):, w // 3: 2 * w // 3], sem[: int(h * 0.3)]
    assert np.mean(np.isin(lower, (S.ROAD, S.ROAD_LINE))) > 0.8  # straight ahead, below the horizon: road
    assert np.isin(sem[int(h * 0.6):], (S.SIDEWALK,)).any()  # kerbs on both sides
    assert np.mean(upper == S.SKY) > 0.9
    depth = frame.cameras["front"].depth_m
    assert depth[-1].mean() < depth[h // 2 + 2].mean()  # the road recedes toward the horizon
    assert frame.cameras["front"].rgb.shape == (120, 160, 3)


def test_box_ten_metres_ahead_in_lidar_and_detection_grid(road):
    car = car_ahead(10.0)
    frame = Sensors(road, RigConfig()).render(state(actors=[car]))
    pts = frame.lidar[frame.lidar_semantic == S.VEHICLE]
    assert len(pts) > 20
    assert np.all(np.abs(pts[:, 0] - 10.0) <= car.length_m / 2 + 0.05)
    assert np.all(np.abs(pts[:, 1]) <= car.width_m / 2 + 0.05)
    grid = frame.labels.detection
    assert grid[8, 10, 0] == 1.0 and grid[..., 0].sum() == 1.0  # x 10 m ahead -> row 8; y 0 -> column 10
    assert grid[8, 10, 4] == pytest.approx(4.6) and grid[8, 10, 6] == pytest.approx(3.0)
    assert grid[8, 10, 1] == pytest.approx(0.5)  # 10 m ahead is 0.5 m beyond the cell centre (9.5 m)


def test_semantics_agree_between_camera_and_lidar(road):
    """Project every LiDAR point into the front camera: the pixel there has the point's class."""
    cam_cfg = CameraConfig("front", 1.3, 0.0, 2.3, 0.0, 320, 240)
    rig = RigConfig(cameras=(cam_cfg,), lidar=LidarConfig(channels=64, azimuth_steps=720))
    frame = Sensors(road, rig).render(state(actors=[car_ahead(12.0), car_ahead(25.0, y=1.6)]))
    cam = frame.cameras["front"]
    p = frame.lidar[:, :3] - (cam_cfg.x_m, cam_cfg.y_m, cam_cfg.z_m)  # camera-centred, x forward
    f = cam_cfg.focal_px
    ahead = p[:, 0] > 2.0
    u = (cam_cfg.width / 2 - f * p[ahead, 1] / p[ahead, 0]).astype(int)
    v = (cam_cfg.height / 2 - f * p[ahead, 2] / p[ahead, 0]).astype(int)
    inside = (u >= 0) & (u < cam_cfg.width) & (v >= 0) & (v < cam_cfg.height)
    lidar_cls = frame.lidar_semantic[ahead][inside]
    pixel_cls = cam.semantic[v[inside], u[inside]]
    assert inside.sum() > 1000
    assert np.mean(lidar_cls == pixel_cls) > 0.9
    on_cars = lidar_cls == S.VEHICLE
    assert on_cars.sum() > 20 and np.mean(pixel_cls[on_cars] == S.VEHICLE) > 0.9


def test_same_seed_renders_byte_identical_frames(road):
    st = state(actors=[car_ahead(15.0)], step=7)
    a = Sensors(road, RigConfig(), "HardRainNoon", seed=3).render(st)
    b = Sensors(road, RigConfig(), "HardRainNoon", seed=3).render(st)
    for name in a.cameras:
        assert a.cameras[name].rgb.tobytes() == b.cameras[name].rgb.tobytes()
        assert a.cameras[name].depth_m.tobytes() == b.cameras[name].depth_m.tobytes()
    assert a.lidar.tobytes() == b.lidar.tobytes()
    c = Sensors(road, RigConfig(), "HardRainNoon", seed=4).render(st)
    assert c.lidar.tobytes() != a.lidar.tobytes()  # rain noise follows the seed


@pytest.mark.parametrize("weather", ["HardRainNoon", "ClearNight"])
def test_a_frame_without_labels_has_the_same_rgb_and_lidar(road, weather):
    """What a sensors agent reads, rendered alone (no birdview rays, depth or semantic images, labels), is the
    same bytes as in the full frame: rain streaks and LiDAR noise draw from the same stream in the same order."""
    st = state(actors=[car_ahead(12.0), Actor("p", "pedestrian", 108.0, 2.5, 1.5, 1.2, 0.5, 0.5)], step=5)
    sensors = Sensors(road, RigConfig(), weather, seed=2)
    full, bare = sensors.render(st), sensors.render(st, labels=False)
    assert full.labels is not None and bare.labels is None
    for name, cam in full.cameras.items():
        assert bare.cameras[name].rgb.tobytes() == cam.rgb.tobytes()
        assert bare.cameras[name].depth_m is None and bare.cameras[name].semantic is None
    assert bare.lidar.tobytes() == full.lidar.tobytes() and len(bare.lidar) > 100
    assert bare.lidar_semantic.tobytes() == full.lidar_semantic.tobytes()


def test_weather_changes_cameras_and_lidar(road):
    st = state(actors=[car_ahead(15.0)])
    noon = Sensors(road, RigConfig(), "ClearNoon").render(st)
    night = Sensors(road, RigConfig(), "ClearNight").render(st)
    rain = Sensors(road, RigConfig(), "HardRainNoon").render(st)
    assert night.cameras["rear"].rgb.mean() < 0.5 * noon.cameras["rear"].rgb.mean()
    assert len(rain.lidar) < 0.9 * len(noon.lidar)
    assert not np.array_equal(rain.cameras["front"].rgb, noon.cameras["front"].rgb)
    # the semantic and depth labels do not depend on the weather
    assert np.array_equal(rain.cameras["front"].semantic, noon.cameras["front"].semantic)


def test_held_out_weathers_only_in_validation():
    assert set(split_weathers("train")) == set(WEATHERS) - HELD_OUT and len(split_weathers("train")) == 18
    assert set(split_weathers("val")) == set(WEATHERS)
    assert HELD_OUT == {"SoftRainNoon", "SoftRainSunset", "HardRainNight"}
    assert look("HardRainNight").held_out and look("HardRainNight").night and look("HardRainNight").rain == 1.0
    with pytest.raises(ValueError):
        split_weathers("test")


def test_lmdrive_rig_shapes(road):
    rig = lmdrive(64)
    frame = Sensors(road, rig).render(state())
    assert all(c.rgb.shape == (64, 64, 3) for c in frame.cameras.values())
    assert len(rig.lidar.ray_dirs()) == 64 * 900
    assert frame.lidar.shape[1] == 4 and frame.lidar.dtype == np.float32
    assert np.all(np.linalg.norm(frame.lidar[:, :3] - (1.3, 0, 2.5), axis=1) <= 85.0 + 1e-3)


def test_tiny_rig_renders_at_the_tiny_models_input_size(road):
    from bevdriver.config import TINY
    from langauto.cli import RIGS
    from sumo_scenarios.sensors.rig import PRESETS

    assert set(RIGS) == set(PRESETS)  # the CLI's --rig choices are the presets
    tiny, default = PRESETS["tiny"], PRESETS["default"]
    frame = Sensors(road, tiny).render(state())
    assert all(c.rgb.shape == (*TINY.encoder.image_hw, 3) for c in frame.cameras.values())
    assert [c.name for c in tiny.cameras] == [c.name for c in default.cameras] and tiny.lidar == default.lidar


def test_scene_is_cached_and_labelled(road):
    a, b = load_scene(road), load_scene(road)
    assert np.array_equal(a.tris, b.tris) and np.array_equal(a.sem, b.sem)
    classes = set(np.unique(a.sem).tolist())
    assert {S.ROAD, S.ROAD_LINE, S.SIDEWALK, S.TERRAIN} <= classes


def test_detection_grid_cells_and_bounds():
    ego = state().ego
    behind = Actor("b", "vehicle", ego.x_m - 1.5, ego.y_m + 9.5, math.pi / 2, 1.0, 4.0, 2.0)
    far = Actor("f", "vehicle", ego.x_m + 30.0, ego.y_m, 0.0, 1.0, 4.0, 2.0)
    grid = detection_grid(ego, [behind, far])
    assert grid[..., 0].sum() == 1.0 and grid[19, 0, 0] == 1.0
    assert grid[19, 0, 3] == pytest.approx(math.pi / 2)


def rerun_exe() -> str:
    """The rerun CLI that the rerun-sdk wheel puts next to this interpreter."""
    return shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def test_recording_opens_with_rerun(road, tmp_path):
    from sumo_scenarios.sensors.record import Recorder

    sensors = Sensors(road, RigConfig())
    path = tmp_path / "run.rrd"
    with Recorder(path) as rec:
        for k in range(3):
            st = state(x=100.0 + k, actors=[car_ahead(12.0)], step=k)
            rec.log(st, sensors.render(st))
    assert path.stat().st_size > 10_000
    exe = rerun_exe()
    out = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    stats = subprocess.run([exe, "rrd", "stats", str(path)], capture_output=True, text=True)
    assert stats.returncode == 0


def test_scene_exports_through_trimesh(road, tmp_path):
    import trimesh

    from langauto.cli import main as cli

    out = tmp_path / "road.ply"
    assert cli(["towns", "scene", str(road.net), "--out", str(out)]) == 0
    mesh = trimesh.load(out, process=False)
    assert len(mesh.faces) == len(load_scene(road).tris)
