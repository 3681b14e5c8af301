"""GCGHallway-v0 behaviour: spaces, actions, reward, info, episode end, lifelong back-up."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import gcg_envs
from gcg_envs.hallway import INFO_KEYS
from gcg_envs.layout import INNER_HALF, OUTER_HALF, centreline_pose


def make(env_id: str = "GCGHallway-v0", **config):
    return gym.make(env_id, config=config or None)


def drive_until_collision(env, action, max_steps: int = 2000):
    for step in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(action)
        if info["collision"]:
            return step, obs, reward, terminated, truncated, info
    raise AssertionError("no collision")


def test_spaces_of_every_variant():
    assert make().observation_space == gym.spaces.Box(0, 255, (36, 64, 4), np.uint8)
    assert make().action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert make("GCGHallwayDiscrete-v0").action_space == gym.spaces.Discrete(3)
    depth = make(observation={"type": "depth"})
    assert depth.observation_space == gym.spaces.Box(0.0, 30.0, (4 * 64,), np.float32)
    speed = make(action={"speed_range": [0.5, 4.0]})
    assert speed.action_space.shape == (2,)
    small = make(observation={"width": 32, "height": 24, "frame_stack": 1})
    assert small.observation_space.shape == (24, 32, 1)
    assert make(action={"type": "discrete", "steering": [-1, -0.5, 0, 0.5, 1]}).action_space.n == 5


def test_reset_observation_and_info():
    env = make()
    obs, info = env.reset(seed=3)
    assert obs in env.observation_space
    assert set(info) == set(INFO_KEYS)
    assert info["distance"] == 0.0 and info["laps"] == 0.0 and not info["collision"]
    # All stacked frames equal at reset; the image is not blank.
    assert all(np.array_equal(obs[..., 0], obs[..., k]) for k in range(4))
    assert len(np.unique(obs)) > 3


def test_frame_stack_is_oldest_first():
    env = make()
    obs0, _ = env.reset(seed=1)
    obs1, *_ = env.step(np.array([1.0], np.float32))
    obs2, *_ = env.step(np.array([1.0], np.float32))
    np.testing.assert_array_equal(obs1[..., :3], obs0[..., 1:])
    np.testing.assert_array_equal(obs2[..., :3], obs1[..., 1:])
    assert not np.array_equal(obs2[..., 3], obs1[..., 3])
    depth = make(observation={"type": "depth", "frame_stack": 2})
    d0, _ = depth.reset(seed=1)
    d1, *_ = depth.step(np.array([1.0], np.float32))
    np.testing.assert_array_equal(d1[:64], d0[64:])


def test_step_info_reward_and_distance():
    env = make("GCGHallwayEmpty-v0")
    _, info = env.reset(seed=0)
    start = np.array(info["position"])
    _obs, reward, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert set(info) == set(INFO_KEYS)
    assert reward == pytest.approx(0.5)  # 2 m/s * 0.25 s
    assert info["speed"] == 2.0 and info["distance"] == pytest.approx(0.5)
    assert np.hypot(*(np.array(info["position"]) - start)) == pytest.approx(0.5, abs=1e-6)
    assert not (terminated or truncated or info["collision"]) and info["collision_speed"] == 0.0
    assert -math.pi <= info["heading"] < math.pi


_CENTRELINE = np.array([centreline_pose(s)[:2] for s in np.arange(0.0, 160.0, 0.25)])


def pursue_centreline(info, lookahead: float = 4.0) -> np.ndarray:
    """Pure pursuit of a point ``lookahead`` metres ahead on the centreline (test driver)."""
    position = np.array(info["position"])
    nearest = int(np.argmin(np.hypot(*(_CENTRELINE - position).T)))
    target = _CENTRELINE[(nearest + int(lookahead / 0.25)) % len(_CENTRELINE)]
    bearing = math.atan2(*(target - position)[::-1]) - info["heading"]
    bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
    return np.array([np.clip(bearing / math.radians(30), -1, 1)], np.float32)


def test_laps_count_a_full_loop_in_the_empty_hallway():
    env = make("GCGHallwayEmpty-v0", max_episode_steps=10_000)
    _, info = env.reset(seed=0)
    for _ in range(400):
        _, _, terminated, _, info = env.step(pursue_centreline(info))
        assert not terminated
    assert info["distance"] == pytest.approx(200.0)  # 400 steps * 0.5 m
    assert 1.1 < info["laps"] < 1.3  # 200 m of a 160 m loop, corners cut a little


def test_collision_terminates_with_speed_and_penalty():
    env = make(reward={"collision_penalty": 10.0})
    env.reset(seed=0)
    _step, _obs, reward, terminated, truncated, info = drive_until_collision(
        env, np.array([1.0], np.float32)
    )  # full left turn hits the inner block or clutter
    assert terminated and not truncated
    assert info["collision_speed"] == 2.0
    assert reward < 0.5 - 10.0 + 1e-9  # metres this step minus the penalty
    with pytest.raises(ResetNeeded):
        env.step(np.array([0.0], np.float32))


def test_truncation_at_max_episode_steps():
    env = make("GCGHallwayEmpty-v0", max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.array([0.0], np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]


def test_lifelong_mode_backs_up_and_never_terminates():
    env = make(mode="lifelong", max_episode_steps=400)
    env.reset(seed=0)
    collisions = 0
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(np.array([1.0], np.float32))
        assert not terminated
        if info["collision"]:
            collisions += 1
            assert info["collision_speed"] == 2.0
            x, y = info["position"]
            assert INNER_HALF < max(abs(x), abs(y)) < OUTER_HALF
    assert truncated and collisions >= 2


def test_lifelong_back_up_reverses_about_three_metres():
    env = make("GCGHallwayEmpty-v0", mode="lifelong", backup={"steering": 0.0})
    env.reset(seed=0)
    before = None
    for _ in range(200):
        _, _, _, _, info = env.step(np.array([-1.0], np.float32))  # right turn into the wall
        if info["collision"]:
            break
        before = np.array(info["position"])
    assert info["collision"] and before is not None
    # The car drove (at most) one step forward, then reversed 1 m/s * 3 s along its heading.
    moved = np.hypot(*(np.array(info["position"]) - before))
    assert 2.0 < moved < 3.6


def test_speed_action_sets_the_speed():
    env = make("GCGHallwayEmpty-v0", action={"speed_range": [0.5, 4.0]})
    env.reset(seed=0)
    for command, speed in ((-1.0, 0.5), (1.0, 4.0), (0.0, 2.25)):
        _, reward, _, _, info = env.step(np.array([0.0, command], np.float32))
        assert info["speed"] == pytest.approx(speed)
        assert reward == pytest.approx(speed * 0.25)


@pytest.mark.parametrize(
    "action",
    [
        np.array([np.nan], np.float32),
        np.array([1.5], np.float32),
        np.array([-1.01]),
        np.array([0.0, 0.0]),
        np.array([[0.0]]),
        0.5,
        "left",
        None,
        np.array([np.inf]),
    ],
)
def test_bad_continuous_actions_raise_value_error(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action .*(\[-1, 1\]|shape)"):
        env.step(action)


@pytest.mark.parametrize("action", [3, -1, 1.0, True, np.array([0.5]), "1", np.array([1, 2])])
def test_bad_discrete_actions_raise_value_error(action):
    env = make("GCGHallwayDiscrete-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"integer in \[0, 2\]"):
        env.step(action)


@pytest.mark.parametrize("action", [0, 2, np.int64(1), np.array(1), np.array([2])])
def test_good_discrete_actions(action):
    env = make("GCGHallwayDiscrete-v0")
    env.reset(seed=0)
    env.step(action)


def test_step_before_reset_raises_gymnasiums_error():
    with pytest.raises(ResetNeeded):
        make().step(np.zeros(1, np.float32))
    raw = gcg_envs.hallway2d.HallwayEnv()
    with pytest.raises(ResetNeeded):
        raw.step(np.zeros(1, np.float32))


def test_same_seed_same_observations_for_1000_steps():
    def rollout(env, seed):
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        frames = [obs]
        for _ in range(1000):
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
            frames.append(obs)
            if terminated or truncated:
                obs, _ = env.reset()
                frames.append(obs)
        return np.stack(frames)

    fresh = rollout(make(), 5)
    used = make()
    used.reset(seed=6)
    while not used.step(np.ones(1, np.float32))[2]:  # end the last episode in a collision
        pass
    np.testing.assert_array_equal(fresh, rollout(used, 5))  # no state left by the collision
    rollout(used, 9)  # an env that already ran other episodes
    np.testing.assert_array_equal(fresh, rollout(used, 5))
    assert not np.array_equal(fresh[:50], rollout(make(), 6)[:50])


def test_different_seeds_give_different_layouts():
    env = make()
    layouts = []
    for seed in range(20):
        env.reset(seed=seed)
        layouts.append(env.unwrapped.layout.circles.tobytes())
    assert len(set(layouts)) == 20


def test_render_rgb_array_headless():
    env = gym.make("GCGHallway-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) >= 5  # floor, walls, obstacles, car, rays
    assert env.metadata["render_fps"] == 4
    env.close()


def test_render_human_headless():
    env = gym.make("GCGHallwayEmpty-v0", render_mode="human")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(1, np.float32))
    assert env.render() is None
    env.close()


def test_bad_render_mode():
    with pytest.raises(ValueError, match="render_mode 'rgb'"):
        gcg_envs.hallway2d.HallwayEnv(render_mode="rgb")


def test_evaluate_distance_reports_metres_per_episode():
    from gcg_envs.evaluation import evaluate_distance

    env = make("GCGHallwayEmpty-v0", max_episode_steps=10)
    distances = evaluate_distance(env, lambda obs: np.zeros(1, np.float32), episodes=3, seed=0)
    assert distances == pytest.approx([5.0, 5.0, 5.0])  # 10 steps x 0.5 m, truncated


def test_evaluate_distance_batched_runs_episodes_of_different_lengths():
    from gcg_envs.evaluation import evaluate_distance_batched

    envs = [make("GCGHallwayEmpty-v0", max_episode_steps=steps) for steps in (4, 10, 7)]
    seen = []

    def policy(batch):
        seen.append(len(batch))
        return np.zeros((len(batch), 1), np.float32)

    assert evaluate_distance_batched(envs, policy, seed=0) == pytest.approx([2.0, 5.0, 3.5])
    assert seen == [3] * 4 + [2] * 3 + [1] * 3  # finished episodes leave the batch
    with pytest.raises(ValueError, match="1 actions for 3 observations"):
        evaluate_distance_batched(envs, lambda batch: batch[:1, 0, 0, :1], seed=0)
    with pytest.raises(ValueError, match="at least one env"):
        evaluate_distance_batched([], policy, seed=0)
