"""Evaluation by the metric the envs are built for: metres driven before a collision."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["evaluate_distance", "evaluate_distance_batched"]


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
    return [
        evaluate_distance_batched([env], lambda batch: [policy(batch[0])], seed + episode)[0]
        for episode in range(episodes)
    ]


def evaluate_distance_batched(
    envs: Sequence[gym.Env], policy: Callable[[np.ndarray], Any], seed: int
) -> list[float]:
    """One episode per env, all stepped together: metres driven in each.

    At every step ``policy`` gets the observations of the episodes still running, stacked, and
    returns one action per row, so that a batched planner scores them in one call. With a
    policy that treats each observation on its own (GCG's ``predict(..., deterministic=True)``)
    the distances equal :func:`evaluate_distance`'s with the same seeds.

    :param envs: hallway envs, one per episode.
    :param policy: maps observations (n, ...) to n actions.
    :param seed: the episode in ``envs[i]`` starts with ``reset(seed=seed + i)``.
    :return: ``info["distance"]`` at the end of each env's episode [m], in the order of ``envs``.
    """
    if not envs:
        raise ValueError("evaluate_distance_batched needs at least one env, got none")
    observations = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    distances: dict[int, float] = {}
    running = list(range(len(envs)))
    while running:
        actions = policy(np.stack([observations[i] for i in running]))
        if len(actions) != len(running):
            raise ValueError(
                f"policy returned {len(actions)} actions for {len(running)} observations"
            )
        still = []
        for i, action in zip(running, actions, strict=True):
            observations[i], _, terminated, truncated, info = envs[i].step(action)
            if terminated or truncated:
                distances[i] = float(info["distance"])
            else:
                still.append(i)
        running = still
    return [distances[i] for i in range(len(envs))]
