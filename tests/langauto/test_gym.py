"""The Gymnasium environment: the API checker, and a random policy scored exactly as ``langauto rescore`` does."""

import gymnasium as gym
import numpy as np
import pytest

import langauto.gym  # noqa: F401 - registers the ids
from langauto.cli import main as cli
from langauto.runner import read_results, rescore

pytestmark = [pytest.mark.sumo]


def test_the_ids_are_registered():
    ids = {i for i in gym.registry if i.startswith("LangAuto-")}
    assert {"LangAuto-v0", "LangAuto-tiny-v0", "LangAuto-long-v0", "LangAuto-Town05-v0",
            "LangAuto-Town05-long-v0"} <= ids and len(ids) == 1 + 3 + 8 + 8 * 3
    with pytest.raises(ValueError, match="privileged"):
        gym.make("LangAuto-v0", access="privileged")


@pytest.mark.slow
@pytest.mark.render
def test_check_env_passes_with_sensors_and_labels():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("LangAuto-Town02-tiny-v0", access="labels", render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
        obs, info = env.reset(seed=5)
        assert obs in env.observation_space and obs["cameras"]["front"].shape == (120, 160, 3)
        assert 0 < obs["lidar_points"] <= len(obs["lidar"]) and obs["instruction"]
        frame = env.render()
        assert frame.shape == (560, 640, 3) and frame.dtype == np.uint8
    finally:
        env.close()


def test_a_random_policy_scores_what_rescore_computes(tmp_path):
    env = gym.make("LangAuto-Town01-tiny-v0", sensors=False, out_dir=str(tmp_path))
    env.action_space.seed(7)
    obs, info = env.reset(seed=3)
    assert info == {}  # a sensors-level env names nothing of its route
    assert set(obs) == {"speed_mps", "instruction", "notice"}
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        action = env.action_space.sample()
        action[1] = 0.3 + 0.7 * action[1]  # it should at least move
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
    env.close()
    row = info["result"]
    assert row["distance_m"] > 1.0 and steps == round(row["duration_s"] / 0.1)
    assert truncated == (row["status"] == "Failed - timeout")
    assert -1.0 <= total <= 1.0 and info["ds"] == row["ds"]  # the score the env reports is the row's
    assert cli(["rescore", str(tmp_path)]) == 0  # byte for byte
    assert rescore(tmp_path).rows == read_results(tmp_path / "results.jsonl") == [row]
