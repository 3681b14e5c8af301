"""Long random-action runs: no exception, no NaN, the car never leaves the corridor."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import gcg_envs  # noqa: F401
from gcg_envs.layout import INNER_HALF, OUTER_HALF


def soak(env_id: str, config: dict | None, steps: int, seed: int) -> tuple[int, int]:
    env = gym.make(env_id, config=config)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(4096)]
    episodes = collisions = 0
    depth = env.unwrapped.observation_type.kind == "depth"
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(actions[t % 4096])
        x, y = info["position"]
        ring = max(abs(x), abs(y))
        if not (INNER_HALF < ring < OUTER_HALF) or not math.isfinite(reward):
            raise AssertionError(f"step {t}: position {(x, y)}, reward {reward}")
        if depth and not np.all(np.isfinite(obs)):
            raise AssertionError(f"step {t}: non-finite depth")
        collisions += info["collision"]
        if terminated or truncated:
            episodes += 1
            env.reset()
    env.close()
    return episodes, collisions


# 10^6 steps in four runs of 250k, each from its own seed, so that pytest-xdist can run them on
# different cores. ``seconds``: rough time on a busy 2-core machine, only to order the suite.
@pytest.mark.slow(seconds=50)
@pytest.mark.parametrize("seed", range(4))
def test_one_million_random_steps_in_four_runs(seed):
    episodes, collisions = soak("GCGHallway-v0", None, 250_000, seed=seed)
    assert episodes > 250 and collisions > 250


@pytest.mark.slow(seconds=25)
@pytest.mark.parametrize(
    ("env_id", "config"),
    [
        (
            "GCGHallway-v0",
            {
                "mode": "lifelong",
                "action": {"speed_range": [0.5, 4.0]},
                "observation": {"type": "depth"},
            },
        ),
        ("GCGHallwayDiscrete-v0", {"clutter": {"count": 60}}),
    ],
)
def test_random_steps_in_other_settings(env_id, config):
    _episodes, collisions = soak(env_id, config, 100_000, seed=1)
    assert collisions > 100
