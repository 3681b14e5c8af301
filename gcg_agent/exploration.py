"""Exploration while collecting data: a piecewise-linear schedule of the env step.

For ``Box`` actions the schedule gives the std of Gaussian noise added to the planned, normalised
action; for ``Discrete`` actions the epsilon of epsilon-greedy. It is a function of the env step
alone, so that resumed training continues it exactly.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

__all__ = ["PiecewiseSchedule", "checked_schedule", "default_exploration", "explore"]


class PiecewiseSchedule:
    """Piecewise-linear function of the env step, constant outside its points.

    :param points: ``[(env_step, value), ...]`` with strictly increasing env steps >= 0, whole
        numbers (``2.5e4`` is read as 25000).
    """

    def __init__(self, points: list[tuple[int, float]]) -> None:
        steps = [p[0] for p in points]
        if not points or steps != sorted(steps) or len(set(steps)) != len(steps):
            raise ValueError(
                f"schedule points {points!r} must be a non-empty list of "
                "(env_step, value) pairs with strictly increasing env steps"
            )
        if steps[0] < 0:
            raise ValueError(
                f"schedule point {tuple(points[0])!r} is not allowed: env steps must be >= 0"
            )
        for point in points:
            step = point[0]
            if isinstance(step, bool) or not (math.isfinite(step) and step == int(step)):
                raise ValueError(
                    f"schedule point {tuple(point)!r} is not allowed: env steps must be whole "
                    "numbers (such as 25000 or 2.5e4)"
                )
        self.points = [(int(s), float(v)) for s, v in points]

    def __call__(self, step: int) -> float:
        steps, values = zip(*self.points, strict=True)
        return float(np.interp(step, steps, values))

    def __repr__(self) -> str:
        return f"PiecewiseSchedule({self.points})"


def default_exploration(action_space: spaces.Space) -> list[tuple[int, float]]:
    """The default schedule: epsilon 1.0 -> 0.1 -> 0.01 (Discrete) or noise std 0.25 -> 0.05
    -> 0.005 (Box) at env steps 0, 25k and 50k."""
    if isinstance(action_space, spaces.Discrete):
        return [(0, 1.0), (25_000, 0.1), (50_000, 0.01)]
    return [(0, 0.25), (25_000, 0.05), (50_000, 0.005)]


def checked_schedule(
    points: list[tuple[int, float]], action_space: spaces.Space
) -> PiecewiseSchedule:
    """The schedule of ``points`` if each value is a finite std >= 0 (Box) or an epsilon in
    [0, 1] (Discrete); else a ``ValueError`` naming the value and its env step."""
    schedule = PiecewiseSchedule(points)
    discrete = isinstance(action_space, spaces.Discrete)
    high, what = (1.0, "an epsilon in [0, 1]") if discrete else (math.inf, "a std >= 0")
    for step, value in schedule.points:
        if not (math.isfinite(value) and 0.0 <= value <= high):
            raise ValueError(
                f"exploration_schedule value {value!r} at env step {step} is not allowed: "
                f"each value must be {what} for {action_space}"
            )
    return schedule


def explore(planned: np.ndarray, rate: float, action_space: spaces.Space) -> np.ndarray:
    """Exploratory actions from the plans' first actions ``planned`` (n_envs, A): for Discrete
    (indices in column 0) each replaced by a uniform one with probability ``rate``; for Box
    (normalised) plus Gaussian noise of std ``rate``, clipped to [-1, 1]. Draws from numpy's
    global stream, which SB3 seeds."""
    if isinstance(action_space, spaces.Discrete):
        actions = planned[:, 0].astype(np.int64)
        chosen = np.random.random(len(actions)) < rate
        actions[chosen] = np.random.randint(0, int(action_space.n), chosen.sum())
        return actions
    return np.clip(planned + rate * np.random.standard_normal(planned.shape), -1.0, 1.0)
