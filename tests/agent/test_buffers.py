"""SequenceReplayBuffer: windows, post-collision labels and masks against hand-computed cases."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.preprocessing import is_image_space_channels_first
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecFrameStack,
    VecNormalize,
    VecTransposeImage,
)

import gcg_envs  # noqa: F401
from gcg_agent.buffers import SequenceReplayBuffer, bootstrap_counts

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


# ---- frame stacking, detected from the data ---------------------------------------------------
INFO = [{"collision": False}]


def feed(buffer: SequenceReplayBuffer, observations: list[np.ndarray], ends=()) -> None:
    """Add observations of one env (each (C, H, W)); the steps in ``ends`` end their episode."""
    for i, o in enumerate(observations):
        end = np.array([i in ends])
        buffer.add(o[None], o[None], np.zeros((1, 1)), np.zeros(1), end, INFO)


def assert_rebuilds(buffer: SequenceReplayBuffer, added: list[np.ndarray]) -> None:
    """Every position a window or its bootstrap may read rebuilds the observation added there."""
    n = buffer.buffer_size
    count, first = buffer._valid_count()
    needed = max(buffer.horizon, buffer.bootstrap_steps)
    t = (first + np.arange(count + needed)) % n  # the valid starts, through the last write
    rebuilt = buffer._observations(t, np.zeros(len(t), dtype=np.int64))
    # Position p holds the latest added step i with i = p (mod n).
    latest = {i % n: i for i in range(len(added))}
    np.testing.assert_array_equal(rebuilt, np.stack([added[latest[int(p)]] for p in t]))


def as_sb3_stores_it(venv: VecEnv) -> VecEnv:
    """Channel-first, as SB3's off-policy algorithms wrap image envs before storing."""
    return (
        venv if is_image_space_channels_first(venv.observation_space) else VecTransposeImage(venv)
    )


def stacks(frames: list[np.ndarray], k: int, starts=(0,)) -> list[np.ndarray]:
    """VecFrameStack's observations of ``frames`` (each (c, H, W)): k frames, oldest first,
    zero padded at each episode start in ``starts``."""
    out, window = [], []
    for i, f in enumerate(frames):
        if i in starts:
            window = [np.zeros_like(f)] * (k - 1)
        window = [*window[-(k - 1) :], f]
        out.append(np.concatenate(window))
    return out


def test_single_camera_images_are_stored_whole():
    """SB3's FakeImageEnv: one RGB image per step, no stacking. From the second step on the
    buffer stores full observations; nothing raises and the first step is kept exactly."""
    rng = np.random.default_rng(0)
    space = spaces.Box(0, 255, (3, 6, 8), np.uint8)
    buffer = SequenceReplayBuffer(50, space, ACTIONS, device="cpu", horizon=2)
    assert buffer.dedup and buffer.observations.shape == (50, 1, 1, 6, 8)  # c = 1 until ruled out
    added = list(rng.integers(0, 256, (20, 3, 6, 8), dtype=np.uint8))
    feed(buffer, added, ends={9})
    assert not buffer.dedup and buffer.observations.shape == (50, 1, 3, 6, 8)
    assert buffer.frame_candidates == ()
    assert_rebuilds(buffer, added)


@pytest.mark.parametrize("channel_first", [True, False])
@pytest.mark.parametrize("n_channels", [1, 3, 4])
def test_fake_image_env_observations_are_stored_exactly(n_channels, channel_first):
    venv = as_sb3_stores_it(
        DummyVecEnv(
            [
                lambda: FakeImageEnv(
                    screen_height=16,
                    screen_width=20,
                    n_channels=n_channels,
                    channel_first=channel_first,
                )
            ]
        )
    )
    buffer = SequenceReplayBuffer(30, venv.observation_space, ACTIONS, device="cpu", horizon=2)
    obs, added = venv.reset(), []
    for _ in range(45):  # episodes of 10 steps; the buffer wraps
        next_obs, _, done, infos = venv.step(np.array([0]))
        infos = [{**info, "collision": False} for info in infos]
        buffer.add(obs, next_obs, np.zeros((1, 1)), np.zeros(1), done, infos)
        added.append(obs[0])
        obs = next_obs
    assert buffer.observations.shape == (30, 1, n_channels, 16, 20)
    assert_rebuilds(buffer, added)


@pytest.mark.parametrize("frame_channels", [1, 3])
def test_vec_frame_stack_stores_each_frame_once(frame_channels):
    """VecFrameStack(n_stack=4) over grayscale or RGB frames: c detected, frames stored once."""
    env = lambda: FakeImageEnv(screen_height=16, screen_width=20, n_channels=frame_channels)  # noqa: E731
    venv = as_sb3_stores_it(VecFrameStack(DummyVecEnv([env]), n_stack=4))
    assert venv.observation_space.shape == (4 * frame_channels, 16, 20)
    buffer = SequenceReplayBuffer(30, venv.observation_space, ACTIONS, device="cpu", horizon=3)
    obs, added = venv.reset(), []
    for _ in range(45):
        next_obs, _, done, infos = venv.step(np.array([0]))
        infos = [{**info, "collision": False} for info in infos]
        buffer.add(obs, next_obs, np.zeros((1, 1)), np.zeros(1), done, infos)
        added.append(obs[0])
        obs = next_obs
    assert buffer.dedup and buffer.frame_channels == frame_channels
    assert buffer.observations.shape == (30, 1, frame_channels, 16, 20)
    assert_rebuilds(buffer, added)


def test_ambiguous_first_frames_re_encode_to_the_true_frame_size():
    """RGB stacks whose first frames are black slide by 1 channel as well as by 3: the buffer
    starts with c = 1, and re-encodes to c = 3 when a coloured frame rules 1 out."""
    rng = np.random.default_rng(1)
    frames = [np.zeros((3, 4, 5), np.uint8)] * 4
    frames += list(rng.integers(0, 256, (30, 3, 4, 5), dtype=np.uint8))
    added = stacks(frames, 4, starts=(0, 20))
    buffer = SequenceReplayBuffer(100, spaces.Box(0, 255, (12, 4, 5), np.uint8), ACTIONS, "cpu")
    feed(buffer, added[:4])
    assert buffer.frame_channels == 1 and buffer.frame_candidates == (1, 2, 3, 4, 6)
    feed(buffer, added[4:], ends={15})  # step 19 ends the episode; step 20 starts one
    assert buffer.frame_channels == 3 and buffer.frame_candidates == (3,)
    assert buffer.observations.shape == (100, 1, 3, 4, 5)
    buffer.horizon = 1
    assert_rebuilds(buffer, added)


def test_stack_that_stops_sliding_after_the_buffer_wrapped():
    """A stack that slides for 40 steps, then an observation that does not continue it: the
    wrapped buffer is re-encoded as full observations, the positions whose older frames were
    overwritten are never sampled, and everything sampled is what was added."""
    rng = np.random.default_rng(2)
    sliding = stacks(list(rng.integers(0, 256, (40, 1, 3, 4), dtype=np.uint8)), 4)
    jumps = list(rng.integers(0, 256, (6, 4, 3, 4), dtype=np.uint8))
    space = spaces.Box(0, 255, (4, 3, 4), np.uint8)
    buffer = SequenceReplayBuffer(25, space, ACTIONS, device="cpu", horizon=2, bootstrap_steps=2)
    feed(buffer, sliding)
    assert buffer.full and buffer.dedup
    for i, jump in enumerate(jumps):
        feed(buffer, [jump])
        assert not buffer.dedup and buffer.observations.shape == (25, 1, 4, 3, 4)
        # 3 positions lost frames at the re-encoding; each write overwrites one of them.
        assert buffer._valid_count() == (25 - 2 - max(2 - i, 0), buffer.pos + max(2 - i, 0))
        assert_rebuilds(buffer, sliding + jumps[: i + 1])
    allowed = (sliding + jumps)[21:44]  # valid starts: positions 21.., steps 21..43
    for start in buffer.sample(64).observations.numpy():
        assert any(np.array_equal(start, o) for o in allowed)


def test_two_envs_keep_frames_while_both_slide():
    """A frame size survives only if every env's observation continues its stack."""
    rng = np.random.default_rng(3)
    space = spaces.Box(0, 255, (2, 3, 4), np.uint8)
    buffer = SequenceReplayBuffer(40, space, ACTIONS, device="cpu", n_envs=2, horizon=2)
    a = stacks(list(rng.integers(0, 256, (12, 1, 3, 4), dtype=np.uint8)), 2)
    b = stacks(list(rng.integers(0, 256, (12, 1, 3, 4), dtype=np.uint8)), 2, starts=(0, 5))
    b[8] = rng.integers(0, 256, (2, 3, 4), dtype=np.uint8)  # env 1 stops sliding at step 8
    for i in range(12):
        obs = np.stack([a[i], b[i]])
        buffer.add(obs, obs, np.zeros((2, 1)), np.zeros(2), np.array([False, i == 4]), INFO * 2)
        assert buffer.dedup == (i < 8)
    t = np.arange(12)
    for env, added in enumerate((a, b)):
        rebuilt = buffer._observations(t, np.full(12, env))
        np.testing.assert_array_equal(rebuilt, np.stack(added))


def test_re_encoding_a_wrapped_buffer_of_two_envs():
    """Env 0 slides by 1 and by 2 channels until step 8 rules 1 out; env 1 starts an episode at
    every step, stored as start stacks (not a frame repeated). The wrapped buffer re-encodes to
    2-channel frames with both envs' data intact, and the start stack that step 8 overwrote
    (step 2's, env 1) does not outlive it."""
    space = spaces.Box(0, 255, (4, 1, 1), np.uint8)
    buffer = SequenceReplayBuffer(12, space, ACTIONS, device="cpu", n_envs=2, horizon=1)

    def stack(*channels: int) -> np.ndarray:
        return np.array(channels, np.uint8).reshape((4, 1, 1))

    env0 = [stack(0, 0, 0, 0)] * 8 + [stack(0, 0, 7, 7), stack(7, 7, 8, 8), stack(8, 8, 9, 9)]
    env0 += [stack(9, 9, 10, 10), stack(10, 10, 11, 11)]
    env1 = [stack(100 + i, 1, 1, 1) for i in range(8)] + [stack(i, i, i, i) for i in range(5)]
    for a, b in zip(env0, env1, strict=True):
        obs = np.stack([a, b])
        buffer.add(obs, obs, np.zeros((2, 1)), np.zeros(2), np.array([False, True]), INFO * 2)
    assert buffer.frame_channels == 2 and buffer.frame_candidates == (2,)
    t = np.arange(6)  # positions 0..5 hold steps 12, 7, 8, .., 11
    for env, added in enumerate((env0, env1)):
        rebuilt = buffer._observations(t, np.full(6, env))
        expected = np.stack([added[12], *added[7:12]])
        # Env 0's step 7 (position 1) lost its older frame to step 12; env 1 starts there.
        keep = t != 1 if env == 0 else t >= 0
        np.testing.assert_array_equal(rebuilt[keep], expected[keep])


def test_detection_goes_on_after_a_pickle_round_trip():
    """save_replay_buffer pickles the buffer mid-detection; the loaded one goes on detecting."""
    rng = np.random.default_rng(4)
    frames = [np.zeros((3, 4, 5), np.uint8)] * 3
    added = stacks(frames + list(rng.integers(0, 256, (10, 3, 4, 5), dtype=np.uint8)), 2)
    buffer = SequenceReplayBuffer(50, spaces.Box(0, 255, (6, 4, 5), np.uint8), ACTIONS, "cpu")
    feed(buffer, added[:3])
    assert buffer.frame_channels == 1 and buffer.frame_candidates == (1, 2, 3)
    loaded = pickle.loads(pickle.dumps(buffer))
    feed(loaded, added[3:])
    assert loaded.frame_channels == 3 and loaded.observations.shape == (50, 1, 3, 4, 5)
    loaded.horizon = 1
    assert_rebuilds(loaded, added)


def test_dedup_frames_false_stores_full_stacks():
    space = VecTransposeImage(make_vec_env("GCGHallway-v0", n_envs=1)).observation_space
    buffer = SequenceReplayBuffer(50, space, ACTIONS, device="cpu", dedup_frames=False)
    assert not buffer.dedup and buffer.observations.shape == (50, 1, 4, 36, 64)


def test_vector_observations_are_not_frames():
    buffer = make()
    assert not buffer.dedup and buffer.observations.shape == (100, 1, 2)


def test_sampling_with_vec_normalize_is_a_clear_error():
    buffer = make()
    fill(buffer, [["."] * 10])
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1))
    with pytest.raises(ValueError, match="does not support VecNormalize"):
        buffer.sample(4, env=venv)


def test_bootstrap_counts_are_poisson_one():
    counts = bootstrap_counts(np.random.default_rng(0), (100_000,), 3)
    assert counts.shape == (100_000, 3) and counts.dtype == np.uint8
    assert abs(counts.mean() - 1) < 0.02 and abs(np.mean(counts == 0) - np.exp(-1)) < 0.01
