"""GCGForest3D-v0: the forest generator, the quadrotor's controls, checkers, seeding, errors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

from gcg_envs.config import SCHEMA, defaults
from gcg_envs.forest3d import FOREST_SCHEMA, Forest3DEnv
from gcg_envs.hallway import INFO_KEYS
from gcg_envs.layout import generate_forest
from tests.envs.test_hallway3d import (  # noqa: F401
    check_envs_without_warnings,
    learn_a_little,
    one_torch_thread,
    rollout,
    soak,
)

ID = "GCGForest3D-v0"
DEPTH = {"observation": {"type": "depth"}}
CHECKED = [None, DEPTH, {"action": {"speed_range": None}, "mode": "lifelong"}]
STRAIGHT = np.array([0.0, 0.0], np.float32)  # no yaw, 1.75 m/s


def make(config: dict | None = None, **kwargs) -> gym.Env:
    return gym.make(ID, config=config, **kwargs)


def test_spaces():
    env = make()
    assert env.observation_space == gym.spaces.Box(0, 255, (36, 64, 4), np.uint8)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert make({"action": {"speed_range": None}}).action_space.shape == (1,)
    assert make(DEPTH).observation_space == gym.spaces.Box(0.0, 30.0, (256,), np.float32)


@pytest.mark.parametrize("config", CHECKED)
def test_gymnasium_and_sb3_check_env_without_warnings(config):
    check_envs_without_warnings(ID, config)


@pytest.mark.parametrize("seed", range(20))
def test_forest_layout(seed):
    rng = np.random.default_rng(seed)
    forest = generate_forest(rng, trees=60, min_diameter=0.3, max_diameter=1.2, half_size=15.0)
    x, y, r = forest.circles.T
    assert len(r) == 60 and np.all((r >= 0.15) & (r <= 0.6)) and len(forest.boxes) == 0
    assert np.all(np.maximum(abs(x), abs(y)) <= 15.0 - r)  # inside the fence
    gaps = np.hypot(x[:, None] - x, y[:, None] - y) - r[:, None] - r
    assert np.all(gaps[~np.eye(60, dtype=bool)] >= 0)  # no two trunks overlap
    sx, sy, heading = forest.spawn
    assert np.all(np.hypot(x - sx, y - sy) >= 4.0 + r) and max(abs(sx), abs(sy)) <= 11.0
    assert -math.pi <= heading < math.pi
    np.testing.assert_array_equal(np.abs(forest.walls).max(), 15.0)


def test_the_forest_owns_its_config_keys():
    """As a highway-env subclass extends super().default_config(): the base never knows them."""
    schema = Forest3DEnv.config_schema()
    assert schema["forest"] is FOREST_SCHEMA and set(schema) == {*SCHEMA, "forest"}
    config = make({"forest": {"trees": 7}}).unwrapped.config
    assert config["forest"] == {**defaults(FOREST_SCHEMA), "trees": 7}
    assert config["clutter"]["count"] == 0 and config["car"]["length"] == 0.8


def test_forest_is_drawn_from_the_seed():
    env = make()
    layouts = []
    for seed in (0, 1, 0):
        env.reset(seed=seed)
        layouts.append(env.unwrapped.layout.circles.tobytes())
    assert layouts[0] == layouts[2] != layouts[1]
    assert len(env.unwrapped.layout.circles) == 40


def test_impossible_forest_raises():
    with pytest.raises(RuntimeError, match="could not place 30 trees"):
        generate_forest(
            np.random.default_rng(0), trees=30, min_diameter=2.5, max_diameter=3.0, half_size=5.0
        )


def test_yaw_rate_and_speed_actions():
    env = make({"forest": {"trees": 0}})
    _, info = env.reset(seed=0)
    heading = info["heading"]
    _, reward, _, _, info = env.step(np.array([1.0, -1.0], np.float32))
    assert info["speed"] == pytest.approx(0.5) and reward == pytest.approx(0.125)
    turn = (info["heading"] - heading + math.pi) % (2 * math.pi) - math.pi
    assert turn == pytest.approx(math.radians(60 * 0.25), abs=1e-6)  # 60 deg/s for 0.25 s
    _, reward, _, _, info = env.step(np.array([-0.5, 1.0], np.float32))
    assert info["speed"] == pytest.approx(3.0) and reward == pytest.approx(0.75)
    turn = (info["heading"] - heading + math.pi) % (2 * math.pi) - math.pi
    assert turn == pytest.approx(math.radians(15 - 7.5), abs=1e-6)


def test_flying_into_the_fence_sets_the_collision_flag():
    env = make({"forest": {"trees": 0}})
    _, info = env.reset(seed=0)
    assert set(info) == set(INFO_KEYS)
    for _ in range(200):
        _, _, terminated, _, info = env.step(STRAIGHT)
        assert max(map(abs, info["position"])) < 20.0
        if info["collision"]:
            break
    assert info["collision"] and terminated and info["collision_speed"] == pytest.approx(1.75)
    # The front of the 0.8 m box touched the fence: the centre is about 0.4 m from it.
    x, y = info["position"]
    assert 20.0 - max(abs(x), abs(y)) < 0.4 + 1.75 * 0.25 / 2 + 0.05
    with pytest.raises(ResetNeeded):
        env.step(STRAIGHT)


def test_same_seed_same_observations_even_after_a_collision():
    fresh = rollout(make(), 3, 200)
    used = make()
    used.reset(seed=4)
    while not used.step(STRAIGHT)[2]:  # end the last episode in a collision
        pass
    np.testing.assert_array_equal(fresh, rollout(used, 3, 200))


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"clutter": {"count": 5}}, r"config\['clutter'\]\['count'\] = 5 is not allowed"),
        ({"forest": {"trees": 1000}}, r"config\['forest'\]\['trees'\] = 1000 .*\[0, 300\]"),
        (
            {"forest": {"min_diameter": 1.0, "max_diameter": 0.5}},
            r"config\['forest'\]\['min_diameter'\] = 1.0 is not allowed",
        ),
        ({"forest": {"max_yaw_rate": -5}}, r"config\['forest'\]\['max_yaw_rate'\] = -5"),
        ({"forest": {"pine": 1}}, r"unknown key config\['forest'\]\['pine'\]"),
        (
            {"forest": {"half_size": 2.0}},
            r"config\['forest'\]\['half_size'\] = 2.0 is not allowed: must be a finite number "
            r"in \[5.0, 100.0\]",
        ),
    ],
)
def test_bad_config_raises_value_error(config, match):
    with pytest.raises(ValueError, match=match):
        make(config)


@pytest.mark.parametrize("action", [np.array([0.0, 2.0], np.float32), np.zeros(1), [np.nan, 0]])
def test_bad_actions_raise_value_error(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action .*(\[-1, 1\]|shape)"):
        env.step(action)


def test_render_outside_view():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (360, 640, 3) and len(np.unique(frame.reshape(-1, 3), axis=0)) > 5


@pytest.mark.parametrize("config", [None, {"mode": "lifelong", **DEPTH}])
def test_short_soak(config):
    assert soak(ID, config, 1500, seed=0) > 5


@pytest.mark.timeout(3600)  # about 1 minute at 800 steps/s; far longer on a busy machine
@pytest.mark.parametrize(
    "config",
    [  # seconds: rough time on a busy 2-core machine, only to order the suite
        pytest.param(None, marks=pytest.mark.slow(seconds=100)),
        pytest.param({"mode": "lifelong", **DEPTH}, marks=pytest.mark.slow(seconds=55)),
    ],
)
def test_forty_thousand_random_steps(config):
    assert soak(ID, config, 40_000, seed=1) > 40


@pytest.mark.usefixtures("one_torch_thread")
def test_gcg_learns_a_little():
    learn_a_little(ID)
