"""The safety layer beside BEVDriver: its heads' shapes and loss, and the speed cap on hand-made
detection grids (ego frame, x forward, y left; the labels.py grid: row 0 farthest ahead)."""

import math

import numpy as np
import pytest
import torch

from bevdriver.config import LIGHT_CLASSES, TINY
from bevdriver.safety import AHEAD_M, SIDE_M, SafetyConfig, SafetyHeads, objects_of, safety_loss, speed_limit
from langauto.control import WaypointController

STRAIGHT = np.stack([np.arange(1, 6) * 2.0, np.zeros(5)], axis=1)  # 4 m/s straight on: (5, 2)
GREEN = np.eye(4)[LIGHT_CLASSES.index("green")]
RED = np.eye(4)[LIGHT_CLASSES.index("red")] * 0.9 + 0.025


def grid(*objects) -> np.ndarray:
    """A (20, 20, 7) grid holding objects given as (x, y, yaw, length, width, speed), ego frame."""
    g = np.zeros((20, 20, 7), np.float32)
    for x, y, yaw, length, width, speed in objects:
        row, col = int(math.floor(AHEAD_M - x)), int(math.floor(SIDE_M - y))
        g[row, col] = (1.0, x - (AHEAD_M - row - 0.5), y - (SIDE_M - col - 0.5), yaw, length, width, speed)
    return g


def test_the_heads_give_the_grid_the_light_and_the_junction_and_learn():
    heads = SafetyHeads(TINY.encoder)
    tokens = torch.randn(3, TINY.encoder.n_tokens, TINY.encoder.d_model)
    out = heads(tokens)
    assert out["detection"].shape == (3, 20, 20, 7) and out["light_logits"].shape == (3, 4)
    assert out["junction_logit"].shape == (3,) and 0 <= float(out["detection"][..., 0].detach().min())
    targets = {"detection": torch.zeros(3, 20, 20, 7), "light": torch.tensor([0, 2, 3]),
               "junction": torch.tensor([True, False, False])}
    loss, parts = safety_loss(out, targets)
    loss.backward()
    assert set(parts) == {"detection", "light", "junction"} and math.isfinite(float(loss))
    assert heads.meta[-1].weight.grad is not None


def test_objects_come_back_where_the_grid_puts_them():
    objs = objects_of(grid((10.3, -1.2, 0.1, 4.5, 1.8, 3.0)), 0.5)
    assert objs.shape == (1, 6) and np.allclose(objs[0], (10.3, -1.2, 0.1, 4.5, 1.8, 3.0), atol=1e-5)


def test_a_car_standing_ahead_in_the_corridor_caps_the_speed_to_stop_short_of_it():
    cfg = SafetyConfig()
    limit, why = speed_limit(grid((10.0, 0.0, 0.0, 4.5, 1.8, 0.0)), GREEN, 0.0, STRAIGHT, cfg)
    gap = 10.0 - 2.25 - cfg.front_m - cfg.stop_gap_m
    assert why == "object" and limit == pytest.approx(math.sqrt(2 * cfg.decel_mps2 * gap), rel=1e-3)
    touching, _ = speed_limit(grid((5.0, 0.3, 0.0, 4.5, 1.8, 0.0)), GREEN, 0.0, STRAIGHT, cfg)
    assert touching == 0.0


def test_cars_beside_behind_or_nowhere_near_leave_it_alone():
    for obj in ((10.0, 3.5, 0.0, 4.5, 1.8, 0.0),  # parked in the next lane
                (-1.5, 0.0, 0.0, 4.5, 1.8, 8.0),  # a faster follower in our lane
                (10.0, -8.0, math.pi / 2, 4.5, 1.8, 0.0)):  # standing in a side street
        assert speed_limit(grid(obj), GREEN, 0.0, STRAIGHT) == (math.inf, "")
    assert speed_limit(np.zeros((20, 20, 7), np.float32), GREEN, 0.0, STRAIGHT) == (math.inf, "")


def test_a_crosser_predicted_into_the_corridor_caps_it_and_one_leaving_does_not():
    coming = (6.0, -8.0, math.pi / 2, 4.5, 1.8, 8.0)  # from the right at 8 m/s: in our lane within a second
    leaving = (6.0, -8.0, -math.pi / 2, 4.5, 1.8, 8.0)
    limit, why = speed_limit(grid(coming), GREEN, 0.0, STRAIGHT)
    assert why == "object" and limit < 4.0
    assert speed_limit(grid(leaving), GREEN, 0.0, STRAIGHT) == (math.inf, "")


def test_a_turn_corridor_follows_the_waypoints():
    left = np.array([[2.0, 0.1], [3.8, 0.6], [5.2, 1.8], [6.0, 3.5], [6.3, 5.5]])  # a left turn
    in_turn = (6.5, 4.5, math.pi / 2, 4.5, 1.8, 0.0)
    ahead = (12.0, 0.0, 0.0, 4.5, 1.8, 0.0)  # straight on, where the car is not going
    assert speed_limit(grid(in_turn), GREEN, 0.0, left)[1] == "object"
    assert speed_limit(grid(ahead), GREEN, 0.0, left) == (math.inf, "")


def test_a_red_light_stops_it_outside_a_junction_only():
    assert speed_limit(np.zeros((20, 20, 7), np.float32), RED, 0.1, STRAIGHT) == (0.0, "light")
    assert speed_limit(np.zeros((20, 20, 7), np.float32), RED, 0.9, STRAIGHT) == (math.inf, "")
    off = SafetyConfig(lights=False)
    assert speed_limit(np.zeros((20, 20, 7), np.float32), RED, 0.1, STRAIGHT, off) == (math.inf, "")


def test_standing_waypoints_need_no_cap():
    still = np.zeros((5, 2))
    assert speed_limit(grid((6.0, 0.0, 0.0, 4.5, 1.8, 0.0)), GREEN, 0.0, still) == (math.inf, "")


def test_the_controller_takes_the_cap():
    ctl = WaypointController()
    free = ctl.step(STRAIGHT, 3.0)
    ctl.reset()
    capped = ctl.step(STRAIGHT, 3.0, speed_limit_mps=0.0)
    assert free.throttle > 0 and free.brake == 0.0 and capped.brake == 1.0 and capped.throttle == 0.0
    ctl.reset()
    assert ctl.step(STRAIGHT, 3.0, speed_limit_mps=math.inf).throttle == pytest.approx(free.throttle)
    with pytest.raises(ValueError, match="speed_limit_mps"):
        ctl.step(STRAIGHT, 3.0, speed_limit_mps=float("nan"))


def test_safety_config_refuses_unknown_keys_and_bad_values():
    assert SafetyConfig.from_dict({"horizon_s": [0.0, 1.0]}).horizon_s == (0.0, 1.0)
    assert SafetyConfig(horizon_s=[0, 2]).horizon_s == (0.0, 2.0)  # a list (JSON) becomes a tuple
    for bad in ({"occupied": 0.5}, {"light_p": 1.5}, {"decel_mps2": -1.0}, {"decel_mps2": 0.0}, {"objects": "yes"},
                {"horizon_s": []}, {"horizon_s": "1"}, {"horizon_s": ["a"]}, {"horizon_s": 1.0},
                {"margin_m": float("nan")}):
        with pytest.raises(ValueError):
            SafetyConfig.from_dict(bad)
