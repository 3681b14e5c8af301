"""Evaluation by the metric the envs are built for: metres driven before a collision."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["evaluate_distance"]


def evaluate_distance(
    env: gym.Env, policy: Callable[[np.ndarray], Any], episodes: int, seed: int
) -> list[float]:
    """Metres driven per episode, ``info["distance"]`` at the episode end.

    Each episode ends at a collision (``mode="reset"``) or at the step cap.

    :param env: a hallway env (any env whose info reports ``distance`` in metres).
    :param policy: maps an observation to an action.
    :param episodes: number of episodes.
    :param seed: episode ``i`` starts with ``env.reset(seed=seed + i)``.
    """
    distances = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            done = terminated or truncated
        distances.append(float(info["distance"]))
    return distances
