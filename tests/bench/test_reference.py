"""The reference lines: the scripted policy steers away from what it sees, and ReferenceAgent is an
SB3 algorithm that gcg-bench drives, evaluates, saves and loads like the others."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

import gcg_envs  # noqa: F401  (registers the ids)
from gcg_bench.reference import ReferenceAgent
from gcg_envs.evaluation import evaluate_distance
from gcg_envs.scripted import open_space_steering, scripted_action


def _frame_with_wall(columns: slice) -> np.ndarray:
    """A 36 x 64 frame: ceiling 30 above, floor 90 below, a wall (150) filling ``columns``."""
    frame = np.full((36, 64), 90, np.uint8)
    frame[:18] = 30
    frame[2:34, columns] = 150
    return frame


def test_the_scripted_policy_steers_away_from_a_wall():
    assert open_space_steering(_frame_with_wall(slice(0, 32))) < 0  # wall on the left: right
    assert open_space_steering(_frame_with_wall(slice(32, 64))) > 0  # wall on the right: left
    assert open_space_steering(_frame_with_wall(slice(0, 0))) == pytest.approx(0.0, abs=0.05)


def test_the_scripted_action_fits_each_action_space():
    frame = _frame_with_wall(slice(16, 64))  # open only on the far left: steer full left
    assert scripted_action(frame, spaces.Discrete(3)) == 2  # steering (-1, 0, 1): full left
    two = scripted_action(frame, spaces.Box(-1, 1, (2,)))
    assert isinstance(two, np.ndarray) and two.shape == (2,) and two[0] > 0 and two[1] == 0.0
    with pytest.raises(ValueError, match="Box \\(1,\\) or \\(2,\\)"):
        scripted_action(frame, spaces.Box(-1, 1, (3,)))
    with pytest.raises(ValueError, match=r"one \(H, W\) image"):
        open_space_steering(np.zeros((36, 64, 4), np.uint8))


def test_the_scripted_policy_drives_farther_than_random_on_the_hallway():
    env = gym.make("GCGHallway-v0")
    rng = np.random.default_rng(0)
    scripted = evaluate_distance(env, lambda o: scripted_action(o[..., -1], env.action_space), 5, 0)
    random = evaluate_distance(env, lambda o: rng.uniform(-1, 1, 1).astype(np.float32), 5, 0)
    assert np.mean(scripted) > 2 * np.mean(random)


@pytest.mark.parametrize("policy", ["RandomPolicy", "ScriptedPolicy"])
def test_reference_agent_learns_nothing_and_saves_and_loads(policy, tmp_path):
    env = gym.make("GCGHallwayDiscrete-v0")
    steps: list[int] = []

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            steps.append(self.num_timesteps)
            return "infos" in self.locals

    model = ReferenceAgent(policy, env, seed=3).learn(50, callback=Count())
    assert model.num_timesteps == 50 and steps == list(range(1, 51))
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
    model.save(tmp_path / "agent.zip")
    loaded = ReferenceAgent.load(tmp_path / "agent.zip", env=env)
    if policy == "ScriptedPolicy":  # deterministic: the same action
        assert loaded.predict(obs, deterministic=True)[0] == action


def test_random_actions_repeat_with_the_seed():
    env = gym.make("GCGHallway-v0")
    obs, _ = env.reset(seed=0)
    first, second = (ReferenceAgent("RandomPolicy", env, seed=7) for _ in range(2))
    assert np.array_equal(first.predict(obs)[0], second.predict(obs)[0])


def test_the_scripted_policy_refuses_what_is_not_an_image():
    with pytest.raises(ValueError, match="stacked camera frames"):
        ReferenceAgent("ScriptedPolicy", gym.make("CartPole-v1"))
