"""Exploration while collecting (gcg_agent.exploration): the piecewise schedule, its checks, the
paper's defaults, Gaussian noise and epsilon-greedy on the planned action; and GCG's phases
(uniform actions before learning_starts, then plans)."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from gcg_agent import PiecewiseSchedule
from gcg_agent.exploration import checked_schedule, default_exploration, explore
from tests.agent.common import TINY, tiny

BOX = spaces.Box(-1.0, 1.0, (2,))
DISCRETE = spaces.Discrete(3)


def test_piecewise_schedule_interpolates_and_is_constant_outside():
    schedule = PiecewiseSchedule([(100, 1.0), (200, 0.5), (400, 0.0)])
    assert [schedule(t) for t in (0, 100, 150, 200, 300, 400, 10_000)] == [
        1.0,
        1.0,
        0.75,
        0.5,
        0.25,
        0.0,
        0.0,
    ]
    assert PiecewiseSchedule([(0, 0.3)])(123) == 0.3
    floats = PiecewiseSchedule([(0.0, 0.2), (1e4, 0.1)])
    assert floats.points == [(0, 0.2), (10_000, 0.1)]  # whole-number floats are steps
    assert all(isinstance(step, int) for step, _ in floats.points)
    assert repr(floats) == "PiecewiseSchedule([(0, 0.2), (10000, 0.1)])"


def test_the_papers_default_schedules():
    assert default_exploration(DISCRETE) == [(0, 1.0), (25_000, 0.1), (50_000, 0.01)]
    assert default_exploration(BOX) == [(0, 0.25), (25_000, 0.05), (50_000, 0.005)]
    continuous = tiny(gym.make("GCGHallway-v0"))
    assert continuous.exploration_schedule(0) == 0.25
    assert continuous.exploration_schedule(25_000) == 0.05
    assert continuous.exploration_schedule(60_000) == 0.005
    assert continuous.exploration_rate == 0.25
    assert tiny(gym.make("GCGHallwayDiscrete-v0")).exploration_schedule(0) == 1.0


@pytest.mark.parametrize(
    ("points", "space", "fragment"),
    [
        ([], BOX, "must be a non-empty list"),
        ([(10, 1.0), (5, 0.1)], BOX, "strictly increasing"),
        ([(10, 1.0), (10, 0.1)], BOX, "strictly increasing"),
        ([(-5, 0.25)], BOX, "schedule point (-5, 0.25) is not allowed: env steps must be >= 0"),
        ([(0, 0.2), (100.5, 0.1)], BOX, "schedule point (100.5, 0.1) is not allowed: env steps"),
        ([(False, 0.25), (10, 0.1)], BOX, "schedule point (False, 0.25)"),
        ([(0, -0.1)], BOX, "value -0.1 at env step 0 is not allowed: each value must be a std"),
        ([(0, float("nan"))], BOX, "exploration_schedule value nan at env step 0"),
        ([(0, 1.0), (9, 1.5)], DISCRETE, "value 1.5 at env step 9 is not allowed: each value"),
    ],
)
def test_bad_schedules_are_clear_errors(points, space, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        checked_schedule(points, space)


def test_epsilon_greedy_replaces_a_share_of_the_planned_actions():
    planned = np.full((6000, 1), 2.0)
    np.random.seed(0)
    kept = explore(planned, 0.0, DISCRETE)
    assert kept.dtype == np.int64 and kept.shape == (6000,) and np.all(kept == 2)
    np.random.seed(0)
    uniform = explore(planned, 1.0, DISCRETE)
    np.testing.assert_allclose(np.bincount(uniform, minlength=3) / 6000, 1 / 3, atol=0.03)
    np.random.seed(0)
    tenth = explore(planned, 0.1, DISCRETE)
    assert 0.05 < (tenth != 2).mean() < 0.1  # a tenth drawn again, two thirds of them differ
    np.random.seed(0)
    np.testing.assert_array_equal(explore(planned, 0.1, DISCRETE), tenth)  # numpy's stream


def test_gaussian_noise_on_box_actions_is_clipped():
    planned = np.zeros((5000, 2), np.float32)
    np.random.seed(0)
    assert np.array_equal(explore(planned, 0.0, BOX), planned)
    np.random.seed(0)
    noisy = explore(planned, 0.25, BOX)
    assert noisy.shape == (5000, 2)
    assert abs(noisy.std() - 0.25) < 0.01 and abs(noisy.mean()) < 0.01
    np.random.seed(0)
    edge = explore(np.full((5000, 2), 0.9, np.float32), 0.5, BOX)
    assert edge.max() == 1.0 and edge.min() >= -1.0 and (edge == 1.0).mean() > 0.3


def test_uniform_actions_before_learning_starts_then_a_plan_every_step():
    """SB3's warm-up: no plan and no gradient step before learning_starts; then one plan per
    env step (MPC), and one gradient step after each env step from learning_starts + 1 on."""
    model = tiny(gym.make("GCGHallwayDiscrete-v0"))
    plans, updates = [], []
    real_plan, real_train = model.policy.plan, model.train
    model.policy.plan = lambda *a, **k: plans.append(model.num_timesteps) or real_plan(*a, **k)
    model.train = lambda *a, **k: updates.append(model.num_timesteps) or real_train(*a, **k)
    model.learn(70)
    starts = TINY["learning_starts"]
    assert plans == list(range(starts, 70))
    assert updates == list(range(starts + 1, 71))
    assert model._n_updates == 70 - starts


class Doubled(gym.ActionWrapper):
    """GCGHallway-v0 with steering actions in [-2, 2]."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = spaces.Box(-2.0, 2.0, (1,), np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        return action / 2


def test_warm_up_actions_are_the_drawn_actions_themselves():
    """Before learning_starts the env gets action_space.sample() as drawn (float32 bits kept),
    and the buffer stores it scaled to [-1, 1]."""
    env = Doubled(gym.make("GCGHallway-v0"))
    model = tiny(env, learning_starts=100)
    model.learn(1)  # sets up the env
    model.action_space.seed(3)
    drawn = np.array([model.action_space.sample()])
    model.action_space.seed(3)
    unscaled, stored = model._sample_action(100, None, 1)
    assert unscaled.dtype == np.float32 and np.array_equal(unscaled, drawn)
    np.testing.assert_allclose(stored, drawn / 2.0, rtol=1e-6)
    assert np.abs(drawn).max() > 1  # the env's own range, not the model's
