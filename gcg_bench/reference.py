"""The reference lines of every env: a uniformly random policy and the scripted one.

:class:`ReferenceAgent` is an SB3 algorithm that learns nothing: ``learn`` drives its policy
through the env (so gcg-bench counts its training collisions and evaluates it like any other
algorithm) and ``save``/``load`` are SB3's. Its policies have no parameters:

- ``RandomPolicy``: uniform samples of the action space (seeded with the algorithm's seed);
- ``ScriptedPolicy``: :func:`gcg_envs.scripted.scripted_action` on the newest camera frame.

gcg-bench runs them as the algorithms ``random`` and ``scripted`` (docs/protocol.md).
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import MaybeCallback, PyTorchObs

from gcg_envs.scripted import scripted_action

__all__ = ["RandomPolicy", "ReferenceAgent", "ScriptedPolicy"]


class RandomPolicy(BasePolicy):
    """Uniformly random actions, drawn from a copy of the action space of its own (seed it with
    ``policy.action_space.seed``); ``deterministic`` does not change them."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 lr_schedule: Any = None, **kwargs: Any) -> None:  # fmt: skip
        super().__init__(observation_space, copy.deepcopy(action_space), **kwargs)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        n = len(next(iter(observation.values())) if isinstance(observation, dict) else observation)
        return th.as_tensor(np.stack([self.action_space.sample() for _ in range(n)]))


class ScriptedPolicy(BasePolicy):
    """The scripted policy of :mod:`gcg_envs.scripted` on image observations (k, H, W), the
    newest frame last (SB3's channel-first layout of the envs' stacked frames)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 lr_schedule: Any = None, **kwargs: Any) -> None:  # fmt: skip
        if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 3):
            raise ValueError(
                f"the scripted policy reads stacked camera frames (k, H, W), got the "
                f"observation space {observation_space}"
            )
        scripted_action(np.zeros(observation_space.shape[1:], np.uint8), action_space)  # checks
        super().__init__(observation_space, action_space, **kwargs)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        assert isinstance(observation, th.Tensor)  # a Box space (checked at construction)
        frames = observation.cpu().numpy()[:, -1]  # (n, H, W), the newest frame of each
        return th.as_tensor(np.stack([scripted_action(f, self.action_space) for f in frames]))


class ReferenceAgent(BaseAlgorithm):
    """An SB3 algorithm that drives a fixed policy and learns nothing.

    :param policy: ``"RandomPolicy"`` or ``"ScriptedPolicy"`` (or a :class:`BasePolicy`).
    :param env: the env (a VecEnv of any size, or a Gymnasium env).
    :param learning_rate: unused (SB3's signature); nothing is trained.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "RandomPolicy": RandomPolicy,
        "ScriptedPolicy": ScriptedPolicy,
    }

    def __init__(self, policy: str | type[BasePolicy], env: Any, learning_rate: float = 0.0,
                 policy_kwargs: dict[str, Any] | None = None, verbose: int = 0,
                 seed: int | None = None, device: th.device | str = "auto",
                 _init_setup_model: bool = True) -> None:  # fmt: skip
        super().__init__(
            policy, env, learning_rate, policy_kwargs=policy_kwargs, verbose=verbose,
            device=device, support_multi_env=True, seed=seed,
            supported_action_spaces=(spaces.Box, spaces.Discrete),
        )  # fmt: skip
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)
        self.policy.action_space.seed(self.seed)  # RandomPolicy's draws repeat with the seed

    def learn(self, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 4,
              tb_log_name: str = "Reference", reset_num_timesteps: bool = True,
              progress_bar: bool = False) -> ReferenceAgent:  # fmt: skip
        """Drive the policy for ``total_timesteps`` env steps, calling ``callback`` after each."""
        total_timesteps, cb = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        assert self.env is not None
        cb.on_training_start(locals(), globals())
        cb.on_rollout_start()
        while self.num_timesteps < total_timesteps:
            actions, _ = self.predict(self._last_obs, deterministic=True)  # type: ignore[arg-type]
            new_obs, rewards, dones, infos = self.env.step(actions)
            self.num_timesteps += self.env.num_envs
            cb.update_locals(locals())
            if not cb.on_step():
                break
            self._update_info_buffer(infos, dones)
            self._last_obs = new_obs  # type: ignore[assignment]
        cb.on_rollout_end()
        cb.on_training_end()
        return self
