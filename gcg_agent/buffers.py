"""Sequence replay buffer for GCG: H-step windows with post-collision labels and masks.

Each stored transition keeps the action, the reward, the collision label read from
``info[collision_key]`` and how the episode went on (terminated, truncated). A sample is a window
that starts at a stored observation ``o_t`` and holds the next ``horizon`` actions and labels:

* Labels are 1 from a collision on (post-collision padding: a crashed car stays crashed, and the
  steps after the collision carry label 1, mask 1, whatever the actions).
* After an episode end that is not a collision (a time-limit truncation, or a termination for
  another reason) the remaining steps are masked out (mask 0): nothing is known about them.
* Windows never read across an episode end or the write pointer: padded steps get random actions
  drawn from the action space, and windows that would need data not yet written are not sampled.

For value presets a window also returns the rewards and the observation to bootstrap from after
``bootstrap_steps`` steps (or fewer, at a truncation), like SB3's ``NStepReplayBuffer``.

Memory: frame-stacked image observations (frames stacked in the channel axis, oldest first, as
GCGHallway-v0 or ``VecFrameStack`` produce them) store each frame once, so 10^6 transitions of
36 x 64 grayscale frames take 2.3 GB instead of 9.2 GB for the 4-frame stacks. Nobody has to say
that observations are stacks: the buffer keeps the channel counts ``c`` (divisors of the channel
count, below it) under which every observation so far continued the previous one of its episode
(``obs[:-c] == previous[c:]``), and stores the last ``c`` channels of each observation for the
smallest of them. When an observation rules that ``c`` out, what is stored is re-encoded exactly
for the next one left, or as full observations when none is left (single camera images, from
their second step on), and the buffer goes on: never an error, never wrong data.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import get_action_dim, is_image_space
from stable_baselines3.common.vec_env import VecNormalize

__all__ = ["SequenceReplayBuffer", "SequenceSamples", "bootstrap_counts"]

#: Bytes of full observations rebuilt at a time when the storage is re-encoded.
_REENCODE_CHUNK_BYTES = 64 * 2**20


def bootstrap_counts(rng: np.random.Generator, shape: tuple[int, ...], members: int) -> np.ndarray:
    """Poisson(1) counts of shape ``shape + (members,)``, uint8: how often each member's
    bootstrap resample holds each transition (about 37% of them not at all)."""
    return np.minimum(rng.poisson(1.0, size=(*shape, members)), 255).astype(np.uint8)


def _repeats_last_frame(stack: np.ndarray, c: int) -> bool:
    """Whether a (C, H, W) stack is its last ``c``-channel frame repeated C / c times."""
    return all(
        np.array_equal(stack[j * c : (j + 1) * c], stack[-c:]) for j in range(len(stack) // c - 1)
    )


class SequenceSamples(NamedTuple):
    """A batch of H-step windows (torch tensors on the buffer's device).

    :param observations: ``o_t``, shape (B, *obs_shape), the stored dtype (uint8 for images).
    :param actions: ``a_t .. a_{t+H-1}``, shape (B, H, action_dim) float32 (discrete: indices).
    :param labels: collision labels, shape (B, H) float32, 1 from a collision on.
    :param masks: 1 where a label is defined, shape (B, H) float32.
    :param rewards: ``r_t .. r_{t+L-1}``, shape (B, L) float32 with L = max(H, N), 0 after the
        episode end.
    :param bootstrap_observations: ``o_{t+n}`` to bootstrap a value from, (B, *obs_shape).
    :param bootstrap_steps: ``n``, the rewards summed before bootstrapping, shape (B,) int64.
    :param bootstrap_valid: 1 unless the episode terminated within those ``n`` steps, (B,).
    :param value_masks: 1 where the value target is known, (B,): 0 only for windows cut by a
        training restart (the env was reset mid-episode, so the next observation is unknown).
    :param member_weights: the window's bootstrap counts per ensemble member, (B, members)
        float32 (None without an ensemble).
    """

    observations: th.Tensor
    actions: th.Tensor
    labels: th.Tensor
    masks: th.Tensor
    rewards: th.Tensor
    bootstrap_observations: th.Tensor | None
    bootstrap_steps: th.Tensor | None
    bootstrap_valid: th.Tensor | None
    value_masks: th.Tensor | None
    member_weights: th.Tensor | None = None


class SequenceReplayBuffer(ReplayBuffer):
    """Replay buffer of transitions sampled as H-step windows (see the module docstring).

    It derives from SB3's ``ReplayBuffer`` so that ``save_replay_buffer`` and
    ``load_replay_buffer`` work, but stores its own arrays.

    :param buffer_size: capacity in transitions (over all envs, as in SB3).
    :param observation_space: observation space (images channel-first, as SB3 stores them).
    :param action_space: ``Box`` or ``Discrete`` action space.
    :param device: where samples are put.
    :param n_envs: number of parallel envs.
    :param optimize_memory_usage: not supported (frames are de-duplicated instead).
    :param handle_timeout_termination: treat ``info["TimeLimit.truncated"]`` as a truncation
        (masked) rather than a termination.
    :param horizon: H, the window length.
    :param bootstrap_steps: N for value presets (0: no bootstrap data is returned).
    :param collision_key: the info key holding the collision label, e.g. ``"crashed"``.
    :param dedup_frames: store each frame of frame-stacked image observations once, the stacking
        detected from the data (see the module docstring); False stores full observations.
    :param ensemble_size: members of a bootstrap ensemble; above 1 every transition stores one
        Poisson(1) count per member (:func:`bootstrap_counts`), returned as ``member_weights`` of
        the windows that start there.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        horizon: int = 16,
        bootstrap_steps: int = 0,
        collision_key: str = "collision",
        dedup_frames: bool = True,
        ensemble_size: int = 1,
    ) -> None:
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(f"GCG needs a Box observation space, got {observation_space}")
        if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"GCG needs a Box or Discrete action space, got {action_space}")
        if optimize_memory_usage:
            raise ValueError(
                "optimize_memory_usage=True is not supported by SequenceReplayBuffer: it already "
                "stores each image frame once (dedup_frames=True)"
            )
        if horizon < 1 or bootstrap_steps < 0:
            raise ValueError(
                f"horizon = {horizon} must be >= 1 and bootstrap_steps = {bootstrap_steps} >= 0"
            )
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs)
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.horizon, self.bootstrap_steps = horizon, bootstrap_steps
        self.collision_key = collision_key
        self.action_dim = get_action_dim(action_space)

        shape = self.obs_shape
        channels = shape[0] if len(shape) == 3 else 0
        stackable = (
            dedup_frames
            and is_image_space(observation_space, check_channels=False)
            and len(shape) == 3
        )
        #: Frame sizes ``c`` (channels) that every observation so far is consistent with.
        self.frame_candidates = (
            tuple(c for c in range(1, channels) if channels % c == 0) if stackable else ()
        )
        self.dedup = bool(self.frame_candidates)
        #: Channels stored per transition: the smallest candidate, else the whole observation.
        self.frame_channels = self.frame_candidates[0] if self.dedup else channels
        self.n_frames = channels // self.frame_channels if self.dedup else 1
        n, e = self.buffer_size, n_envs
        store_shape = (self.frame_channels, *shape[1:]) if self.dedup else shape
        self.observations = np.zeros((n, e, *store_shape), dtype=observation_space.dtype)
        self.actions = np.zeros((n, e, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros((n, e), dtype=np.float32)
        self.collisions = np.zeros((n, e), dtype=bool)
        self.terminated = np.zeros((n, e), dtype=bool)
        self.ends = np.zeros((n, e), dtype=bool)
        self.age = np.zeros((n, e), dtype=np.int64)  # steps since the episode's first obs
        self.ensemble_size = ensemble_size
        self.member_counts = np.zeros((n, e, ensemble_size if ensemble_size > 1 else 0), np.uint8)
        # Seeded from numpy's global stream, which SB3 seeds; saved with the buffer. Without an
        # ensemble nothing is drawn, so the global stream is the same as without this feature.
        self._bootstrap_rng = (
            np.random.default_rng(np.random.randint(2**31)) if ensemble_size > 1 else None
        )
        # Sparse full observations, keyed by position then env, so that overwriting a position
        # drops its entries in O(1): next observations at truncations, and episode-start stacks
        # that are not the first frame repeated.
        self.final_observations: dict[int, dict[int, np.ndarray]] = {}
        self.start_stacks: dict[int, dict[int, np.ndarray]] = {}
        self._episode_age = np.zeros(e, dtype=np.int64)
        self._previous_obs: np.ndarray | None = None
        # Positions from the write pointer on that a re-encoding of a full buffer could not
        # rebuild (their older frames were overwritten); never sampled, they age out as written.
        self._stale = 0
        # SB3's ReplayBuffer API exposes these; they alias the arrays above.
        self.dones, self.timeouts = self.ends, np.zeros((1, e), dtype=np.float32)

    # ---- writing ---------------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays (the sparse episode-start and truncation stacks excluded)."""
        arrays = (
            self.observations,
            self.actions,
            self.rewards,
            self.collisions,
            self.terminated,
            self.ends,
            self.age,
            self.member_counts,
        )
        return sum(a.nbytes for a in arrays)

    def _labels(self, infos: list[dict[str, Any]]) -> np.ndarray:
        try:
            return np.array([bool(info[self.collision_key]) for info in infos])
        except KeyError:
            keys = sorted(infos[0]) if infos else []
            raise KeyError(
                f"GCG reads the collision label from info[{self.collision_key!r}], but the env's "
                f"info has only the keys {keys}; pass collision_key=... naming the key that "
                "reports collisions (highway-env: 'crashed')"
            ) from None

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store one step of every env (SB3's ``ReplayBuffer.add`` signature)."""
        obs = np.asarray(obs).reshape((self.n_envs, *self.obs_shape))
        labels = self._labels(infos)
        pos, ages = self.pos, self._episode_age
        if self.dedup:  # first: a re-encoding rebuilds the sparse stacks too
            self._check_frames(obs, ages)
        self.final_observations.pop(pos, None)
        self.start_stacks.pop(pos, None)
        if self.dedup:  # still: the check may have switched to full observations
            c = self.frame_channels
            for i in range(self.n_envs):
                if ages[i] == 0 and not _repeats_last_frame(obs[i], c):
                    self.start_stacks.setdefault(pos, {})[i] = obs[i].copy()
            self.observations[pos] = obs[:, -c:]
            self._previous_obs = obs.copy()
        else:
            self.observations[pos] = obs
        self.actions[pos] = np.asarray(action).reshape((self.n_envs, self.action_dim))
        self.rewards[pos] = np.asarray(reward).reshape(self.n_envs)
        self.collisions[pos] = labels
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        timeout = np.array([info.get("TimeLimit.truncated", False) for info in infos], dtype=bool)
        if not self.handle_timeout_termination:
            timeout[:] = False
        self.ends[pos] = done
        self.terminated[pos] = done & ~timeout
        self.age[pos] = ages
        if self._bootstrap_rng is not None:
            self.member_counts[pos] = bootstrap_counts(
                self._bootstrap_rng, (self.n_envs,), self.ensemble_size
            )
        next_obs = np.asarray(next_obs).reshape((self.n_envs, *self.obs_shape))
        for env in np.flatnonzero(done & timeout):
            self.final_observations.setdefault(pos, {})[int(env)] = next_obs[env].copy()
        self._episode_age = np.where(done, 0, ages + 1)
        self._stale = max(self._stale - 1, 0)
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def _check_frames(self, obs: np.ndarray, ages: np.ndarray) -> None:
        """Drop the frame sizes that ``obs`` (n_envs, C, H, W) rules out where it continues an
        episode (``ages`` (n_envs,) above 0), and re-encode the storage if the one in use goes."""
        envs = [env for env in range(self.n_envs) if ages[env] > 0]
        if not envs:
            return
        assert self._previous_obs is not None
        previous = self._previous_obs
        kept = tuple(
            c
            for c in self.frame_candidates
            if all(np.array_equal(obs[env, :-c], previous[env, c:]) for env in envs)
        )
        if kept != self.frame_candidates:
            self.frame_candidates = kept
            if self.frame_channels not in kept:
                self._reencode(kept[0] if kept else None)

    def _reencode(self, frame_channels: int | None) -> None:
        """Store the last ``frame_channels`` channels per transition from now on (None: full
        observations), rebuilding what is stored exactly; called before the write at ``pos``."""
        n, e = self.buffer_size, self.n_envs
        channels = self.obs_shape[0]
        c = channels if frame_channels is None else frame_channels
        k = channels // c
        stored = n if self.full else self.pos
        if self.full:  # the oldest n_frames - 1 positions lost older frames: keep them unused
            self._stale = max(self._stale, self.n_frames - 1)
        observations = np.zeros((n, e, c, *self.obs_shape[1:]), dtype=self.observations.dtype)
        start_stacks: dict[int, dict[int, np.ndarray]] = {}
        row_bytes = e * int(np.prod(self.obs_shape)) * self.observations.itemsize
        chunk = max(_REENCODE_CHUNK_BYTES // row_bytes, 1)
        for lo in range(0, stored, chunk):
            t = np.arange(lo, min(lo + chunk, stored))
            env = np.tile(np.arange(e), len(t))
            full = self._observations(np.repeat(t, e), env).reshape((len(t), e, *self.obs_shape))
            observations[t] = full[:, :, -c:]
            if k > 1:
                for i, j in zip(*np.nonzero(self.age[t] == 0), strict=True):
                    if not _repeats_last_frame(full[i, j], c):
                        start_stacks.setdefault(int(t[i]), {})[int(j)] = full[i, j].copy()
        self.observations, self.start_stacks = observations, start_stacks
        self.dedup, self.frame_channels, self.n_frames = k > 1, c, k
        if not self.dedup:
            self.frame_candidates, self._previous_obs = (), None

    # ---- reading ---------------------------------------------------------------------------
    def _observations(self, t: np.ndarray, env: np.ndarray) -> np.ndarray:
        """Observations at positions ``t`` (B,) of envs ``env`` (B,), rebuilt from frames."""
        if not self.dedup:
            return self.observations[t, env]
        age = self.age[t, env]
        k, c = self.n_frames, self.frame_channels
        back = np.minimum(np.arange(k - 1, -1, -1)[None, :], age[:, None])  # (B, k)
        source = (t[:, None] - back) % self.buffer_size
        frames = self.observations[source, env[:, None]]  # (B, k, c, H, W)
        stacked = frames.reshape((len(t), k * c, *frames.shape[3:]))
        if self.start_stacks:
            for i in np.flatnonzero(age < k - 1):
                start = int(t[i] - age[i]) % self.buffer_size
                first = self.start_stacks.get(start, {}).get(int(env[i]))
                if first is not None:  # the episode began with a non-repeated stack
                    old = (k - 1 - int(age[i])) * c
                    stacked[i, :old] = first[c * int(age[i]) : c * (k - 1)]
        return stacked

    def _valid_count(self) -> tuple[int, int]:
        """Number of valid window starts and the offset of the first one."""
        needed = max(self.horizon, self.bootstrap_steps)
        if self.full:
            skip = max(self.n_frames - 1, self._stale)
            return self.buffer_size - needed - skip, self.pos + skip
        return self.pos - needed, 0

    def can_sample(self) -> bool:
        """Whether enough steps are stored for at least one full window per env."""
        return self._valid_count()[0] > 0

    def sample(  # type: ignore[override]
        self, batch_size: int, env: VecNormalize | None = None
    ) -> SequenceSamples:
        """Uniformly sample ``batch_size`` windows (``env`` is not supported: pass None)."""
        if env is not None:
            raise ValueError(
                "SequenceReplayBuffer does not support VecNormalize: sample(env=...) would "
                "normalize the stored observations with statistics that differ from those the "
                "planner saw; pass env=None (GCG refuses VecNormalize envs)"
            )
        count, first = self._valid_count()
        if count <= 0:
            raise ValueError(
                f"the buffer holds {self.size()} steps per env, too few for windows of "
                f"{max(self.horizon, self.bootstrap_steps)} steps; set learning_starts higher"
            )
        t = (first + np.random.randint(0, count, size=batch_size)) % self.buffer_size
        env_index = np.random.randint(0, self.n_envs, size=batch_size)
        return self._get_samples(t, env_index)

    def _random_actions(self, shape: tuple[int, ...]) -> np.ndarray:
        if isinstance(self.action_space, spaces.Discrete):
            n = int(self.action_space.n)
            return np.random.randint(0, n, size=(*shape, 1)).astype(np.float32)
        return np.random.uniform(-1.0, 1.0, size=(*shape, self.action_dim)).astype(np.float32)

    def _get_samples(  # type: ignore[override]
        self, t: np.ndarray, env: np.ndarray
    ) -> SequenceSamples:
        h, n = self.horizon, self.buffer_size
        steps = (t[:, None] + np.arange(max(h, self.bootstrap_steps))[None, :]) % n
        e = env[:, None]
        ends, collisions = self.ends[steps, e], self.collisions[steps, e]
        # The label window stops at the first collision or episode end (inclusive).
        stop = ends | collisions
        before = (np.cumsum(stop, axis=1) - stop) > 0  # a stop happened at an earlier step
        inside = ~before
        first = np.argmax(stop, axis=1)
        crashed = stop.any(axis=1) & collisions[np.arange(len(t)), first]
        after_crash = before & crashed[:, None]
        labels = np.where(inside, collisions, after_crash)[:, :h]
        masks = (inside | after_crash)[:, :h]
        actions = self.actions[steps[:, :h], e]
        actions = np.where(inside[:, :h, None], actions, self._random_actions(actions.shape[:2]))
        # Rewards stop at episode ends only: a collision in lifelong mode does not end returns.
        before_end = (np.cumsum(ends, axis=1) - ends) > 0
        rewards = np.where(before_end, 0.0, self.rewards[steps, e])
        # Observations keep their stored dtype (uint8 images); the rest become float32.
        observations = th.as_tensor(self._observations(t, env), device=self.device)
        floats = [
            self.to_torch(np.asarray(x, dtype=np.float32))
            for x in (actions, labels, masks, rewards)
        ]
        boot: list[th.Tensor | None] = [None, None, None, None]
        if self.bootstrap_steps:
            boot = self._bootstrap(t, env, steps)
        weights = None
        if self.ensemble_size > 1:
            weights = self.to_torch(self.member_counts[t, env].astype(np.float32))
        return SequenceSamples(
            observations=observations,
            actions=floats[0],
            labels=floats[1],
            masks=floats[2],
            rewards=floats[3],
            bootstrap_observations=boot[0],
            bootstrap_steps=boot[1],
            bootstrap_valid=boot[2],
            value_masks=boot[3],
            member_weights=weights,
        )

    def _bootstrap(
        self, t: np.ndarray, env: np.ndarray, steps: np.ndarray
    ) -> list[th.Tensor | None]:
        """Rewards-then-bootstrap data of N-step returns that stop at episode ends only."""
        big_n = self.bootstrap_steps
        e = env[:, None]
        ends = self.ends[steps[:, :big_n], e]
        has_end = ends.any(axis=1)
        first_end = np.argmax(ends, axis=1)
        count = np.where(has_end, first_end + 1, big_n)  # rewards before bootstrapping
        end_pos = steps[np.arange(len(t)), first_end]
        terminated = has_end & self.terminated[end_pos, env]
        boot_t = (t + count) % self.buffer_size
        observations = self._observations(boot_t, env)
        known = np.ones(len(t), dtype=np.float32)
        for i in np.flatnonzero(has_end & ~terminated):  # truncated: the stored final obs
            final = self.final_observations.get(int(end_pos[i]), {}).get(int(env[i]))
            if final is None:  # cut by cut_episodes(): no next observation
                known[i] = 0.0
            else:
                observations[i] = final
        return [
            th.as_tensor(observations, device=self.device),
            th.as_tensor(count, device=self.device),
            th.as_tensor((~terminated).astype(np.float32), device=self.device),
            th.as_tensor(known, device=self.device),
        ]

    def cut_episodes(self) -> None:
        """End every episode in progress at its last stored step (the env is being reset).

        Windows never read past the cut; its label steps are masked like a truncation and value
        targets that would bootstrap across it are masked (``value_masks``).
        """
        if self.size() == 0:
            return
        last = (self.pos - 1) % self.buffer_size
        running = self._episode_age > 0
        self.ends[last, running] = True
        self.terminated[last, running] = False
        self._episode_age[:] = 0
