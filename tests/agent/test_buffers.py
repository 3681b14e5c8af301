"""SequenceReplayBuffer: windows, post-collision labels and masks against hand-computed cases."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecTransposeImage

import gcg_envs  # noqa: F401
from gcg_agent.buffers import SequenceReplayBuffer

VECTOR = spaces.Box(-np.inf, np.inf, (2,), np.float32)
ACTIONS = spaces.Box(-1.0, 1.0, (1,), np.float32)


def fill(buffer: SequenceReplayBuffer, episodes: list[list[str]], start: int = 0) -> None:
    """Add episodes of one env. Each step is a code: '.' plain, 'c' collision (no end),
    'C' collision that terminates, 'T' truncation, 'E' termination without collision.
    Observation t is [t, t]; action t is t / 100; reward t is 1 + t (t counts from start)."""
    t = start
    for episode in episodes:
        for code in episode:
            obs = np.array([[t, t]], np.float32)
            next_obs = np.array([[t + 0.5, t + 0.5]], np.float32)
            info = {"collision": code in "cC"}
            done = code in "CTE"
            if code == "T":
                info["TimeLimit.truncated"] = True
            buffer.add(
                obs, next_obs, np.array([[t / 100]]), np.array([1.0 + t]), np.array([done]), [info]
            )
            t += 1


def window(buffer: SequenceReplayBuffer, t: int):
    return buffer._get_samples(np.array([t]), np.array([0]))


def make(horizon: int = 4, bootstrap: int = 0, size: int = 100) -> SequenceReplayBuffer:
    return SequenceReplayBuffer(
        size, VECTOR, ACTIONS, device="cpu", horizon=horizon, bootstrap_steps=bootstrap
    )


def test_collision_that_ends_the_episode_pads_labels_with_ones():
    buffer = make()
    fill(buffer, [[".", ".", ".", "C"], [".", ".", ".", ".", ".", "."]])
    s = window(buffer, 1)
    assert s.labels.tolist() == [[0, 0, 1, 1]]
    assert s.masks.tolist() == [[1, 1, 1, 1]]
    np.testing.assert_allclose(s.actions[0, :3, 0], [0.01, 0.02, 0.03])
    # The padded step does not read the next episode's first action (0.04).
    assert s.actions[0, 3, 0].item() != pytest.approx(0.04)
    assert s.observations.tolist() == [[1.0, 1.0]]


def test_truncation_is_masked_not_labelled():
    buffer = make()
    fill(buffer, [[".", ".", "T"], [".", ".", ".", ".", "."]])
    s = window(buffer, 0)
    assert s.labels.tolist() == [[0, 0, 0, 0]]
    assert s.masks.tolist() == [[1, 1, 1, 0]]
    assert s.rewards.tolist() == [[1, 2, 3, 0]]


def test_termination_without_collision_is_masked():
    buffer = make()
    fill(buffer, [[".", "E"], [".", ".", ".", ".", "."]])
    s = window(buffer, 0)
    assert s.labels.tolist() == [[0, 0, 0, 0]] and s.masks.tolist() == [[1, 1, 0, 0]]


def test_lifelong_collision_keeps_label_one_but_not_the_returns():
    """A collision without an episode end (lifelong mode): labels stay 1 after it, rewards and
    returns go on (the car backed up and drives on)."""
    buffer = make()
    fill(buffer, [[".", "c", ".", ".", ".", ".", "."]])
    s = window(buffer, 0)
    assert s.labels.tolist() == [[0, 1, 1, 1]] and s.masks.tolist() == [[1, 1, 1, 1]]
    assert s.rewards.tolist() == [[1, 2, 3, 4]]
    np.testing.assert_allclose(s.actions[0, :2, 0], [0.0, 0.01])


def test_window_without_any_end():
    buffer = make()
    fill(buffer, [["."] * 10])
    s = window(buffer, 2)
    assert s.labels.tolist() == [[0, 0, 0, 0]] and s.masks.tolist() == [[1, 1, 1, 1]]
    np.testing.assert_allclose(s.actions[0, :, 0], [0.02, 0.03, 0.04, 0.05])


def test_bootstrap_targets_stop_at_episode_ends():
    buffer = make(horizon=2, bootstrap=2)
    fill(buffer, [[".", ".", ".", "C"], [".", "T"], ["."] * 6])
    plain = window(buffer, 0)  # no end in 2 steps: bootstrap from o_2
    assert plain.bootstrap_steps.tolist() == [2] and plain.bootstrap_valid.tolist() == [1]
    assert plain.bootstrap_observations.tolist() == [[2.0, 2.0]]
    crash = window(buffer, 2)  # terminates at step 3: no bootstrap
    assert crash.bootstrap_steps.tolist() == [2] and crash.bootstrap_valid.tolist() == [0]
    truncated = window(buffer, 4)  # truncated at step 5: bootstrap from its final obs
    assert truncated.bootstrap_steps.tolist() == [2] and truncated.bootstrap_valid.tolist() == [1]
    assert truncated.bootstrap_observations.tolist() == [[5.5, 5.5]]
    assert truncated.rewards.tolist() == [[5, 6]]


def test_cut_episodes_end_windows_and_mask_value_targets():
    """A restart resets the env mid-episode: windows stop at the cut, values are masked."""
    buffer = make(horizon=3, bootstrap=3)
    fill(buffer, [["."] * 4])
    buffer.cut_episodes()
    fill(buffer, [["."] * 6], start=4)
    s = window(buffer, 2)
    assert s.masks.tolist() == [[1, 1, 0]] and s.rewards.tolist() == [[3, 4, 0]]
    assert s.value_masks.tolist() == [0.0]
    assert window(buffer, 4).value_masks.tolist() == [1.0]


def test_sampling_never_reaches_the_write_pointer():
    buffer = make(horizon=4, size=20)
    fill(buffer, [["."] * 10])
    with pytest.raises(ValueError, match="too few"):
        make().sample(4)
    for _ in range(50):
        s = buffer.sample(16)
        assert s.observations[:, 0].max() <= 10 - 4 - 1  # the window's last step is written
    fill(buffer, [["."] * 25], start=10)  # t = 10..34: positions 10..19, then 0..14
    assert buffer.full
    for _ in range(50):
        starts = buffer.sample(16).observations[:, 0]
        # Oldest data is t = 15 (position 15); the newest windows end before the pointer.
        assert starts.min() >= 15 and starts.max() <= 34 - 4


def test_missing_collision_key_is_a_clear_error():
    buffer = make()
    with pytest.raises(KeyError, match=r"info\['collision'\].*crashed"):
        buffer.add(
            np.zeros((1, 2)),
            np.zeros((1, 2)),
            np.zeros((1, 1)),
            np.zeros(1),
            np.array([False]),
            [{"crashed": False}],
        )


def _hallway_stream(steps: int, n_envs: int = 2):
    venv = VecTransposeImage(make_vec_env("GCGHallway-v0", n_envs=n_envs, seed=0))
    obs = venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        action = rng.uniform(-1, 1, (n_envs, 1)).astype(np.float32)
        next_obs, reward, done, infos = venv.step(action)
        real_next = next_obs.copy()
        for i, d in enumerate(done):
            if d:
                real_next[i] = infos[i]["terminal_observation"]
        yield obs, real_next, action, reward, done, infos
        obs = next_obs


def test_frames_are_stored_once_and_rebuilt_exactly():
    space = VecTransposeImage(make_vec_env("GCGHallway-v0", n_envs=2)).observation_space
    assert space.shape == (4, 36, 64)
    buffer = SequenceReplayBuffer(
        300, space, ACTIONS, device="cpu", n_envs=2, horizon=4, bootstrap_steps=4
    )
    assert buffer.dedup and buffer.observations.shape == (150, 2, 1, 36, 64)
    stored = []
    for obs, next_obs, action, reward, done, infos in _hallway_stream(200):
        buffer.add(obs, next_obs, action, reward, done, infos)
        stored.append(obs)
    # Positions 50..149 hold steps 50..149 (wrapped: steps 150..199 overwrote 0..49).
    t = np.arange(150)
    for env in (0, 1):
        rebuilt = buffer._observations(t, np.full(150, env))
        expected = np.stack(
            [stored[150 + i][env] if i < 50 else stored[i][env] for i in range(150)]
        )
        # The 3 oldest positions (just after the pointer) lost their older frames: skip them.
        keep = (t - buffer.pos) % 150 >= 3
        np.testing.assert_array_equal(rebuilt[keep], expected[keep])


def test_memory_of_a_million_image_transitions():
    space = spaces.Box(0, 255, (4, 36, 64), np.uint8)
    buffer = SequenceReplayBuffer(1_000_000, space, ACTIONS, device="cpu", horizon=16)
    assert buffer.nbytes <= 3e9
    assert buffer.observations.nbytes == 1_000_000 * 36 * 64  # one frame per transition
    print(f"10^6 transitions: {buffer.nbytes / 1e9:.2f} GB")


def test_non_sliding_stacks_are_rejected():
    space = spaces.Box(0, 255, (4, 6, 8), np.uint8)
    buffer = SequenceReplayBuffer(50, space, ACTIONS, device="cpu", horizon=2)
    rng = np.random.default_rng(0)
    first = rng.integers(0, 255, (1, 4, 6, 8), dtype=np.uint8)
    info = [{"collision": False}]
    buffer.add(first, first, np.zeros((1, 1)), np.zeros(1), np.array([False]), info)
    other = rng.integers(0, 255, (1, 4, 6, 8), dtype=np.uint8)
    with pytest.raises(ValueError, match="slide by 1 channel"):
        buffer.add(other, other, np.zeros((1, 1)), np.zeros(1), np.array([False]), info)
    plain = SequenceReplayBuffer(50, space, ACTIONS, device="cpu", horizon=2, dedup_frames=False)
    plain.add(first, first, np.zeros((1, 1)), np.zeros(1), np.array([False]), info)
    plain.add(other, other, np.zeros((1, 1)), np.zeros(1), np.array([False]), info)
    assert not plain.dedup


def test_non_repeated_start_stack_is_kept():
    """An episode that starts with distinct frames (e.g. VecFrameStack's zero padding is a
    repeat, but a custom env may differ) is rebuilt exactly."""
    space = spaces.Box(0, 255, (3, 2, 2), np.uint8)
    buffer = SequenceReplayBuffer(50, space, ACTIONS, device="cpu", horizon=1)
    frames = [np.full((1, 2, 2), v, np.uint8) for v in range(10)]
    obs = [np.concatenate(frames[i : i + 3])[None] for i in range(6)]  # [0,1,2], [1,2,3], ...
    for o in obs:
        buffer.add(o, o, np.zeros((1, 1)), np.zeros(1), np.array([False]), [{"collision": False}])
    rebuilt = buffer._observations(np.arange(4), np.zeros(4, dtype=np.int64))
    np.testing.assert_array_equal(rebuilt, np.concatenate(obs[:4]))


def test_discrete_actions_and_devices():
    buffer = SequenceReplayBuffer(50, VECTOR, spaces.Discrete(3), device="cpu", horizon=3)
    for t in range(10):
        buffer.add(
            np.zeros((1, 2)),
            np.zeros((1, 2)),
            np.array([[t % 3]]),
            np.zeros(1),
            np.array([t == 4]),
            [{"collision": t == 4}],
        )
    s = window(buffer, 3)
    assert s.actions.dtype == th.float32 and s.actions.shape == (1, 3, 1)
    assert s.actions[0, 0, 0].item() == 0 and s.actions[0, 1, 0].item() == 1
    assert s.actions[0, 2, 0].item() in (0, 1, 2)  # padding after the collision
    assert s.labels.tolist() == [[0, 1, 1]]
    assert gym.spaces.Discrete(3).contains(int(s.actions[0, 2, 0].item()))


def starts_of(batch) -> np.ndarray:
    return batch.observations[:, 0].numpy().astype(int)  # observation t is [t, t]


def test_collision_fraction_draws_windows_that_contain_a_collision():
    buffer = SequenceReplayBuffer(
        100, VECTOR, ACTIONS, device="cpu", horizon=6, collision_fraction=0.5
    )
    # t = 0..2 end in a truncation; t = 3, 4 crash (age 1 at the collision); t = 5..44 plain.
    fill(buffer, [[".", ".", "T"], [".", "C"], ["."] * 40])
    crash, rest = set(), set()
    for _ in range(100):
        batch = buffer.sample(32)
        starts = starts_of(batch)
        # The first 16 windows contain the collision at t = 4: they start at 3 or 4, not in the
        # previous episode (t = 0..2) although H - 1 = 5 steps before it would reach there.
        assert set(starts[:16]) <= {3, 4}
        assert (batch.labels[:16].sum(dim=1) > 0).all()
        crash |= set(starts[:16])
        rest |= set(starts[16:])
    assert crash == {3, 4}
    assert rest == set(range(39))  # the rest stay uniform over all valid starts


def test_collision_windows_never_reach_the_write_pointer():
    buffer = SequenceReplayBuffer(
        100, VECTOR, ACTIONS, device="cpu", horizon=4, collision_fraction=1.0
    )
    fill(buffer, [["."] * 10 + ["c", ".", "."]])  # a lifelong collision at t = 10, 13 steps
    starts = np.concatenate([starts_of(buffer.sample(32)) for _ in range(50)])
    # Windows of the collision start at 7..10; valid starts are 0..8 (13 - 4 - 1). Draws that
    # would start at 9 or 10 are drawn uniformly instead.
    assert starts.max() <= 8
    assert {7, 8} <= set(starts)
    assert np.mean((starts == 7) | (starts == 8)) > 0.5


def test_collision_fraction_without_collisions_samples_uniformly():
    buffer = SequenceReplayBuffer(
        100, VECTOR, ACTIONS, device="cpu", horizon=4, collision_fraction=1.0
    )
    fill(buffer, [["."] * 20])
    starts = np.concatenate([starts_of(buffer.sample(32)) for _ in range(20)])
    assert set(starts) == set(range(16))


@pytest.mark.parametrize("fraction", [-0.1, 1.5, float("nan"), True, "0.5", None])
def test_bad_collision_fraction_is_a_clear_error(fraction):
    with pytest.raises(ValueError, match=r"collision_fraction = .* must be a number in \[0, 1\]"):
        SequenceReplayBuffer(100, VECTOR, ACTIONS, device="cpu", collision_fraction=fraction)
