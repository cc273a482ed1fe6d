"""ClipDataset and FrameDataset over frames written by the recorder's own writing function.

A hand-made episode: the ego drives a left circle (radius 20 m, 5 m/s) for 80 frames; each frame
is a SensorFrame of synthetic images and points written by ``collect.write_frame_record`` with
future positions from ``collect.future_positions``, as the recorder does.
"""

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bevdriver.data import ClipDataset, FrameDataset, frame_inputs, road_grid  # noqa: E402
from langauto import dataset as D  # noqa: E402
from langauto.collect import future_positions, write_frame_record  # noqa: E402
from sumo_scenarios.sensors.labels import Labels  # noqa: E402
from sumo_scenarios.sensors.render import CameraImage, SensorFrame  # noqa: E402

N, R, V, H, W = 80, 20.0, 5.0, 24, 32
LIGHTS = ("none", "red", "off", "green")


def _pose(k):  # frame k on the circle, world frame, ccw
    phi = V * 0.1 * k / R
    return R * math.sin(phi), R * (1 - math.cos(phi)), phi


def _sensor_frame(k):
    rng = np.random.default_rng(k)
    cams = {c: CameraImage(rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                           rng.uniform(1, 90, (H, W)).astype(np.float32), rng.integers(0, 23, (H, W), dtype=np.uint8))
            for c in D.CAMERAS}
    lidar = np.column_stack([rng.uniform(-60, 60, (300 + k, 3)), rng.uniform(0, 1, 300 + k)]).astype(np.float32)
    labels = Labels(rng.normal(size=(20, 20, 7)).astype(np.float32), LIGHTS[k % 4], k % 3 == 0, k % 5 == 0,
                    rng.integers(0, 23, (40, 40), dtype=np.uint8))
    return SensorFrame(k, "ClearNoon", cams, lidar, rng.integers(0, 23, len(lidar), dtype=np.uint8), labels)


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    ep = root / "route_a"
    frames = [_sensor_frame(k) for k in range(N)]
    meas = []
    for k, fr in enumerate(frames):
        x, y, theta = _pose(k)
        meas.append({"x": x, "y": y, "theta": theta, "speed": V, "light_state": fr.labels.light_state,
                     "affected_light_state": fr.labels.light_state, "is_stop_sign_present": fr.labels.stop_sign,
                     "is_junction": fr.labels.junction, "should_brake": k % 3 == 0})
    for k, fr in enumerate(frames):  # as _flush does
        meas[k]["future_waypoints"], meas[k]["future_known"] = future_positions(meas[k], meas[k + 1:])
        write_frame_record(D.frame_dir(ep, k), fr, meas[k], {"vehicles": [], "walkers": [], "lights": []})
    clips = [{"start": 0, "end": 24, "text": "turn left", "id": 0, "family": "Turn-01", "misleading": False,
              "completed": True},
             {"start": 25, "end": 79, "text": "follow the road", "id": 38, "family": "Follow-02", "misleading": False,
              "completed": False},
             {"start": 30, "end": 61, "text": "change to the right lane", "id": 35, "family": "Follow-01",
              "misleading": True, "completed": True}]
    (ep / "clips.json").write_text(json.dumps({"clips": clips, "notices": [], "frames": N}))
    (root / "index.json").write_text(json.dumps([{"route_id": "route_a", "frames": N}]))
    return root, frames


def test_a_recorded_frame_reads_back_as_the_same_live_frame(episode):
    root, frames = episode
    item = ClipDataset(root, history=40, lidar_points=256)[0]
    for j in (0, 7, 24):
        fr = frames[j]
        live = frame_inputs(D.live_frame({c: fr.cameras[c].rgb for c in D.CAMERAS}, fr.lidar), 256)
        assert torch.equal(item["rgb"][j], live["rgb"]) and torch.equal(item["lidar"][j], live["lidar"])
        assert torch.equal(item["lidar_valid"][j], live["lidar_valid"])


def test_clip_items_have_fixed_shapes_padding_and_per_frame_completion(episode):
    root, _ = episode
    ds = ClipDataset(root, history=40, lidar_points=256)
    assert len(ds) == 3
    first = ds[0]  # frames 0..24, completed, padded to 40
    assert first["rgb"].shape == (40, 4, 3, H, W) and first["rgb"].dtype == torch.uint8
    assert first["lidar"].shape == (40, 256, 4) and first["lidar_valid"].shape == (40, 256)
    assert first["waypoints"].shape == (40, 5, 2) and first["waypoint_valid"].shape == (40, 5)
    assert first["valid"].tolist() == [True] * 25 + [False] * 15
    assert first["completed"].tolist() == [0] * 24 + [1] + [0] * 15 and first["completed"].dtype == torch.long
    assert first["brake"].tolist() == [int(k % 3 == 0) for k in range(25)] + [0] * 15  # the expert's, per frame
    assert first["frame"].tolist() == list(range(25)) + [-1] * 15
    assert not first["rgb"][25:].any() and not first["waypoints"][25:].any() and not first["speed"][25:].any()
    second = ds[1]  # frames 25..79, cut by the episode's end: the last 40 frames, none completed
    assert second["frame"].tolist() == list(range(40, 80)) and second["valid"].all()
    assert not second["completed"].any() and second["instruction"] == "follow the road"
    assert ds[2]["misleading"] and ds[2]["completed"].tolist()[31] == 1
    assert len(ClipDataset(root, include_misleading=False)) == 2
    unpadded = ClipDataset(root, history=40, lidar_points=256, pad=False)[0]
    assert unpadded["rgb"].shape[0] == 25 and unpadded["completed"].tolist() == [0] * 24 + [1]
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    assert batch["waypoints"].shape == (2, 40, 5, 2) and batch["instruction"] == ["turn left", "follow the road"]


def test_every_frame_has_its_own_waypoints_in_its_own_ego_frame(episode):
    root, _ = episode
    item = ClipDataset(root, history=40, lidar_points=256)[1]  # frames 40..79: the episode's end
    for j, step in enumerate(item["frame"].tolist()):
        x0, y0, th = _pose(step)
        for i, k in enumerate(D.WAYPOINT_STEPS):
            x, y, _ = _pose(min(step + k, N - 1))  # the recorder repeats the last position
            c, s = math.cos(th), math.sin(th)
            want = (c * (x - x0) + s * (y - y0), -s * (x - x0) + c * (y - y0))
            assert item["waypoints"][j, i].tolist() == pytest.approx(want, abs=1e-4)
            assert item["waypoint_valid"][j, i] == (step + k <= N - 1)
    wp = item["waypoints"][0]  # driving a left circle: ahead and drifting left, 2.5 m apart
    assert (wp[:, 1] > 0).all() and torch.linalg.norm(wp[1] - wp[0]) == pytest.approx(2.5, abs=0.01)


def test_frame_dataset_gives_the_encoder_labels(episode):
    root, frames = episode
    ds = FrameDataset(root, lidar_points=128)
    assert len(ds) == N and ds.index[:2] == [(0, 0), (0, 1)]
    for k in (0, 1, 2, 3, 41):
        item, fr = ds[k], frames[k]
        assert item["detection"].shape == (20, 20, 7) and item["detection"].dtype == torch.float32
        det = fr.labels.detection.astype(np.float16).astype(np.float32)  # stored float16
        assert torch.equal(item["detection"], torch.from_numpy(det))
        assert item["light_state"].item() == D.light_class(fr.labels.light_state)
        assert item["stop_sign"].item() == fr.labels.stop_sign and item["junction"].item() == fr.labels.junction
        assert torch.equal(item["semantic"], torch.from_numpy(fr.cameras["front"].semantic))
        assert torch.equal(item["road"], road_grid(fr.labels.bev))  # (20, 20) from the recorded birdview
        assert (item["episode"].item(), item["frame"].item()) == (0, k)
        live = frame_inputs(D.live_frame({c: fr.cameras[c].rgb for c in D.CAMERAS}, fr.lidar), 128)
        assert torch.equal(item["rgb"], live["rgb"]) and torch.equal(item["lidar"], live["lidar"])
    assert [ds[k]["light_state"].item() for k in range(4)] == [3, 0, 3, 2]  # none, red, off -> none, green
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["semantic"].shape == (4, H, W) and batch["frame"].tolist() == [0, 1, 2, 3]


def test_the_agent_on_live_frames_answers_what_the_model_answers_on_the_recorded_clip(episode):
    """The committed checkpoint, driven through its agent on the live frames (as in a closed-loop run) and
    stepped on the same frames read back from disk by the training dataset: the same waypoints, step for step
    (to float rounding: the two paths hand the network the same pixels in another memory layout)."""
    from bevdriver.agent import BEVDriverAgent
    from langauto.agents.base import Observation, RouteInfo

    root, frames = episode
    agent = BEVDriverAgent()
    agent.reset(RouteInfo("", "", "t"))
    live = []
    for k in range(25):  # the first clip: "turn left"
        fr = frames[k]
        agent.act(Observation(k, k / 10, V, "turn left", cameras={c: fr.cameras[c].rgb for c in D.CAMERAS},
                              lidar=fr.lidar))
        live.append(agent.last_waypoints.copy())
    item = ClipDataset(root, history=40, lidar_points=agent.lidar_points)[0]
    model = agent.model
    model.new_episode()
    for k in range(25):
        out = model.step(item["rgb"][k].permute(0, 2, 3, 1), item["lidar"][k], float(item["speed"][k]),
                         item["instruction"])
        np.testing.assert_allclose(out.waypoints, live[k], atol=1e-5, err_msg=str(k))  # to float rounding
    assert item["instruction"] == "turn left" and np.abs(np.diff(np.stack(live), axis=0)).max() > 0.0  # it answers frames


def test_the_completion_flag_drops_the_history_when_asked(episode):
    """done_reset: where P(done) passes 0.5 the agent starts a fresh history (LMDrive's use of the flag);
    without it the history grows to its window."""
    from bevdriver.agent import BEVDriverAgent
    from langauto.agents.base import Observation, RouteInfo

    _root, frames = episode
    for reset in (False, True):
        agent = BEVDriverAgent(done_reset=reset)
        last = [m for m in agent.model.completion_head.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():  # the flag made to fire on every frame
            last.weight.zero_()
            last.bias.copy_(torch.tensor([-10.0, 10.0]))
        agent.reset(RouteInfo("", "", "t"))
        for k in range(5):
            fr = frames[k]
            agent.act(Observation(k, k / 10, V, "turn left", cameras={c: fr.cameras[c].rgb for c in D.CAMERAS},
                                  lidar=fr.lidar))
            assert agent.last_p_done > 0.5
        assert len(agent.model._frames) == (0 if reset else 5) and agent.resets == (5 if reset else 0)
    with pytest.raises(ValueError, match="done_reset"):
        BEVDriverAgent(done_reset="yes")


def test_the_pid_option_overrides_the_checkpoints_controller_settings():
    """pid: PIDConfig fields over the checkpoint's own (its 4 m/s cap kept where not named)."""
    from bevdriver.agent import BEVDriverAgent

    plain = BEVDriverAgent()
    agent = BEVDriverAgent(pid={"turn_mode": "pursuit", "pursuit_min_m": 3.0})
    assert plain.controller.cfg.turn_mode == "pid" and plain.controller.cfg.max_speed_mps == 4.0
    cfg = agent.controller.cfg
    assert (cfg.turn_mode, cfg.pursuit_min_m, cfg.max_speed_mps) == ("pursuit", 3.0, 4.0)
    with pytest.raises(ValueError, match="pid"):
        BEVDriverAgent(pid="pursuit")
    with pytest.raises(ValueError, match="turn_mod"):
        BEVDriverAgent(pid={"turn_mod": "pursuit"})  # a typo is an unknown key
