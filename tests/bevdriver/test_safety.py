"""The safety layer beside BEVDriver: its heads' shapes and loss, and the speed cap on hand-made
detection grids (ego frame, x forward, y left; the labels.py grid: row 0 farthest ahead)."""

import math

import numpy as np
import pytest
import torch

from bevdriver.config import LIGHT_CLASSES, ROAD_CLASSES, TINY
from bevdriver.safety import AHEAD_M, SIDE_M, SafetyConfig, SafetyHeads, objects_of, p_offroad, safety_loss, speed_limit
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
    assert out["road_logits"].shape == (3, len(ROAD_CLASSES), 20, 20)
    off = p_offroad(out["road_logits"]).detach()  # (3, 20, 20)
    assert off.shape == (3, 20, 20) and float(off.min()) >= 0 and float(off.max()) <= 1
    road = torch.full((3, 20, 20), ROAD_CLASSES.index("road"))
    road[:, :, :5] = ROAD_CLASSES.index("sidewalk")
    targets = {"detection": torch.zeros(3, 20, 20, 7), "light": torch.tensor([0, 2, 3]),
               "junction": torch.tensor([True, False, False]), "road": road}
    loss, parts = safety_loss(out, targets)
    loss.backward()
    assert set(parts) == {"detection", "light", "junction", "road"} and math.isfinite(float(loss.detach()))
    assert heads.meta[-1].weight.grad is not None and heads.road[-1].weight.grad is not None
    opt = torch.optim.Adam(heads.road.parameters(), lr=1e-2)
    for _ in range(60):  # the road head alone learns the layout: sidewalk on the left, road elsewhere
        total, parts = safety_loss(heads(tokens), targets)
        opt.zero_grad()
        total.backward()
        opt.step()
    loss = parts["road"]
    off = p_offroad(heads(tokens)["road_logits"]).detach()
    assert bool((off[:, :, :5] > 0.5).all()) and bool((off[:, :, 5:] < 0.5).all()) and loss < 0.5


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


def offroad(x_min_m: float = -99.0, x_max_m: float = 99.0, y_min_m: float = -99.0, y_max_m: float = 99.0
            ) -> np.ndarray:
    """(20, 20) P(off the road): 1 in the cells whose centres lie in the box given (ego frame), else 0."""
    rows, cols = np.mgrid[0:20, 0:20]
    x, y = AHEAD_M - rows - 0.5, SIDE_M - cols - 0.5  # cell centres
    return ((x >= x_min_m) & (x <= x_max_m) & (y >= y_min_m) & (y <= y_max_m)).astype(np.float32)


def test_waypoints_leading_off_the_road_cap_the_speed_to_stop_short_of_it():
    cfg, empty = SafetyConfig(), np.zeros((20, 20, 7), np.float32)
    limit, why = speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, offroad(x_min_m=8.0))  # a kerb across, 8 m ahead
    # the first swept point past x = 8 m is within one 0.5 m step of it: stopped a step before that
    low, high = (math.sqrt(2 * cfg.decel_mps2 * (s - 0.5 - cfg.front_m - cfg.road_gap_m)) for s in (8.0, 8.5))
    assert why == "road" and low <= limit <= high
    crawl, _ = speed_limit(empty, GREEN, 0.0, STRAIGHT, SafetyConfig(offroad_speed_mps=9.0), offroad(x_min_m=8.0))
    assert crawl == 9.0  # drive on at the crawl speed where it is higher
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, offroad(x_min_m=2.0))[0] == 0.0  # at the bumper: stop
    for fine in (offroad(y_min_m=2.0), offroad(y_max_m=-2.0),  # kerbs beside the lane
                 offroad(y_min_m=1.5),  # a cell over the car's left edge: by its majority, its kerb may be 0.5 m on
                 offroad(x_max_m=-0.5),  # behind the car
                 np.zeros((20, 20), np.float32)):
        assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, fine) == (math.inf, "")
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, offroad(y_min_m=0.5))[1] == "road"  # the car's left half
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, offroad(0.0, 99.0, 0.5, 0.5))[1] == "road"  # 1 m strip
    # past the last waypoint (x = 10 m) the front bumper reaches 12.45 m: a kerb at 12 m counts, one at 13 m not
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, offroad(x_min_m=12.0))[1] == "road"
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg, offroad(x_min_m=13.0)) == (math.inf, "")
    # repeated and tiny last waypoints do not turn the run-on sideways into a side walk
    stopping = np.array([[2.0, 0.0], [4.0, 0.0], [5.0, 0.0], [5.0, 0.0], [5.0, 0.002]])
    assert speed_limit(empty, GREEN, 0.0, stopping, cfg, offroad(y_min_m=2.0)) == (math.inf, "")
    kerb = offroad(x_min_m=8.0)
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, SafetyConfig(road=False), kerb) == (math.inf, "")
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, cfg) == (math.inf, "")  # no road layout given
    assert speed_limit(empty, GREEN, 0.0, np.zeros((5, 2)), cfg, kerb) == (math.inf, "")  # standing


def test_a_turn_that_follows_the_road_passes_and_one_that_leaves_it_is_capped():
    left = np.array([[2.0, 0.1], [3.8, 0.6], [5.2, 1.8], [6.0, 3.5], [6.3, 5.5]])  # a left turn
    corner = np.maximum(offroad(x_min_m=9.0), offroad(y_max_m=-2.5))  # a T-junction's far kerb, right side walk
    empty = np.zeros((20, 20, 7), np.float32)
    assert speed_limit(empty, GREEN, 0.0, left, SafetyConfig(), corner) == (math.inf, "")
    assert speed_limit(empty, GREEN, 0.0, STRAIGHT, SafetyConfig(), corner)[1] == "road"  # straight into the kerb
    both, why = speed_limit(grid((6.0, 0.0, 0.0, 4.5, 1.8, 0.0)), GREEN, 0.0, STRAIGHT, SafetyConfig(), corner)
    assert why == "object" and both == 0.0  # the nearer of the two caps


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
                {"margin_m": float("nan")}, {"offroad_p": 2.0}, {"road": 1}, {"offroad_speed_mps": -1.0}):
        with pytest.raises(ValueError):
            SafetyConfig.from_dict(bad)
