"""The oracle's collision outcomes against the env's pymunk physics and hand-made geometry."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gcg_envs  # noqa: F401 - registers the env ids
from gcg_envs.layout import WALLS, Layout
from gcg_envs.oracle import first_collisions, first_collisions_in_env

CAR = {"speed": 2.0, "wheelbase": 1.4, "dt": 0.25, "max_substep_distance": 0.25}


def _layout(circles=(), boxes=()) -> Layout:
    return Layout(
        walls=np.asarray(WALLS),
        circles=np.asarray(circles, dtype=float).reshape(-1, 3),
        boxes=np.asarray(boxes, dtype=float).reshape(-1, 5),
        spawn=np.array([0.0, -20.0, 0.0]),
    )


def _straight(layout: Layout, x: float, y: float = -20.0, heading: float = 0.0) -> int:
    """First collision step of 16 straight steps (0.5 m each) from (x, y, heading)."""
    steps = np.zeros((1, 16))
    return int(first_collisions(layout, (x, y, heading), steps, length=2.0, width=1.2, **CAR)[0])


def test_driving_straight_hits_each_kind_of_obstacle_at_the_step_its_geometry_gives():
    # The car's front is at x + 1.0 + 0.5 (h + 1) after step h; obstacle faces at x = 4.9 are
    # reached in step 7 (front at 5.0), not in step 6 (4.5).
    assert _straight(_layout(), 0.0) == 16  # the corridor ahead is clear for 8 m
    assert _straight(_layout(circles=[(5.4, -20.0, 0.5)]), 0.0) == 7
    assert _straight(_layout(boxes=[(5.4, -20.0, 0.5, 0.5, 0.0)]), 0.0) == 7
    # A box turned 45 deg with its corner towards the car: the corner at 5.2 - 0.707 = 4.493.
    assert _straight(_layout(boxes=[(5.2, -20.0, 0.5, 0.5, np.pi / 4)]), 0.0) == 6
    # Beside the path (the car's side at y = -19.4): a circle of 0.3 m at x = 3 whose edge is
    # 0.05 m off it is missed; 0.05 m into it, it is hit once the front passes
    # 3 - sqrt(0.3^2 - 0.25^2) = 2.834 m, in step 3 (x from 1.5 to 2.0).
    assert _straight(_layout(circles=[(3.0, -19.4 + 0.35, 0.3)]), 0.0) == 16
    assert _straight(_layout(circles=[(3.0, -19.4 + 0.25, 0.3)]), 0.0) == 3
    # The outer wall's face at y = -22.5, heading straight at it from y = -20.1: the front
    # starts at -21.1 and crosses -22.5 in step 2 (-22.1 -> -22.6).
    assert _straight(_layout(), 0.0, y=-20.1, heading=-np.pi / 2) == 2
    # A margin grows the car: the miss above becomes the hit (side at -19.3 instead of -19.4).
    steps = np.zeros((1, 16))
    grazed = _layout(circles=[(3.0, -19.4 + 0.35, 0.3)])
    kwargs = dict(length=2.0, width=1.2, **CAR)
    assert first_collisions(grazed, (0.0, -20.0, 0.0), steps, margin=0.1, **kwargs)[0] == 3


def test_first_collisions_match_the_env_for_random_steering():
    """H = 1 from every state of random-action episodes: the env's collision flag exactly."""
    env = gym.make("GCGHallway-v0")
    rng = np.random.default_rng(0)
    steps = collisions = 0
    for episode in range(40):
        env.reset(seed=episode)
        done = False
        while not done:
            action = rng.uniform(-1, 1, size=(1,)).astype(np.float32)
            predicted = first_collisions_in_env(env, action[None, None, :])[0] == 0
            _, _, terminated, truncated, info = env.step(action)
            assert predicted == info["collision"], (episode, steps)
            steps, collisions, done = (
                steps + 1,
                collisions + info["collision"],
                terminated or truncated,
            )
    assert collisions == 40 and steps > 300


def test_a_whole_sequence_collides_where_the_env_does():
    env = gym.make("GCGHallway-v0")
    rng = np.random.default_rng(1)
    for episode in range(20):
        env.reset(seed=100 + episode)
        sequence = np.repeat(rng.uniform(-1, 1, size=(8, 1)), 2, axis=0).astype(np.float32)
        predicted = first_collisions_in_env(env, sequence[None])[0]
        actual = 16
        for h, action in enumerate(sequence):
            _, _, terminated, _, _ = env.step(action)
            if terminated:
                actual = h
                break
        assert predicted == actual, episode


def test_bad_input_is_rejected_with_what_is_allowed():
    env = gym.make("GCGHallway-v0")
    with pytest.raises(ValueError, match="needs a reset 2D hallway env"):
        first_collisions_in_env(env, np.zeros((1, 4)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"in \[-1, 1\]"):
        first_collisions_in_env(env, np.full((1, 4), 1.5))
    with pytest.raises(ValueError, match=r"margin = -0\.1 must be >= 0"):
        first_collisions_in_env(env, np.zeros((1, 4)), margin=-0.1)
    with pytest.raises(ValueError, match="steering-only continuous"):
        discrete = gym.make("GCGHallwayDiscrete-v0")
        discrete.reset(seed=0)
        first_collisions_in_env(discrete, np.zeros((1, 4)))
