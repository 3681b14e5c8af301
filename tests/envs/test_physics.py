"""The car's motion (gcg_envs.kinematics) and the pymunk car: kinematic bicycle, contact
detection, no tunnelling at any speed."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import gcg_envs  # noqa: F401
from gcg_envs.kinematics import bicycle_yaw_rate, substeps
from gcg_envs.layout import INNER_HALF, OUTER_HALF, generate_layout
from gcg_envs.physics2d import CarWorld


def test_substeps_never_move_farther_than_the_limit():
    assert substeps(2.0, 0.25, 0.25) == (2, 0.125)
    assert substeps(-1.0, 3.0, 0.25) == (12, 0.25)  # reversing counts the same
    assert substeps(0.0, 0.25, 0.25) == (1, 0.25)  # at least one
    for speed in (0.3, 2.0, 7.7, 10.0):
        n, dt = substeps(speed, 0.25, 0.1)
        assert speed * dt <= 0.1 + 1e-12 and n * dt == pytest.approx(0.25)


def test_car_body_size():
    world = CarWorld(2.0, 1.2, 0.25)
    xs, ys = zip(*world.car_shape.get_vertices(), strict=True)
    assert max(xs) - min(xs) == pytest.approx(2.0)
    assert max(ys) - min(ys) == pytest.approx(1.2)


def test_kinematic_bicycle_turn_rate():
    world = CarWorld(2.0, 1.2, 0.25)
    world.set_layout(generate_layout(np.random.default_rng(0), count=0))
    _, _, heading0 = world.pose
    steering = math.radians(10)
    result = world.drive(2.0, bicycle_yaw_rate(2.0, steering, 1.4), 0.25, stop_on_contact=True)
    assert not result.collided and result.time == 0.25
    expected = 2.0 * math.tan(steering) / 1.4 * 0.25
    assert world.pose[2] - heading0 == pytest.approx(expected, rel=1e-6)


def test_env_steers_as_a_kinematic_bicycle():
    """Action 0.5 of GCGHallwayEmpty-v0: half of 30 deg on a 1.4 m wheelbase at 2 m/s."""
    env = gym.make("GCGHallwayEmpty-v0")
    _, info = env.reset(seed=0)
    _, _, _, _, after = env.step(np.array([0.5], np.float32))
    expected = 2.0 * math.tan(math.radians(15.0)) / 1.4 * 0.25
    assert after["heading"] - info["heading"] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("speed", [0.5, 2.0, 4.0, 10.0])
@pytest.mark.parametrize("approach_deg", [90, 60, 30, 10])
def test_no_tunnelling_through_the_outer_wall(speed, approach_deg):
    """Driving straight at the wall, at any allowed speed and angle, collides and stays in."""
    env = gym.make("GCGHallwayEmpty-v0", config={"speed": speed}).unwrapped
    env.reset(seed=0)
    world = env._world
    heading = -math.radians(approach_deg)  # towards the bottom wall (y = -22.5)
    world.body.position = (0.0, -20.0)
    world.body.angle = heading
    world.space.reindex_shapes_for_body(world.body)
    for _ in range(200):
        result = world.drive(speed, 0.0, 0.25, stop_on_contact=True)
        _x, y, _ = world.pose
        assert y > -OUTER_HALF, "the car centre left the corridor"
        if result.collided:
            break
    assert result.collided and result.collision_speed == speed
    # The car stopped within one sub-step of the wall: its lowest corner is near y = -22.5.
    lowest = min(world.body.local_to_world(v).y for v in world.car_shape.get_vertices())
    assert -OUTER_HALF - env.config["max_substep_distance"] <= lowest <= -OUTER_HALF + 0.05


@pytest.mark.parametrize("speed", [2.0, 10.0])
def test_collision_with_small_obstacles_at_speed(speed):
    """Random drives at high speed into clutter: every contact flagged, nobody passes through."""
    env = gym.make("GCGHallway-v0", config={"speed": speed, "clutter": {"count": 80}})
    rng = np.random.default_rng(1)
    collisions = 0
    for episode in range(30):
        env.reset(seed=episode)
        for _ in range(300):
            _, _, terminated, _truncated, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
            x, y = info["position"]
            assert INNER_HALF < max(abs(x), abs(y)) < OUTER_HALF
            world = env.unwrapped._world
            if not terminated:
                assert not world.space.shape_query(world.car_shape), "a contact was missed"
            if terminated:
                collisions += 1
                touching = world.space.shape_query(world.car_shape)
                assert touching, "a collision was reported without contact"
                break
    assert collisions == 30
