"""GCG: self-supervised deep RL with generalized computation graphs, as an SB3 algorithm."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from gcg_agent.buffers import SequenceReplayBuffer, SequenceSamples
from gcg_agent.checks import checked_int, is_real
from gcg_agent.exploration import checked_schedule, default_exploration, explore
from gcg_agent.losses import collision_accuracy, collision_loss, value_loss
from gcg_agent.policies import CnnPolicy, GCGPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["GCG", "PRESETS"]

SelfGCG = TypeVar("SelfGCG", bound="GCG")

_NO_VEC_NORMALIZE = (
    "GCG does not support VecNormalize: its replay buffer stores the raw observations it plans "
    "from; normalise inside the env (a gymnasium ObservationWrapper) instead"
)

#: GCG's argument behind each policy argument that GCG sets itself.
_POLICY_SETTING_ARGS = {
    "horizon": "horizon",
    "num_samples": "num_samples",
    "planner": "planner",
    "planner_kwargs": "planner_kwargs",
    "objective": "preset",
    "value_weight": "value_weight",
    "use_target": "preset",
    "use_average": "average_tau",
    "ensemble_size": "ensemble_size",
    "dropout": "dropout",
    "mc_samples": "mc_samples",
    "risk_lambda": "risk_lambda",
    "risk_const": "risk_const",
    "speed_cost": "speed_cost",
}

#: The paper's instantiations of one graph (DESIGN.md's preset table). ``bootstrap``: b-hat is
#: trained to an N = H step double-Q target with a target network.
PRESETS: dict[str, dict[str, Any]] = {
    "collision": {"horizon": 16, "objective": "collision", "bootstrap": False},
    "double_q": {"horizon": 1, "objective": "value", "bootstrap": True},
    "nstep_double_q": {"horizon": 5, "objective": "value", "bootstrap": True},
    "hybrid": {"horizon": 16, "objective": "hybrid", "bootstrap": True},
}


class GCG(OffPolicyAlgorithm):
    """Generalized Computation Graph (GCG) agent.

    Paper: Kahn, Villaflor, Ding, Abbeel, Levine, "Self-supervised Deep Reinforcement Learning
    with Generalized Computation Graphs for Robot Navigation", ICRA 2018,
    https://arxiv.org/abs/1709.10489. Uncertainty: Kahn, Villaflor, Pong, Abbeel, Levine,
    "Uncertainty-Aware Reinforcement Learning for Collision Avoidance", 2017,
    https://arxiv.org/abs/1702.01182.

    A model ``G(o_t, a_t .. a_{t+H-1})`` predicts per-step collision logits (y-hat) and values
    (b-hat); a model-predictive planner scores K sampled action sequences and executes the first
    action of the best one. The defaults are the GCG paper's; the settings of record for a
    2-core CPU are in gcg_bench's ``hyperparams/gcg.yml`` (docs/benchmarks.md).

    :param policy: ``"CnnPolicy"`` (images), ``"MlpPolicy"`` (vectors, Discrete observations),
        ``"MultiInputPolicy"`` (Dict observations) or a ``GCGPolicy`` class.
    :param env: the environment (Gymnasium env, VecEnv or registered id); its info must report
        collisions under ``collision_key``. ``VecNormalize`` is refused.
    :param preset: the graph: ``"collision"`` (the paper's approach: H = 16 collision
        probabilities, no bootstrap), ``"double_q"`` (H = 1, value), ``"nstep_double_q"``
        (H = 5, value) or ``"hybrid"`` (H = 16, both; bootstrapped).
    :param horizon: H, actions per sequence (default: the preset's, 16, 1, 5 or 16).
    :param num_samples: K, sequences scored per planning step (paper: 4096).
    :param planner: ``"random_shooting"`` (paper) or ``"cem"``.
    :param planner_kwargs: random shooting: ``hold`` (1, the paper: env steps each sampled
        action is held); CEM: ``iterations`` (3), ``elites`` (64), ``init_std`` (0.5),
        ``smoothing`` (0.1).
    :param learning_rate: Adam learning rate, constant or schedule (paper: 1e-4).
    :param buffer_size: replay capacity in transitions (paper: 10^6).
    :param learning_starts: env steps of uniformly random actions before planning and the
        first gradient step (SB3's warm-up; training also waits until every env has stored
        more than H steps). Default 1000; the paper does not state it.
    :param batch_size: windows per gradient step (paper: 32).
    :param gamma: discount of the value targets (paper: 0.99).
    :param train_freq: train every ``train_freq`` env steps (int or ``(n, "step"|"episode")``).
    :param gradient_steps: gradient steps per training round (paper: 4 per env step).
    :param target_update_interval: env steps between hard target-network updates
        (bootstrapped presets; default 1000).
    :param target_num_samples: sequences sampled to pick the double-Q argmax at the next state
        (all sequences when a Discrete space has fewer; default 128).
    :param max_grad_norm: gradient-norm clipping (default 10).
    :param average_tau: tau in [0, 1] of a running average of the weights that deterministic
        predictions plan with; after gradient step n the average moves ``max(average_tau,
        1 / n)`` towards the online weights. Exploration plans with the online weights. 0
        (default, the paper): no average.
    :param exploration_schedule: ``[(env_step, value), ...]``: the Gaussian noise std on Box
        actions (default 0.25 -> 0.05 -> 0.005 at steps 0, 25k, 50k) or the epsilon of
        epsilon-greedy on Discrete actions (default 1.0 -> 0.1 -> 0.01); see
        :mod:`gcg_agent.exploration`.
    :param collision_key: the info key of the collision label (highway-env: ``"crashed"``).
    :param value_weight: weight of b-hat in the hybrid objective (default 1).
    :param ensemble_size: B, collision models each trained on its own bootstrap resample of the
        replay data (1, the GCG paper: one model; uncertainty paper: 5). Ensembles, dropout,
        risk margins and ``speed_cost`` need the ``collision`` preset.
    :param dropout: drop probability before the last layer of the y-hat heads, kept on when
        planning (0: none; uncertainty paper: 0.1).
    :param mc_samples: M, dropout passes per member when planning (needs ``dropout > 0``;
        uncertainty paper: 10).
    :param risk_lambda: lambda_STD >= 0: plan with the risk-averse collision probability
        sigmoid(E[f] + lambda_STD * std(f)) over members and passes (0: sigmoid(E[f])).
    :param risk_const: lambda_CONST >= 0: a constant margin instead of the spread (the
        uncertainty paper's ablation).
    :param speed_cost: plan with ``C = C_task + risk * C_coll(v)`` instead of minus the summed
        collision probability: a dict of :class:`~gcg_agent.objective.SpeedCost` fields
        (``speed_range`` [m/s], read from the env's ``config["action"]["speed_range"]`` when
        missing; ``target_speed``, ``task_weight``, ``collision_weight``, ``power``).
    :param replay_buffer_kwargs: extra :class:`~gcg_agent.buffers.SequenceReplayBuffer`
        settings.
    :param policy_kwargs: extra ``GCGPolicy`` settings (network sizes, features extractor,
        ``planning_dtype``).
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder (None: no tensorboard).
    :param verbose: 0 silent, 1 training info, 2 debug.
    :param seed: seed of the random generators (numpy, torch, the planner, the env).
    :param device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
    :param _init_setup_model: build the networks at construction (SB3 convention).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "CnnPolicy": CnnPolicy,
        "MlpPolicy": MlpPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: GCGPolicy
    replay_buffer: SequenceReplayBuffer

    def __init__(
        self,
        policy: str | type[GCGPolicy],
        env: GymEnv | str,
        preset: str = "collision",
        horizon: int | None = None,
        num_samples: int = 4096,
        planner: str = "random_shooting",
        planner_kwargs: dict[str, Any] | None = None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 32,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 4,
        target_update_interval: int = 1000,
        target_num_samples: int = 128,
        max_grad_norm: float = 10.0,
        average_tau: float = 0.0,
        exploration_schedule: list[tuple[int, float]] | None = None,
        collision_key: str = "collision",
        value_weight: float = 1.0,
        ensemble_size: int = 1,
        dropout: float = 0.0,
        mc_samples: int = 1,
        risk_lambda: float = 0.0,
        risk_const: float = 0.0,
        speed_cost: dict[str, Any] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if preset not in PRESETS:
            raise ValueError(f"preset = {preset!r} is not known: must be one of {list(PRESETS)}")
        self.preset = preset
        settings = PRESETS[preset]
        self.horizon = checked_int(
            "horizon", settings["horizon"] if horizon is None else horizon, 1
        )
        self.objective: str = settings["objective"]
        self.bootstrap: bool = settings["bootstrap"]
        for name, value, low in (
            ("num_samples", num_samples, 1),
            ("learning_starts", learning_starts, 0),
            ("batch_size", batch_size, 1),
            ("target_update_interval", target_update_interval, 1),
            ("target_num_samples", target_num_samples, 1),
            ("ensemble_size", ensemble_size, 1),
            ("mc_samples", mc_samples, 1),
        ):
            checked_int(name, value, low)
        if not (is_real(average_tau) and 0.0 <= average_tau <= 1.0):
            raise ValueError(
                f"average_tau = {average_tau!r} is not allowed: must be a number in [0, 1] "
                "(0: no averaged weights)"
            )
        self._check_uncertainty(ensemble_size, dropout, mc_samples, risk_lambda, risk_const)
        if (ensemble_size > 1 or dropout or risk_lambda or risk_const or speed_cost) and (
            preset != "collision"
        ):
            raise ValueError(
                "ensemble_size, dropout, risk_lambda, risk_const and speed_cost are settings of "
                f"the collision preset, got preset = {preset!r}"
            )
        self.average_tau = float(average_tau)
        self.num_samples, self.planner = int(num_samples), planner
        self.planner_kwargs = planner_kwargs
        self.target_update_interval = int(target_update_interval)
        self.target_num_samples = int(target_num_samples)
        self.max_grad_norm = max_grad_norm
        self.collision_key = collision_key
        self.value_weight = value_weight
        self.ensemble_size, self.dropout, self.mc_samples = int(ensemble_size), dropout, mc_samples
        self.risk_lambda, self.risk_const = float(risk_lambda), float(risk_const)
        self.speed_cost = speed_cost
        self._exploration_points = exploration_schedule
        self._n_calls = 0
        buffer_kwargs = {
            "horizon": self.horizon,
            "collision_key": collision_key,
            "bootstrap_steps": self.horizon if self.bootstrap else 0,
            "ensemble_size": self.ensemble_size,
            **(replay_buffer_kwargs or {}),
        }
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=1.0,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=SequenceReplayBuffer,
            replay_buffer_kwargs=buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            sde_support=False,
            supported_action_spaces=(spaces.Box, spaces.Discrete),
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        if self._vec_normalize_env is not None:
            raise ValueError(_NO_VEC_NORMALIZE)
        if isinstance(self.action_space, spaces.Discrete) and self.action_space.start != 0:
            raise ValueError(
                f"GCG needs Discrete actions numbered from 0, got {self.action_space} (start = "
                f"{self.action_space.start}): wrap the env to use Discrete({self.action_space.n})"
            )
        self.speed_cost = self._speed_cost_with_range()
        # SB3 stores policy_kwargs as the user gave them (load compares them with the file), so
        # GCG's own settings reach the policy beside them, not inside them.
        settings = self._policy_settings()
        user = self._users_policy_kwargs(settings)
        self.policy_kwargs = {**settings, **user}
        try:
            super()._setup_model()
        finally:
            self.policy_kwargs = user
        self.policy.reseed(0 if self.seed is None else self.seed)
        points = self._exploration_points or default_exploration(self.action_space)
        self.exploration_schedule = checked_schedule(points, self.action_space)
        self.exploration_rate = self.exploration_schedule(self.num_timesteps)

    def _policy_settings(self) -> dict[str, Any]:
        """The ``GCGPolicy`` arguments that GCG sets from its own: planning and uncertainty."""
        return {
            "horizon": self.horizon,
            "num_samples": self.num_samples,
            "planner": self.planner,
            "planner_kwargs": self.planner_kwargs,
            "objective": self.objective,
            "value_weight": self.value_weight,
            "use_target": self.bootstrap,
            "use_average": self.average_tau > 0,
            "ensemble_size": self.ensemble_size,
            "dropout": self.dropout,
            "mc_samples": self.mc_samples,
            "risk_lambda": self.risk_lambda,
            "risk_const": self.risk_const,
            "speed_cost": self.speed_cost,
        }

    def _users_policy_kwargs(self, settings: dict[str, Any]) -> dict[str, Any]:
        """``policy_kwargs`` without GCG's own settings, which GCG passes itself.

        Files saved by gcg-nav 0.1.0 stored them inside ``policy_kwargs``; there they equal
        GCG's attributes and are dropped. Any other value is refused, naming the argument of
        GCG that sets it.
        """
        user = dict(self.policy_kwargs or {})
        for key in sorted(set(user) & set(settings)):
            if user[key] == settings[key]:
                del user[key]
                continue
            raise ValueError(
                f"policy_kwargs[{key!r}] = {user[key]!r} is not allowed: GCG sets the policy's "
                f"{key!r} from its own argument {_POLICY_SETTING_ARGS[key]!r} (here "
                f"{settings[key]!r}); pass GCG(..., {_POLICY_SETTING_ARGS[key]}=...) instead"
            )
        return user

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``; a ``VecNormalize`` is refused, as at construction."""
        if isinstance(env, VecEnv) and unwrap_vec_normalize(env) is not None:
            raise ValueError(_NO_VEC_NORMALIZE)
        super().set_env(env, force_reset)

    @staticmethod
    def _check_uncertainty(
        ensemble_size: int, dropout: float, mc_samples: int, risk_lambda: float, risk_const: float
    ) -> None:
        if not (is_real(dropout) and 0.0 <= dropout < 1.0):
            raise ValueError(f"dropout = {dropout!r} is not allowed: must be a number in [0, 1)")
        if mc_samples > 1 and not dropout:
            raise ValueError(
                f"mc_samples = {mc_samples} needs dropout > 0: without dropout every pass "
                "gives the same prediction"
            )
        for name, value in (("risk_lambda", risk_lambda), ("risk_const", risk_const)):
            if not (is_real(value) and value >= 0):
                raise ValueError(f"{name} = {value!r} is not allowed: must be a finite number >= 0")
        if risk_lambda and ensemble_size == 1 and not dropout:
            raise ValueError(
                f"risk_lambda = {risk_lambda} weights the spread of an ensemble or of dropout "
                "passes: set ensemble_size > 1 or dropout > 0"
            )

    def _speed_cost_with_range(self) -> dict[str, Any] | None:
        """``speed_cost`` with its ``speed_range`` read from the env's config when missing."""
        if self.speed_cost is None or "speed_range" in self.speed_cost:
            return self.speed_cost
        found = None
        if self.env is not None:
            try:
                found = self.env.get_attr("config")[0]["action"]["speed_range"]
            except (AttributeError, KeyError, TypeError):
                found = None
        if found is None:
            raise ValueError(
                "speed_cost has no 'speed_range' and the env's config['action']['speed_range'] "
                "is not set: pass speed_cost={'speed_range': [min, max], ...} in m/s, or make "
                "the env with config={'action': {'type': 'continuous', 'speed_range': [...]}}"
            )
        return {**self.speed_cost, "speed_range": list(found)}

    # ---- acting ------------------------------------------------------------------------------
    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Uniform actions before ``learning_starts``, then the plan plus scheduled exploration.

        The warm-up draws as SB3's does, but the env gets the drawn action itself: SB3's
        ``unscale_action(scale_action(a))`` differs from ``a`` in the last float32 bit for
        half the draws, which changes the hallway's pictures now and then.
        """
        if self.num_timesteps < learning_starts:
            unscaled = np.array([self.action_space.sample() for _ in range(n_envs)])
            if isinstance(self.action_space, spaces.Box):
                return unscaled, self.policy.scale_action(unscaled)
            return unscaled, unscaled
        assert self._last_obs is not None
        self.policy.set_training_mode(False)
        obs, _ = self.policy.obs_to_tensor(self._last_obs)  # type: ignore[arg-type]
        first = self.policy.plan(obs, deterministic=False)[0][:, 0].cpu().numpy()
        actions = explore(first, self.exploration_rate, self.action_space)
        if isinstance(self.action_space, spaces.Discrete):
            return actions, actions
        return self.policy.unscale_action(actions), actions

    def _on_step(self) -> None:
        """After each env step: exploration schedule, target network (as SB3's DQN), logs."""
        self._n_calls += 1
        self.exploration_rate = self.exploration_schedule(self.num_timesteps)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        interval = max(self.target_update_interval // self.n_envs, 1)
        if self.bootstrap and self._n_calls % interval == 0:
            assert self.policy.model_target is not None
            polyak_update(
                self.policy.model.parameters(), self.policy.model_target.parameters(), 1.0
            )

    # ---- learning ----------------------------------------------------------------------------
    @th.no_grad()
    def _value_targets(self, data: SequenceSamples) -> th.Tensor:
        """N-step double-Q targets: rewards, then the target net's b-hat of the online net's
        best sequence at the bootstrap observation."""
        policy = self.policy
        assert policy.model_target is not None and data.bootstrap_observations is not None
        assert data.bootstrap_steps is not None and data.bootstrap_valid is not None
        batch = data.rewards.shape[0]
        steps = th.arange(data.rewards.shape[1], device=self.device)
        discounts = self.gamma ** steps.float()
        used = (steps[None] < data.bootstrap_steps[:, None]).float()
        returns = (data.rewards * discounts * used).sum(dim=1)
        candidates = self._target_candidates(batch)
        state = policy.encode(data.bootstrap_observations)
        _, b_online = policy.rollout(state, candidates, policy.model, None, values=True)
        assert b_online is not None
        best = b_online[..., -1].argmax(dim=1)
        chosen = candidates[th.arange(batch, device=self.device), best]
        _, b_target = policy.evaluate(data.bootstrap_observations, chosen, policy.model_target)
        bootstrap = self.gamma ** data.bootstrap_steps.float() * data.bootstrap_valid
        return returns + bootstrap * b_target[0, :, -1]

    def _target_candidates(self, batch: int) -> th.Tensor:
        """Action sequences (batch, K', H, A) for the double-Q argmax: every sequence of a small
        Discrete space, else ``target_num_samples`` uniform ones."""
        planner = self.policy.planner
        if planner.n_actions is not None and planner.n_actions**self.horizon <= (
            self.target_num_samples
        ):
            grids = th.meshgrid(
                *[th.arange(planner.n_actions, device=self.device)] * self.horizon, indexing="ij"
            )
            every = th.stack([g.reshape(-1) for g in grids], dim=1).float()[..., None]
            return every[None].expand(batch, *every.shape)
        return planner.uniform(
            (batch, self.target_num_samples), self.policy.generator(False), self.device
        )

    def _loss(self, data: SequenceSamples) -> tuple[th.Tensor, dict[str, float]]:
        """The preset's loss of one batch, and what to log."""
        y_hat, b_hat = self.policy.evaluate(data.observations, data.actions)  # (B, N, H)
        logs: dict[str, float] = {}
        loss = th.zeros((), device=self.device)
        if self.objective != "value":
            collision = collision_loss(y_hat, data.labels, data.masks, data.member_weights)
            loss = loss + collision
            logs["train/collision_loss"] = collision.item() / len(y_hat)
            accuracy = collision_accuracy(y_hat, data.labels, data.masks)
            logs["train/collision_accuracy"] = accuracy.item()
        if self.bootstrap:
            assert data.value_masks is not None
            value = value_loss(b_hat[0, :, -1], self._value_targets(data), data.value_masks)
            loss = loss + value
            logs["train/value_loss"] = value.item()
        return loss, logs

    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        if not self.replay_buffer.can_sample():
            return  # fewer stored steps per env than one window needs: wait for more data
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        totals: dict[str, list[float]] = {}
        for step in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size)
            loss, logs = self._loss(data)
            where = (
                f"at gradient step {self._n_updates + step + 1} (env step "
                f"{self.num_timesteps}, preset {self.preset!r})"
            )
            if not th.isfinite(loss):
                raise FloatingPointError(
                    f"GCG loss is {loss.item()} {where}; the weights were "
                    "not updated. Lower learning_rate or max_grad_norm."
                )
            self.policy.optimizer.zero_grad()
            loss.backward()
            norm = th.nn.utils.clip_grad_norm_(self.policy.online_parameters, self.max_grad_norm)
            if not th.isfinite(norm):
                self.policy.optimizer.zero_grad()
                raise FloatingPointError(
                    f"GCG gradient norm is {norm.item()} {where}; the weights were not updated."
                )
            self.policy.optimizer.step()
            self._update_average(self._n_updates + step + 1)
            for key, value in {"train/loss": loss.item(), **logs}.items():
                totals.setdefault(key, []).append(value)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in totals.items():
            self.logger.record(key, float(np.mean(values)))

    def _update_average(self, n_updates: int) -> None:
        """Move the averaged weights ``max(average_tau, 1 / n_updates)`` towards the online ones."""
        if self.policy.model_average is None:
            return
        tau = max(self.average_tau, 1.0 / n_updates)
        with th.no_grad():  # one kernel over every tensor: about 6x faster than polyak_update
            th._foreach_lerp_(self.policy.average_parameters, self.policy.online_parameters, tau)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        if (reset_num_timesteps or self._last_obs is None) and self.replay_buffer is not None:
            self.replay_buffer.cut_episodes()  # SB3 resets the env: stored episodes end here
        return super()._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )

    def learn(
        self: SelfGCG,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "GCG",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfGCG:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "exploration_schedule"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    # ---- inspection --------------------------------------------------------------------------
    def collision_estimates(
        self, observation: np.ndarray | dict[str, np.ndarray], action_sequences: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Collision estimates of action sequences from one observation.

        :param observation: one observation of the env's observation space.
        :param action_sequences: (n, H, action_dim) actions of the env's action space (Box:
            in its bounds; Discrete: (n, H) or (n, H, 1) integer actions).
        :return: ``mean`` = sigmoid(E[f]), ``std`` = sqrt(Var[f]) of the pre-sigmoid outputs
            over members and dropout passes, ``risk`` = sigmoid(E[f] + risk_lambda * std +
            risk_const); each (n, H). Dropout passes use the deterministic planning seed, and
            the weights are those of deterministic plans (the average with ``average_tau > 0``).
        """
        sequences = self._model_actions(np.asarray(action_sequences))
        self.policy.set_training_mode(False)
        if not isinstance(observation, dict):
            observation = np.asarray(observation)
        obs_tensor, vectorized = self.policy.obs_to_tensor(observation)
        if vectorized:
            shape = (
                {key: np.shape(value) for key, value in observation.items()}
                if isinstance(observation, dict)
                else np.shape(observation)
            )
            raise ValueError(
                f"observation has shape {shape}: collision_estimates takes one "
                f"observation of the env's observation space {self.observation_space}"
            )
        model = self.policy.planning_model(deterministic=True)
        with th.no_grad():
            state = self.policy.encode(obs_tensor, model)
            found = self.policy.collision_estimates(
                state, sequences[None], model, self.policy.dropout_scales(True)
            )
        return {key: value[0].cpu().numpy() for key, value in found.items()}

    def _model_actions(self, sequences: np.ndarray) -> th.Tensor:
        """Env actions (n, H, A) as the model's float actions, checked against the space."""
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            if sequences.ndim == 2:
                sequences = sequences[..., None]
            ok = (
                sequences.ndim == 3
                and sequences.shape[1:] == (self.horizon, 1)
                and np.issubdtype(sequences.dtype, np.integer)
                and bool(np.all((sequences >= 0) & (sequences < space.n)))
            )
            allowed = f"integers in [0, {space.n - 1}] of shape (n, {self.horizon}[, 1])"
            scaled = sequences.astype(np.float32)
        else:
            assert isinstance(space, spaces.Box)
            low, high = space.low, space.high
            ok = (
                sequences.ndim == 3
                and sequences.shape[1:] == (self.horizon, *space.shape)
                and bool(np.all((sequences >= low) & (sequences <= high)))
            )
            allowed = f"shape (n, {self.horizon}, {space.shape[0]}) in [{low}, {high}]"
            scaled = self.policy.scale_action(sequences) if ok else sequences
        if not ok or len(sequences) == 0:
            raise ValueError(
                f"action_sequences of shape {sequences.shape} and dtype {sequences.dtype} are "
                f"not allowed: must be a non-empty array of {allowed}"
            )
        return th.as_tensor(np.asarray(scaled, dtype=np.float32), device=self.device)
