"""Settings shared by the agent tests: tiny models that build and learn in a split second."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import gcg_envs  # noqa: F401
from gcg_agent import GCG

#: Tiny K, batch and buffer: a model of GCGHallway-v0 learns 100 steps in about half a second.
TINY: dict[str, Any] = {
    "num_samples": 16,
    "target_num_samples": 8,
    "learning_starts": 40,
    "gradient_steps": 1,
    "batch_size": 8,
    "buffer_size": 2000,
    "seed": 0,
    "device": "cpu",
}

#: GCGHallway-v0 with a speed action in [0.5, 4] m/s (the uncertainty paper's speed cost).
SPEED_ENV = {"action": {"type": "continuous", "speed_range": [0.5, 4.0]}}

#: The depth observation: a vector for MlpPolicy.
DEPTH_ENV = {"observation": {"type": "depth"}}


def tiny(env: Any, preset: str = "collision", policy: str = "CnnPolicy", **kwargs: Any) -> GCG:
    """A GCG with the TINY settings, overridden by ``kwargs``."""
    return GCG(policy, env, preset=preset, **{**TINY, **kwargs})


def speed_env() -> gym.Env:
    return gym.make("GCGHallway-v0", config=SPEED_ENV)


def sequences(n: int = 6, horizon: int = 4, dim: int = 2, seed: int = 0) -> np.ndarray:
    """``n`` uniform action sequences (n, horizon, dim) in [-1, 1], float32."""
    return np.random.default_rng(seed).uniform(-1, 1, (n, horizon, dim)).astype(np.float32)


class Crashes(gym.Wrapper):
    """Reports ``info["collision"]``, as GCG needs: every other episode ends in a collision at
    its 7th step (of SB3's FakeImageEnv, IdentityEnv, ...: any env that counts
    ``unwrapped.current_step``), the others run into the env's own episode end."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episodes = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.episodes += 1
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        collision = self.episodes % 2 == 0 and self.env.unwrapped.current_step == 7
        return obs, reward, terminated or collision, truncated, {**info, "collision": collision}
