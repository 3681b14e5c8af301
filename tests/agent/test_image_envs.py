"""GCG("CnnPolicy", env) with default settings on image envs that are not GCGHallway-v0.

SB3's ``FakeImageEnv`` gives one random camera image per step (1, 3 or 4 channels, channel-first
or channel-last): the buffer finds that observations are not frame stacks and stores them whole.
``VecFrameStack`` over it gives stacks that slide by one frame per step: the buffer finds the
frame size and stores each frame once.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import pytest
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

from gcg_agent import GCG
from tests.agent.common import Crashes

HEIGHT, WIDTH = 36, 64  # the hallway's camera; NatureCNN's strides leave a 1 x 4 grid
SMALL = dict(
    num_samples=16,
    learning_starts=50,
    gradient_steps=1,
    batch_size=8,
    buffer_size=500,
    horizon=4,
    seed=0,
)


def fake_image_env(n_channels: int, channel_first: bool = False, discrete: bool = True) -> gym.Env:
    return Crashes(
        FakeImageEnv(
            action_dim=3,
            screen_height=HEIGHT,
            screen_width=WIDTH,
            n_channels=n_channels,
            discrete=discrete,
            channel_first=channel_first,
        )
    )


def learn(env: Any) -> GCG:
    model = GCG("CnnPolicy", env, **SMALL)
    model.learn(200)
    assert model.num_timesteps == 200
    buffer = model.replay_buffer
    assert buffer.collisions.any() and (buffer.ends & ~buffer.terminated).any()  # both ends
    batch = model.replay_buffer.sample(4)
    assert batch.observations.shape == (4, *model.observation_space.shape)
    return model


@pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "continuous"])
@pytest.mark.parametrize("channel_first", [True, False], ids=["first", "last"])
@pytest.mark.parametrize("n_channels", [1, 3, 4])
def test_single_camera_images(n_channels: int, channel_first: bool, discrete: bool) -> None:
    model = learn(fake_image_env(n_channels, channel_first, discrete))
    assert model.observation_space.shape == (n_channels, HEIGHT, WIDTH)  # SB3 transposes
    buffer = model.replay_buffer
    assert not buffer.dedup  # random images are no frame stacks: stored whole
    assert buffer.observations.shape == (500, 1, n_channels, HEIGHT, WIDTH)


@pytest.mark.parametrize("n_channels", [1, 3])
def test_frame_stacks_store_each_frame_once(n_channels: int) -> None:
    venv = VecFrameStack(DummyVecEnv([lambda: fake_image_env(n_channels)]), n_stack=4)
    model = learn(venv)
    assert model.observation_space.shape == (4 * n_channels, HEIGHT, WIDTH)
    buffer = model.replay_buffer
    assert buffer.dedup and buffer.frame_channels == n_channels
    assert buffer.observations.shape == (500, 1, n_channels, HEIGHT, WIDTH)
