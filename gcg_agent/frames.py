"""Storage of one observation array of the replay buffer: each frame of a frame stack once.

Frame-stacked image observations (frames stacked in the channel axis, oldest first, as
GCGHallway-v0 or ``VecFrameStack`` produce them) store each frame once, so 10^6 transitions of
36 x 64 grayscale frames take 2.3 GB instead of 9.2 GB for the 4-frame stacks. Nobody has to say
that observations are stacks: the store keeps the channel counts ``c`` (divisors of the channel
count, below it) under which every observation so far continued the previous one of its episode
(``obs[:-c] == previous[c:]``), and stores the last ``c`` channels of each observation for the
smallest of them. When an observation rules that ``c`` out, what is stored is re-encoded exactly
for the next one left, or as full observations when none is left (single camera images, from
their second step on), and the store goes on: never an error, never wrong data.

Vectors and Discrete observations (one integer, SB3's shape ``(1,)``) are stored whole.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape, is_image_space

__all__ = ["FrameStore"]

#: Bytes of full observations rebuilt at a time when the storage is re-encoded.
_REENCODE_CHUNK_BYTES = 64 * 2**20


def repeats_last_frame(stack: np.ndarray, c: int) -> bool:
    """Whether a (C, H, W) stack is its last ``c``-channel frame repeated C / c times."""
    return all(
        np.array_equal(stack[j * c : (j + 1) * c], stack[-c:]) for j in range(len(stack) // c - 1)
    )


class FrameStore:
    """The stored observations of one Box or Discrete space (one key of a Dict space).

    :param space: the observation space (images channel-first, as SB3 stores them).
    :param age: the buffer's (size, n_envs) int64 array of steps since each stored
        observation's episode began; shared with the buffer, which writes it.
    :param dedup_frames: store each frame of frame-stacked images once (module docstring).
    """

    def __init__(self, space: spaces.Box | spaces.Discrete, age: np.ndarray, dedup_frames: bool):
        self.shape: tuple[int, ...] = get_obs_shape(space)  # type: ignore[assignment]
        self.age = age
        size, n_envs = age.shape
        channels = self.shape[0] if len(self.shape) == 3 else 0
        stackable = (
            dedup_frames
            and isinstance(space, spaces.Box)
            and is_image_space(space, check_channels=False)
            and len(self.shape) == 3
        )
        #: Frame sizes ``c`` (channels) that every observation so far is consistent with.
        self.frame_candidates = (
            tuple(c for c in range(1, channels) if channels % c == 0) if stackable else ()
        )
        self.dedup = bool(self.frame_candidates)
        #: Channels stored per transition: the smallest candidate, else the whole observation.
        self.frame_channels = self.frame_candidates[0] if self.dedup else channels
        self.n_frames = channels // self.frame_channels if self.dedup else 1
        store_shape = (self.frame_channels, *self.shape[1:]) if self.dedup else self.shape
        self.observations = np.zeros((size, n_envs, *store_shape), dtype=space.dtype)
        # Episode-start stacks that are not their first frame repeated, keyed by position then
        # env, so that overwriting a position drops its entries in O(1).
        self.start_stacks: dict[int, dict[int, np.ndarray]] = {}
        self._previous: np.ndarray | None = None

    def add(self, pos: int, obs: np.ndarray, ages: np.ndarray, full: bool) -> int:
        """Store ``obs`` (n_envs, *shape) at ``pos``; ``ages`` (n_envs,) are their steps since
        the episode began, ``full`` whether the buffer has wrapped around.

        :return: how many positions from ``pos`` on can no longer be rebuilt (their older
            frames were overwritten before a re-encoding of a full buffer); 0 almost always.
        """
        stale = self._check_frames(obs, ages, pos, full) if self.dedup else 0
        self.start_stacks.pop(pos, None)
        if self.dedup:  # still: the check may have switched to full observations
            c = self.frame_channels
            for i in range(len(obs)):
                if ages[i] == 0 and not repeats_last_frame(obs[i], c):
                    self.start_stacks.setdefault(pos, {})[i] = obs[i].copy()
            self.observations[pos] = obs[:, -c:]
            self._previous = obs.copy()
        else:
            self.observations[pos] = obs
        return stale

    def _check_frames(self, obs: np.ndarray, ages: np.ndarray, pos: int, full: bool) -> int:
        """Drop the frame sizes that ``obs`` (n_envs, C, H, W) rules out where it continues an
        episode (``ages`` above 0), and re-encode the storage if the one in use goes."""
        envs = [env for env in range(len(obs)) if ages[env] > 0]
        if not envs:
            return 0
        assert self._previous is not None
        previous = self._previous
        kept = tuple(
            c
            for c in self.frame_candidates
            if all(np.array_equal(obs[env, :-c], previous[env, c:]) for env in envs)
        )
        if kept == self.frame_candidates:
            return 0
        self.frame_candidates = kept
        if self.frame_channels in kept:
            return 0
        stale = self.n_frames - 1 if full else 0
        self._reencode(kept[0] if kept else None, self.observations.shape[0] if full else pos)
        return stale

    def _reencode(self, frame_channels: int | None, stored: int) -> None:
        """Store the last ``frame_channels`` channels per transition from now on (None: full
        observations), rebuilding the first ``stored`` positions exactly."""
        n, e = self.observations.shape[:2]
        channels = self.shape[0]
        c = channels if frame_channels is None else frame_channels
        k = channels // c
        observations = np.zeros((n, e, c, *self.shape[1:]), dtype=self.observations.dtype)
        start_stacks: dict[int, dict[int, np.ndarray]] = {}
        row_bytes = e * int(np.prod(self.shape)) * self.observations.itemsize
        chunk = max(_REENCODE_CHUNK_BYTES // row_bytes, 1)
        for lo in range(0, stored, chunk):
            t = np.arange(lo, min(lo + chunk, stored))
            env = np.tile(np.arange(e), len(t))
            full = self.get(np.repeat(t, e), env).reshape((len(t), e, *self.shape))
            observations[t] = full[:, :, -c:]
            if k > 1:
                for i, j in zip(*np.nonzero(self.age[t] == 0), strict=True):
                    if not repeats_last_frame(full[i, j], c):
                        start_stacks.setdefault(int(t[i]), {})[int(j)] = full[i, j].copy()
        self.observations, self.start_stacks = observations, start_stacks
        self.dedup, self.frame_channels, self.n_frames = k > 1, c, k
        if not self.dedup:
            self.frame_candidates, self._previous = (), None

    def get(self, t: np.ndarray, env: np.ndarray) -> np.ndarray:
        """Observations (B, *shape) at positions ``t`` (B,) of envs ``env`` (B,), rebuilt from
        their frames."""
        if not self.dedup:
            return self.observations[t, env]
        size = self.observations.shape[0]
        age = self.age[t, env]
        k, c = self.n_frames, self.frame_channels
        back = np.minimum(np.arange(k - 1, -1, -1)[None, :], age[:, None])  # (B, k)
        source = (t[:, None] - back) % size
        frames = self.observations[source, env[:, None]]  # (B, k, c, H, W)
        stacked = frames.reshape((len(t), k * c, *frames.shape[3:]))
        if self.start_stacks:
            for i in np.flatnonzero(age < k - 1):
                start = int(t[i] - age[i]) % size
                first = self.start_stacks.get(start, {}).get(int(env[i]))
                if first is not None:  # the episode began with a non-repeated stack
                    old = (k - 1 - int(age[i])) * c
                    stacked[i, :old] = first[c * int(age[i]) : c * (k - 1)]
        return stacked
