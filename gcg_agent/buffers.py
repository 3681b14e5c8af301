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

Observations: a Box (images or vectors), a Discrete space (SB3 one-hot encodes it when the
policy reads it) or a Dict of those (``MultiInputPolicy``). Each array is a
:class:`~gcg_agent.frames.FrameStore`: frame-stacked images store each frame once, found from
the data, so 10^6 transitions of 36 x 64 grayscale 4-frame stacks take 2.3 GB instead of 9.2 GB.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.vec_env import VecNormalize

from gcg_agent.frames import FrameStore

__all__ = ["Observations", "SequenceReplayBuffer", "SequenceSamples", "bootstrap_counts"]

#: Observations as numpy arrays: one array, or one per key of a Dict space.
Observations = np.ndarray | dict[str, np.ndarray]


def bootstrap_counts(rng: np.random.Generator, shape: tuple[int, ...], members: int) -> np.ndarray:
    """Poisson(1) counts of shape ``shape + (members,)``, uint8: how often each member's
    bootstrap resample holds each transition (about 37% of them not at all)."""
    return np.minimum(rng.poisson(1.0, size=(*shape, members)), 255).astype(np.uint8)


class SequenceSamples(NamedTuple):
    """A batch of H-step windows (torch tensors on the buffer's device).

    :param observations: ``o_t``, shape (B, *obs_shape), the stored dtype (uint8 for images);
        for a Dict space a dict of such tensors, one per key.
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

    observations: PyTorchObs
    actions: th.Tensor
    labels: th.Tensor
    masks: th.Tensor
    rewards: th.Tensor
    bootstrap_observations: PyTorchObs | None
    bootstrap_steps: th.Tensor | None
    bootstrap_valid: th.Tensor | None
    value_masks: th.Tensor | None
    member_weights: th.Tensor | None = None


class SequenceReplayBuffer(ReplayBuffer):
    """Replay buffer of transitions sampled as H-step windows (see the module docstring).

    It derives from SB3's ``ReplayBuffer`` so that ``save_replay_buffer`` and
    ``load_replay_buffer`` work, but stores its own arrays.

    :param buffer_size: capacity in transitions (over all envs, as in SB3).
    :param observation_space: ``Box``, ``Discrete`` or a ``Dict`` of those (images
        channel-first, as SB3 stores them).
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
        _check_observation_space(observation_space)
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

        n, e = self.buffer_size, n_envs
        self.age = np.zeros((n, e), dtype=np.int64)  # steps since the episode's first obs
        #: One store per key of a Dict space; the key None for any other space.
        self.stores: dict[str | None, FrameStore] = {
            key: FrameStore(space, self.age, dedup_frames)
            for key, space in _keyed(observation_space).items()
        }
        self.actions = np.zeros((n, e, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros((n, e), dtype=np.float32)
        self.collisions = np.zeros((n, e), dtype=bool)
        self.terminated = np.zeros((n, e), dtype=bool)
        self.ends = np.zeros((n, e), dtype=bool)
        self.ensemble_size = ensemble_size
        self.member_counts = np.zeros((n, e, ensemble_size if ensemble_size > 1 else 0), np.uint8)
        # Seeded from numpy's global stream, which SB3 seeds; saved with the buffer. Without an
        # ensemble nothing is drawn, so the global stream is the same as without this feature.
        self._bootstrap_rng = (
            np.random.default_rng(np.random.randint(2**31)) if ensemble_size > 1 else None
        )
        # Next observations at truncations, keyed by position then env, so that overwriting a
        # position drops its entries in O(1).
        self.final_observations: dict[int, dict[int, Observations]] = {}
        self._episode_age = np.zeros(e, dtype=np.int64)
        # Positions from the write pointer on that a re-encoding of a full buffer could not
        # rebuild (their older frames were overwritten); never sampled, they age out as written.
        self._stale = 0
        # SB3's ReplayBuffer API exposes these; they alias the arrays above.
        self.dones, self.timeouts = self.ends, np.zeros((1, e), dtype=np.float32)

    # ---- the stores ------------------------------------------------------------------------
    @property
    def _store(self) -> FrameStore:
        """The one store of a Box or Discrete space."""
        if None not in self.stores:
            raise AttributeError(
                "a Dict observation space has one store per key: use buffer.stores[key]"
            )
        return self.stores[None]

    @property
    def observations(self) -> Observations:  # type: ignore[override]
        """The stored arrays (n, n_envs, *stored_shape): frames of frame stacks, else whole
        observations; a dict of them for a Dict space."""
        if None in self.stores:
            return self.stores[None].observations
        return {str(key): store.observations for key, store in self.stores.items()}

    @property
    def dedup(self) -> bool:
        """Whether frame stacks are stored once per frame (Box and Discrete spaces)."""
        return self._store.dedup

    @property
    def frame_channels(self) -> int:
        """Channels stored per transition (Box and Discrete spaces)."""
        return self._store.frame_channels

    @property
    def frame_candidates(self) -> tuple[int, ...]:
        """Frame sizes every observation so far is consistent with (Box and Discrete)."""
        return self._store.frame_candidates

    @property
    def n_frames(self) -> int:
        """The most frames any store rebuilds an observation from."""
        return max(store.n_frames for store in self.stores.values())

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickle, also a buffer saved by gcg-nav 0.1.0 (one array, no stores)."""
        if "stores" not in state:
            store = FrameStore.__new__(FrameStore)
            store.shape, store.age = tuple(state["obs_shape"]), state["age"]
            store.observations = state.pop("observations")
            store.start_stacks = state.pop("start_stacks")
            store._previous = state.pop("_previous_obs")
            for name in ("frame_candidates", "dedup", "frame_channels", "n_frames"):
                setattr(store, name, state.pop(name))
            state["stores"] = {None: store}
        self.__dict__.update(state)

    # ---- writing ---------------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays (the sparse episode-start and truncation stacks excluded)."""
        arrays = (
            *(store.observations for store in self.stores.values()),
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
        labels = self._labels(infos)
        pos, ages = self.pos, self._episode_age
        for key, array in self._arrays(obs).items():
            stale = self.stores[key].add(pos, array, ages, self.full)
            self._stale = max(self._stale, stale)
        self.final_observations.pop(pos, None)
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
        next_arrays = self._arrays(next_obs)
        for env in np.flatnonzero(done & timeout):
            final = {key: array[env].copy() for key, array in next_arrays.items()}
            self.final_observations.setdefault(pos, {})[int(env)] = self._unkeyed(final)
        self._episode_age = np.where(done, 0, ages + 1)
        self._stale = max(self._stale - 1, 0)
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def _arrays(self, obs: Any) -> dict[str | None, np.ndarray]:
        """Observations of every env as (n_envs, *shape) arrays, by store key."""
        if None in self.stores:
            return {None: np.asarray(obs).reshape((self.n_envs, *self._store.shape))}
        if not isinstance(obs, dict) or set(obs) != set(self.stores):
            found = sorted(obs) if isinstance(obs, dict) else type(obs).__name__
            raise ValueError(
                f"observations must be a dict with the keys {sorted(map(str, self.stores))} of "
                f"the Dict observation space, got {found}"
            )
        return {
            key: np.asarray(obs[key]).reshape((self.n_envs, *store.shape))
            for key, store in self.stores.items()
        }

    def _unkeyed(self, arrays: dict[str | None, np.ndarray]) -> Observations:
        """One array for a Box or Discrete space, else the dict of arrays by key."""
        if None in arrays:
            return arrays[None]
        return {str(key): array for key, array in arrays.items()}

    # ---- reading ---------------------------------------------------------------------------
    def _observations(self, t: np.ndarray, env: np.ndarray) -> Observations:
        """Observations at positions ``t`` (B,) of envs ``env`` (B,), rebuilt from frames."""
        return self._unkeyed({key: store.get(t, env) for key, store in self.stores.items()})

    def _obs_to_torch(self, obs: Observations) -> PyTorchObs:
        """Stored observations as tensors on the buffer's device, in their stored dtype."""
        if isinstance(obs, dict):
            return {key: th.as_tensor(array, device=self.device) for key, array in obs.items()}
        return th.as_tensor(obs, device=self.device)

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
        observations = self._obs_to_torch(self._observations(t, env))
        floats = [
            self.to_torch(np.asarray(x, dtype=np.float32))
            for x in (actions, labels, masks, rewards)
        ]
        boot: tuple[PyTorchObs | None, th.Tensor | None, th.Tensor | None, th.Tensor | None]
        boot = self._bootstrap(t, env, steps) if self.bootstrap_steps else (None,) * 4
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
    ) -> tuple[PyTorchObs, th.Tensor, th.Tensor, th.Tensor]:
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
            elif isinstance(observations, dict):
                assert isinstance(final, dict)
                for key, array in observations.items():
                    array[i] = final[key]
            else:
                observations[i] = final
        return (
            self._obs_to_torch(observations),
            th.as_tensor(count, device=self.device),
            th.as_tensor((~terminated).astype(np.float32), device=self.device),
            th.as_tensor(known, device=self.device),
        )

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


def _keyed(space: spaces.Space) -> dict[str | None, spaces.Box | spaces.Discrete]:
    """The spaces stored one array each: a Dict's by key, any other under the key None."""
    if isinstance(space, spaces.Dict):
        return {str(key): sub for key, sub in space.spaces.items()}  # type: ignore[misc]
    return {None: space}  # type: ignore[dict-item]


def _check_observation_space(space: spaces.Space) -> None:
    allowed = "a Box, a Discrete or a Dict of those"
    if isinstance(space, spaces.Dict):
        bad = {key: sub for key, sub in space.spaces.items() if not _is_flat(sub)}
        if bad:
            raise ValueError(f"GCG needs {allowed} observation space, got {bad} in {space}")
    elif not _is_flat(space):
        raise ValueError(f"GCG needs {allowed} observation space, got {space}")


def _is_flat(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) or (
        isinstance(space, spaces.Discrete) and space.start == 0
    )
