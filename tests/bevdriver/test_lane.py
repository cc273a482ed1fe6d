"""The LiDAR lane head on hand-made point clouds (ego frame: x forward, y left, z up, m)."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from bevdriver.lane import (LaneConfig, LaneEstimate, LaneNet, lane_hash, lane_raster, lane_shift, load_lane,
                            save_lane)
from bevdriver.train_lane import LaneTrainConfig, figures, lane_loss, moved_pose

CFG = LaneConfig()


def road(offset_m: float, heading_rad: float = 0.0, half_width_m: float = 3.5, lane_m: float = 3.5,
         rng=None) -> np.ndarray:
    """A straight two-lane road seen from a car ``offset_m`` left of its (right-hand) lane's centre and turned
    ``heading_rad`` left of it: asphalt (z 0, intensity 0.2), the centre line (intensity 0.9) and kerbs
    (z 0.15) at the road's edges. (P, 4)."""
    rng = rng or np.random.default_rng(0)
    u = rng.uniform(-6.0, 18.0, 6000)  # along the road
    v = rng.uniform(-half_width_m - 2.0, half_width_m + 2.0, 6000)  # across it, road frame (centre line at v = 0)
    z = np.where(np.abs(v) > half_width_m, 0.15, 0.0)
    i = np.where(np.abs(v) < 0.1, 0.9, 0.2)
    # the ego's lane centre is at v = -lane_m / 2; the ego sits offset_m left of it, turned heading_rad
    ex, ey = 0.0, -lane_m / 2 + offset_m
    dx, dy = u - ex, v - ey
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    x, y = c * dx + s * dy, -s * dx + c * dy
    return np.stack([x, y, z, i], 1).astype(np.float32)


def cell(x_m: float, y_m: float) -> tuple[int, int]:
    return int((CFG.ahead_m - x_m) / CFG.cell_m), int((CFG.side_m - y_m) / CFG.cell_m)


def test_the_raster_keeps_each_cells_highest_point_brightest_return_and_count():
    pts = np.array([[5.1, 2.1, 0.15, 0.3], [5.1, 2.1, -0.05, 0.9], [0.1, -3.0, 0.0, 0.2],
                    [30.0, 0.0, 1.0, 1.0], [5.0, -9.0, 0.0, 1.0]], np.float32)  # the last two outside
    r = lane_raster(pts, CFG)
    assert r.shape == (3, *CFG.shape) == (3, 80, 64)
    a, b = cell(5.1, 2.1), cell(0.1, -3.0)
    assert r[0][a] == pytest.approx(1.15) and r[1][a] == pytest.approx(0.9) and r[2][a] == pytest.approx(math.log(3))
    assert r[0][b] == pytest.approx(1.0) and r[2][b] == pytest.approx(math.log(2))
    assert (r[2] > 0).sum() == 2  # empty cells are 0 in every channel
    assert lane_raster(np.zeros((0, 4), np.float32), CFG).sum() == 0


def test_the_rule_moves_the_waypoints_back_onto_the_lane_outside_junctions_only():
    wp = np.array([[2.0, 0.0], [4.0, 0.0], [6.0, 0.1], [8.0, 0.3], [10.0, 0.6]])
    left = lane_shift(wp, LaneEstimate(0.5, 0.0, 0.0), CFG)
    assert np.allclose(left[:, 1] - wp[:, 1], -0.35) and np.allclose(left[:, 0], wp[:, 0])
    turned = lane_shift(wp, LaneEstimate(0.0, 0.05, 0.0), CFG)  # pointing left of the lane: waypoints go right
    assert np.allclose(turned[:, 1] - wp[:, 1], -0.7 * math.tan(0.05) * wp[:, 0])
    assert np.allclose(lane_shift(wp, LaneEstimate(0.5, 0.05, 1.0), CFG), wp)  # in a junction: the model's own
    far = lane_shift(wp, LaneEstimate(-3.0, 0.0, 0.0), CFG)
    assert np.allclose(far[:, 1] - wp[:, 1], CFG.max_shift_m)  # clipped
    assert wp[0, 1] == 0.0  # a new array
    tighter = lane_shift(wp, LaneEstimate(0.5, 0.05, 1.0), dataclasses.replace(CFG, turn_gain=0.3))
    assert np.allclose(tighter[:, 1], 1.3 * wp[:, 1])  # in a junction the turn is taken tighter, the lane left alone
    assert np.allclose(lane_shift(wp, LaneEstimate(0.0, 0.0, 0.0), dataclasses.replace(CFG, turn_gain=0.3)), wp)


def test_a_moved_pose_moves_the_scene_and_the_labels_alike():
    pts = road(0.0)
    base = torch.from_numpy(lane_raster(pts, CFG))[None]
    labels = torch.tensor([[0.0, 0.0, 0.0]])
    moved, moved_labels = moved_pose(base, labels, torch.tensor([0.75]), torch.tensor([0.0]), CFG)
    want = torch.from_numpy(lane_raster(road(0.75), CFG))[None]
    # the kerbs and the centre line fall in the same cells as a cloud seen from 0.75 m further left
    for ch in (0, 1):
        lines = lambda r: (r[0, ch] > (1.1 if ch == 0 else 0.5)).float().mean(0)  # (W,) share of rows
        assert torch.argmax(lines(moved)) == torch.argmax(lines(want))
    assert moved_labels.tolist() == [[0.75, 0.0, 0.0]] and labels.tolist() == [[0.0, 0.0, 0.0]]
    _, turned = moved_pose(base, labels, torch.tensor([0.0]), torch.tensor([0.1]), CFG)
    assert turned[0, 1] == pytest.approx(0.1)


def test_the_head_learns_the_offset_and_heading_of_synthetic_roads(tmp_path):
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    cfg = LaneTrainConfig()

    def frames(n):
        off, head = rng.uniform(-1.0, 1.0, n), rng.uniform(-0.1, 0.1, n)
        x = torch.from_numpy(np.stack([lane_raster(road(o, h, rng=rng), CFG) for o, h in zip(off, head)]))
        return x, torch.tensor(np.stack([off, head, np.zeros(n)], 1), dtype=torch.float32)

    (xt, yt), (xv, yv) = frames(96), frames(32)
    net = LaneNet(CFG)
    before = figures(net, xv, yv, cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    for _ in range(150):
        idx = torch.randint(0, 96, (32,))
        loss, _ = lane_loss(net(xt[idx]), yt[idx], cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = figures(net, xv, yv, cfg)
    guess = float((yv[:, 0] - yv[:, 0].mean()).abs().mean())  # a constant guess's offset error
    assert after["offset_mae_m"] < 0.5 * guess, (before, after, guess)
    assert after["heading_r2"] > 0.3, after
    # a lane folder round-trips: the same estimates, its hash moves with the weights, the raster is fixed
    folder = save_lane(net, tmp_path / "lane")
    back = load_lane(folder)
    pts = road(0.4, 0.02)
    assert back.estimate(pts) == net.eval().estimate(pts)
    assert load_lane(folder, {"offset_gain": 0.5}).cfg == dataclasses.replace(CFG, offset_gain=0.5)
    with pytest.raises(ValueError, match="raster"):
        load_lane(folder, {"cell_m": 0.5})
    with pytest.raises(ValueError, match="nosuch"):
        load_lane(folder, {"nosuch": 1})
    h = lane_hash(folder)
    with torch.no_grad():
        net.head[-1].bias.add_(1.0)
    assert lane_hash(save_lane(net, tmp_path / "other")) != h


def test_lane_configs_refuse_unknown_keys_and_bad_values(tmp_path):
    with pytest.raises(ValueError, match="nosuch"):
        LaneConfig.from_dict({"nosuch": 1})
    with pytest.raises(ValueError, match="cell_m"):
        LaneConfig(cell_m=0.0)
    with pytest.raises(ValueError, match="multiple of cell_m"):
        LaneConfig(ahead_m=16.1)
    with pytest.raises(ValueError, match="pose_p"):
        LaneTrainConfig(pose_p=1.5)
    with pytest.raises(ValueError, match="nosuch"):
        LaneTrainConfig.from_dict({"nosuch": 1})
    (tmp_path / "lane.json").write_text("{}")
    with pytest.raises(ValueError, match="not a lane folder"):
        load_lane(tmp_path)
    (tmp_path / "lane.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="lane.pt"):
        load_lane(tmp_path)
