"""Discrete and Dict observations: ``MlpPolicy`` (one-hot, SB3's preprocessing) and
``MultiInputPolicy`` (SB3's ``CombinedExtractor``), the buffer's per-key stores, and buffers
pickled by gcg-nav 0.1.0."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.torch_layers import CombinedExtractor

import gcg_envs  # noqa: F401
from gcg_agent import GCG, GCGPolicy, MlpPolicy, MultiInputPolicy, SequenceReplayBuffer
from tests.agent.common import Crashes, tiny

LEGACY_BUFFER = Path(__file__).parent / "data" / "sequence_buffer_0.1.0.pkl"


class RobotState(gym.Wrapper):
    """GCGHallway-v0 as a robot env with a Dict observation: the camera ``image`` (36, 64, 4)
    and the robot ``state`` (speed [m/s], the last steering command in [-1, 1])."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = spaces.Dict(
            {
                "image": env.observation_space,
                "state": spaces.Box(np.float32([0.0, -1.0]), np.float32([10.0, 1.0])),
            }
        )

    def _obs(self, image: np.ndarray, speed: float, steering: float) -> dict[str, np.ndarray]:
        return {"image": image, "state": np.array([speed, steering], dtype=np.float32)}

    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        image, info = self.env.reset(**kwargs)
        return self._obs(image, info["speed"], 0.0), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        image, reward, terminated, truncated, info = self.env.step(action)
        steering = float(np.asarray(action).reshape(-1)[0])
        return self._obs(image, info["speed"], steering), reward, terminated, truncated, info


def robot_env(**config: Any) -> gym.Env:
    return RobotState(gym.make("GCGHallway-v0", config=config or None))


def dict_observations(env: gym.Env, n: int = 3) -> dict[str, np.ndarray]:
    """n observations of different hallways, stacked per key: a batch."""
    found = [env.reset(seed=seed)[0] for seed in range(n)]
    return {key: np.stack([obs[key] for obs in found]) for key in found[0]}


def test_discrete_observations_learn_predict_save_and_load(tmp_path):
    env = Crashes(IdentityEnv(10))
    model = tiny(env, policy="MlpPolicy", horizon=4).learn(150)
    assert model._n_updates > 0
    buffer = model.replay_buffer
    assert buffer.observations.shape == (2000, 1, 1) and not buffer.dedup
    assert buffer.sample(4).observations.shape == (4, 1)
    batch = np.arange(10)
    actions, _ = model.predict(batch, deterministic=True)
    assert actions.shape == (10,) and all(env.action_space.contains(a) for a in actions)
    assert model.predict(3, deterministic=True)[0] == actions[3]  # one observation
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env)
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], actions)
    model.policy.save(tmp_path / "policy")
    policy = MlpPolicy.load(tmp_path / "policy")
    np.testing.assert_array_equal(policy.predict(batch, deterministic=True)[0], actions)


def test_dict_observations_learn_predict_save_and_load(tmp_path):
    env = robot_env()
    model = tiny(env, policy="MultiInputPolicy").learn(150)
    assert model._n_updates > 0
    assert isinstance(model.policy.model.members[0].features_extractor, CombinedExtractor)
    obs = dict_observations(env)
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (3, 1)
    one = {key: value[1] for key, value in obs.items()}
    np.testing.assert_array_equal(model.predict(one, deterministic=True)[0], actions[1])
    estimates = model.collision_estimates(one, np.zeros((2, 16, 1), np.float32))
    assert estimates["mean"].shape == (2, 16)
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    loaded.learn(50, reset_num_timesteps=False)
    model.policy.save(tmp_path / "policy")
    for loader in (MultiInputPolicy, GCGPolicy):
        policy = loader.load(tmp_path / "policy")
        assert type(policy) is loader
        np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], actions)
    other = tiny(env, policy="MultiInputPolicy", seed=1)
    assert not np.array_equal(other.predict(obs, deterministic=True)[0], actions)


def test_dict_observations_store_each_camera_frame_once_and_rebuild_exactly():
    """The image key is a frame stack: one frame per transition, as for CnnPolicy; the state
    vector is stored whole. Every stored observation is rebuilt exactly, across episode ends
    (collisions and a time-limit truncation, whose next observation is kept for
    bootstrapping)."""
    env = robot_env(max_episode_steps=10)
    venv_space = spaces.Dict(
        {
            "image": spaces.Box(0, 255, (4, 36, 64), np.uint8),
            "state": env.observation_space["state"],
        }
    )
    buffer = SequenceReplayBuffer(
        300, venv_space, env.action_space, device="cpu", horizon=4, bootstrap_steps=4
    )
    seen: list[dict[str, np.ndarray]] = []
    obs, _ = env.reset(seed=0)
    ends = 0
    for _ in range(200):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        channel_first = {
            "image": obs["image"].transpose(2, 0, 1)[None],
            "state": obs["state"][None],
        }
        final = {
            "image": next_obs["image"].transpose(2, 0, 1)[None],
            "state": next_obs["state"][None],
        }
        info = {**info, "TimeLimit.truncated": truncated and not terminated}
        buffer.add(channel_first, final, action[None], np.array([reward]), np.array([done]), [info])
        seen.append({key: value[0] for key, value in channel_first.items()})
        ends += done
        obs = env.reset()[0] if done else next_obs
    assert ends >= 2 and buffer.final_observations  # collisions and a truncation
    image, state = buffer.stores["image"], buffer.stores["state"]
    assert image.dedup and image.frame_channels == 1
    assert buffer.observations["image"].shape == (300, 1, 1, 36, 64)
    assert buffer.observations["state"].shape == (300, 1, 2) and not state.dedup
    t = np.arange(200)
    rebuilt = buffer._observations(t, np.zeros(200, dtype=np.int64))
    for key in ("image", "state"):
        np.testing.assert_array_equal(rebuilt[key], np.stack([obs[key] for obs in seen]))
    batch = buffer.sample(8)
    assert batch.observations["image"].shape == (8, 4, 36, 64)
    assert batch.observations["image"].dtype == th.uint8
    assert batch.bootstrap_observations["state"].shape == (8, 2)
    with pytest.raises(AttributeError, match=r"buffer\.stores"):
        _ = buffer.dedup
    with pytest.raises(ValueError, match=r"keys \['image', 'state'\]"):
        buffer.add({"image": channel_first["image"]}, final, action[None], [0.0], [False], [info])


def test_bootstrapped_presets_learn_on_dict_observations():
    model = tiny(robot_env(), "nstep_double_q", policy="MultiInputPolicy").learn(120)
    assert np.isfinite(model.logger.name_to_value["train/value_loss"])


@pytest.mark.parametrize(
    "space",
    [
        spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3))),
        spaces.Dict({"a": spaces.Discrete(2), "b": spaces.MultiBinary(3)}),
        spaces.Discrete(4, start=1),
    ],
    ids=["tuple", "dict-of-multibinary", "discrete-from-1"],
)
def test_other_observation_spaces_are_clear_errors(space):
    with pytest.raises(ValueError, match="GCG needs a Box, a Discrete or a Dict of those"):
        SequenceReplayBuffer(10, space, spaces.Discrete(2), device="cpu")


def fill(buffer: SequenceReplayBuffer) -> None:
    """The steps the 0.1.0 fixture holds: 16 steps of 4-frame stacks (3 x 5 frames) in a
    buffer of 12, a collision at step 6 and a truncation at step 13."""
    frames = np.random.default_rng(0).integers(0, 255, (30, 1, 3, 5), dtype=np.uint8)
    stack = np.repeat(frames[:1], 4, axis=0)
    for t in range(16):
        following = np.concatenate([stack[1:], frames[t + 1 : t + 2]])
        done = t in (6, 13)
        info = {"collision": t == 6, "TimeLimit.truncated": t == 13}
        buffer.add(stack[None], following[None], [[t % 3]], [1.0], [done], [info])
        stack = np.repeat(frames[t + 1 : t + 2], 4, axis=0) if done else following


def test_a_buffer_pickled_by_version_0_1_0_loads_and_samples_the_same():
    """Made by gcg-nav 0.1.0's ``SequenceReplayBuffer`` with :func:`fill` and ``pickle``."""
    with LEGACY_BUFFER.open("rb") as f:
        legacy = pickle.load(f)  # our own fixture
    fresh = SequenceReplayBuffer(
        12, spaces.Box(0, 255, (4, 3, 5), np.uint8), spaces.Discrete(3), device="cpu", horizon=2
    )
    fill(fresh)
    assert legacy.full and legacy.dedup and legacy.frame_channels == 1
    t, env = np.arange(12), np.zeros(12, dtype=np.int64)
    np.testing.assert_array_equal(legacy._observations(t, env), fresh._observations(t, env))
    np.random.seed(0)
    expected = fresh.sample(6)
    np.random.seed(0)
    found = legacy.sample(6)
    for name in ("observations", "actions", "labels", "masks"):
        assert th.equal(getattr(found, name), getattr(expected, name)), name
    fill(legacy)  # and it goes on storing
    fill(fresh)
    np.testing.assert_array_equal(legacy._observations(t, env), fresh._observations(t, env))
