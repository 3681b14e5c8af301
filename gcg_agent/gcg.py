"""GCG: self-supervised deep RL with generalized computation graphs, as an SB3 algorithm."""

from __future__ import annotations

import math
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional

from gcg_agent.augmentation import ActionMirror, mirror_images, random_shift
from gcg_agent.buffers import SequenceReplayBuffer, SequenceSamples
from gcg_agent.checks import checked_int, is_real
from gcg_agent.policies import CnnPolicy, GCGPolicy, MlpPolicy
from gcg_agent.uncertainty import GCGEnsemble

__all__ = ["GCG", "PRESETS", "PiecewiseSchedule"]

SelfGCG = TypeVar("SelfGCG", bound="GCG")

#: The paper's instantiations of one graph (DESIGN.md's preset table). ``bootstrap``: the value
#: b-hat is trained to an N = H step double-Q target with a target network.
PRESETS: dict[str, dict[str, Any]] = {
    "collision": {"horizon": 16, "objective": "collision", "bootstrap": False},
    "double_q": {"horizon": 1, "objective": "value", "bootstrap": True},
    "nstep_double_q": {"horizon": 5, "objective": "value", "bootstrap": True},
    "hybrid": {"horizon": 16, "objective": "hybrid", "bootstrap": True},
}


class PiecewiseSchedule:
    """Piecewise-linear function of the env step, constant outside its points.

    :param points: ``[(env_step, value), ...]`` with strictly increasing env steps >= 0, whole
        numbers (``2.5e4`` is read as 25000).
    """

    def __init__(self, points: list[tuple[int, float]]) -> None:
        steps = [p[0] for p in points]
        if not points or steps != sorted(steps) or len(set(steps)) != len(steps):
            raise ValueError(
                f"schedule points {points!r} must be a non-empty list of "
                "(env_step, value) pairs with strictly increasing env steps"
            )
        if steps[0] < 0:
            raise ValueError(
                f"schedule point {tuple(points[0])!r} is not allowed: env steps must be >= 0"
            )
        for point in points:
            step = point[0]
            if isinstance(step, bool) or not (math.isfinite(step) and step == int(step)):
                raise ValueError(
                    f"schedule point {tuple(point)!r} is not allowed: env steps must be whole "
                    "numbers (such as 25000 or 2.5e4)"
                )
        self.points = [(int(s), float(v)) for s, v in points]

    def __call__(self, step: int) -> float:
        steps, values = zip(*self.points, strict=True)
        return float(np.interp(step, steps, values))

    def __repr__(self) -> str:
        return f"PiecewiseSchedule({self.points})"


class GCG(OffPolicyAlgorithm):
    """Generalized Computation Graph (GCG) agent.

    Paper: Kahn, Villaflor, Ding, Abbeel, Levine, "Self-supervised Deep Reinforcement Learning
    with Generalized Computation Graphs for Robot Navigation", ICRA 2018,
    https://arxiv.org/abs/1709.10489

    A model ``G(o_t, a_t .. a_{t+H-1})`` predicts per-step collision logits (y-hat) and values
    (b-hat); a model-predictive planner scores K sampled action sequences and executes the first
    action of the best one. The ``collision`` preset (the paper's approach) learns from collision
    labels alone, ``double_q`` and ``nstep_double_q`` are the value-based baselines of the same
    graph, ``hybrid`` mixes both.

    :param policy: ``"CnnPolicy"`` (images), ``"MlpPolicy"`` (vectors) or a ``GCGPolicy`` class.
    :param env: the environment (Gymnasium env, VecEnv or registered id); its info must report
        collisions under ``collision_key``.
    :param preset: ``"collision"``, ``"double_q"``, ``"nstep_double_q"`` or ``"hybrid"``; sets
        the horizon, objective and bootstrapping, each overridable below.
    :param horizon: H, actions per sequence (preset default: 16, 1, 5, 16).
    :param num_samples: K, sequences scored per planning step (paper: 4096).
    :param planner: ``"random_shooting"`` (paper) or ``"cem"``.
    :param planner_kwargs: random shooting: ``hold`` (1: steps each sampled action is held);
        CEM: ``iterations`` (3), ``elites`` (64), ``init_std`` (0.5), ``smoothing`` (0.1).
    :param replan_interval: env steps between plans while collecting data, in [1, H]. 1
        (default, the paper's MPC): replan at every step and execute the first action. n > 1:
        execute the first n actions of each plan, each with its own exploration noise, and
        replan early for an env whose episode ended (with ``hold=n`` those n actions are one
        held action, and data collection plans n times less often). ``predict`` always replans.
    :param objective: override the preset's planning objective (``"collision"``, ``"value"``,
        ``"hybrid"``).
    :param bootstrap: override whether b-hat is trained to a bootstrapped double-Q target.
    :param learning_rate: Adam learning rate, constant or schedule (paper: 1e-4).
    :param buffer_size: replay capacity in transitions.
    :param learning_starts: env steps before the first gradient step, and of uniformly random
        actions unless ``random_steps`` is given (training also waits until every env has
        stored more than ``horizon`` steps).
    :param random_steps: env steps of uniformly random actions at the start, before planning
        (None, default: ``learning_starts``). Larger than ``learning_starts``: the model trains
        on the random data while it is collected; smaller: it plans with untrained weights.
    :param random_hold: env steps each uniformly random action of the random phase is held,
        per env, with a new draw after an episode ends. 1 (default, the paper): a new draw at
        every step. With the random-shooting planner's ``hold``, the random phase drives
        sequences drawn as the planner's candidates are.
    :param batch_size: windows per gradient step (paper: 32).
    :param gamma: discount of the value targets.
    :param train_freq: train every ``train_freq`` env steps (int or ``(n, "step"|"episode")``).
    :param gradient_steps: gradient steps per training round (paper: 4 per env step).
    :param target_update_interval: env steps between hard target-network updates.
    :param target_num_samples: sequences sampled to pick the double-Q argmax action sequence
        at the next state (all sequences when a Discrete space has fewer).
    :param max_grad_norm: gradient-norm clipping.
    :param average_tau: tau of a running (Polyak) average of the weights that deterministic
        predictions plan with; exploration plans with the online weights (unless
        ``explore_with_average``). After gradient step n the average moves ``max(average_tau,
        1 / n)`` of the way to the online weights (the plain mean of the first 1 / tau steps,
        then an exponential average over about 1 / tau steps).
        0 (default, the paper): deterministic predictions use the online weights.
    :param explore_with_average: exploration plans (the training data's) score with the
        averaged weights too, noise added as before; needs ``average_tau > 0``. False (default):
        they score with the online weights.
    :param augment_shift: training images are shifted by up to this many pixels in each
        direction, each window by its own random draw, edges repeated (DrQ's random shift,
        :func:`~gcg_agent.augmentation.random_shift`); needs image observations. Planning sees
        the observation unshifted. 0 (default, the paper): no augmentation.
    :param augment_mirror: each training window is, with probability 1/2, seen in a left-right
        mirror: its images flipped (:func:`~gcg_agent.augmentation.mirror_images`) and its
        actions mirrored as this list says (:class:`~gcg_agent.augmentation.ActionMirror`): for
        a ``Box``, the entries whose sign flips (``[0]``: the steering of ``GCGHallway-v0``);
        for ``Discrete(n)``, the mirrored action of each action (``[2, 1, 0]`` for
        ``GCGHallwayDiscrete-v0``). Needs image observations and an env whose collisions are
        left-right symmetric. Planning sees the observation unchanged. None (default, the
        paper): no mirroring.
    :param exploration_schedule: ``[(env_step, value), ...]``: the Gaussian noise std on
        continuous actions (default 0.25 -> 0.05 -> 0.005 at steps 0, 25k, 50k) or the
        epsilon of epsilon-greedy on discrete actions (default 1.0 -> 0.1 -> 0.01); a std must be
        finite and >= 0, an epsilon in [0, 1]. A function of the env step alone, so that resumed
        training continues it exactly.
    :param collision_key: the info key of the collision label (highway-env: ``"crashed"``).
    :param value_weight: weight of b-hat in the hybrid objective.
    :param speed_weight: planning reward per unit of normalised speed command (0: off).
    :param ensemble_size: B, collision models each trained on its own bootstrap resample of the
        replay data (Kahn et al. 2017, https://arxiv.org/abs/1702.01182; 1: one model, the GCG
        paper). Ensembles, dropout, risk margins and ``speed_cost`` need the collision objective.
    :param dropout: drop probability before the last layer of the y-hat heads, kept on when
        planning (0: none).
    :param mc_samples: M, dropout passes per member when planning (needs ``dropout > 0``).
    :param risk_lambda: lambda_STD >= 0: plan with the risk-averse collision probability
        sigmoid(E[f] + lambda_STD * std(f)) over members and passes (0: sigmoid(E[f])).
    :param risk_const: lambda_CONST >= 0: a constant margin instead of the spread (ablation).
    :param speed_cost: plan with ``C = C_task + risk * C_coll(v)`` instead of minus the summed
        collision probability: a dict of :class:`~gcg_agent.uncertainty.SpeedCost` fields
        (``speed_range`` [m/s], read from the env's ``config["action"]["speed_range"]`` when
        missing; ``target_speed``, ``task_weight``, ``collision_weight``, ``power``).
    :param replay_buffer_kwargs: extra ``SequenceReplayBuffer`` settings (``dedup_frames``,
        ``frame_channels``, ``collision_fraction``: the share of each batch drawn from windows
        that contain a collision; 0, the paper: uniform windows).
    :param policy_kwargs: extra ``GCGPolicy`` settings (network sizes, features extractor...).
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
        replan_interval: int = 1,
        objective: str | None = None,
        bootstrap: bool | None = None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        random_steps: int | None = None,
        random_hold: int = 1,
        batch_size: int = 32,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 4,
        target_update_interval: int = 1000,
        target_num_samples: int = 128,
        max_grad_norm: float = 10.0,
        average_tau: float = 0.0,
        explore_with_average: bool = False,
        augment_shift: int = 0,
        augment_mirror: list[int] | None = None,
        exploration_schedule: list[tuple[int, float]] | None = None,
        collision_key: str = "collision",
        value_weight: float = 1.0,
        speed_weight: float = 0.0,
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
        settings = PRESETS[preset]
        self.preset = preset
        self.horizon = checked_int(
            "horizon", settings["horizon"] if horizon is None else horizon, 1
        )
        self.objective = settings["objective"] if objective is None else objective
        self.bootstrap = bool(settings["bootstrap"] if bootstrap is None else bootstrap)
        for name, value, low in (
            ("num_samples", num_samples, 1),
            ("batch_size", batch_size, 1),
            ("target_update_interval", target_update_interval, 1),
            ("target_num_samples", target_num_samples, 1),
            ("ensemble_size", ensemble_size, 1),
            ("mc_samples", mc_samples, 1),
        ):
            checked_int(name, value, low)
        self.replan_interval = checked_int(
            "replan_interval", replan_interval, 1, ("horizon", self.horizon)
        )
        self.random_steps = (
            None if random_steps is None else checked_int("random_steps", random_steps, 0)
        )
        self.random_hold = checked_int(
            "random_hold",
            random_hold,
            1,
            note=" (env steps each random action is held; 1: a new draw every step)",
        )
        self._random_action: np.ndarray | None = None  # (n_envs, ...) held random actions
        self._random_age = np.zeros(0, dtype=np.int64)  # steps each has been held
        self._plan: np.ndarray | None = None  # (n_envs, H, A) plans being executed
        self._plan_age = np.zeros(0, dtype=np.int64)  # actions of each plan executed so far
        self._episode_ended = np.zeros(0, dtype=bool)  # per env, at the last stored step
        if not (is_real(average_tau) and 0.0 <= average_tau <= 1.0):
            raise ValueError(
                f"average_tau = {average_tau!r} is not allowed: must be a number in [0, 1] "
                "(0: no averaged weights)"
            )
        self.average_tau = float(average_tau)
        if not isinstance(explore_with_average, bool) or (explore_with_average and not average_tau):
            raise ValueError(
                f"explore_with_average = {explore_with_average!r} is not allowed with "
                f"average_tau = {average_tau!r}: must be a bool, and True needs average_tau > 0"
            )
        self.explore_with_average = explore_with_average
        self.augment_shift = checked_int(
            "augment_shift", augment_shift, 0, note=" (pixels; 0: no augmentation)"
        )
        self.augment_mirror = augment_mirror
        self._check_uncertainty(ensemble_size, dropout, mc_samples, risk_lambda, risk_const)
        if (ensemble_size > 1 or dropout or risk_lambda or risk_const or speed_cost) and (
            self.objective != "collision" or self.bootstrap
        ):
            raise ValueError(
                "ensemble_size, dropout, risk_lambda, risk_const and speed_cost are settings of "
                f"the collision objective without bootstrap, got objective = {self.objective!r}, "
                f"bootstrap = {self.bootstrap} (preset {preset!r})"
            )
        self.ensemble_size, self.dropout, self.mc_samples = int(ensemble_size), dropout, mc_samples
        self.risk_lambda, self.risk_const = float(risk_lambda), float(risk_const)
        self.speed_cost = speed_cost
        if self.objective in ("value", "hybrid") and not self.bootstrap:
            raise ValueError(
                f"objective = {self.objective!r} plans with b-hat, which is only "
                "trained with bootstrap=True"
            )
        self.num_samples, self.planner = int(num_samples), planner
        self.planner_kwargs = planner_kwargs
        self.target_update_interval = int(target_update_interval)
        self.target_num_samples = int(target_num_samples)
        self.max_grad_norm = max_grad_norm
        self.collision_key = collision_key
        self.value_weight, self.speed_weight = value_weight, speed_weight
        self._exploration_points = exploration_schedule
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
        if isinstance(self.action_space, spaces.Discrete) and self.action_space.start != 0:
            raise ValueError(
                f"GCG needs Discrete actions numbered from 0, got {self.action_space} (start = "
                f"{self.action_space.start}): wrap the env to use Discrete({self.action_space.n})"
            )
        self.speed_cost = self._speed_cost_with_range()
        self.policy_kwargs = {
            "horizon": self.horizon,
            "num_samples": self.num_samples,
            "planner": self.planner,
            "planner_kwargs": self.planner_kwargs,
            "objective": self.objective,
            "value_weight": self.value_weight,
            "speed_weight": self.speed_weight,
            "use_target": self.bootstrap,
            "use_average": self.average_tau > 0,
            "ensemble_size": self.ensemble_size,
            "dropout": self.dropout,
            "mc_samples": self.mc_samples,
            "risk_lambda": self.risk_lambda,
            "risk_const": self.risk_const,
            "speed_cost": self.speed_cost,
            **self.policy_kwargs,
        }
        if self.augment_shift and not is_image_space(self.observation_space, check_channels=False):
            raise ValueError(
                f"augment_shift = {self.augment_shift} shifts images, but the observation space "
                f"is {self.observation_space}: use augment_shift=0 for vector observations"
            )
        self._action_mirror: ActionMirror | None = None
        if self.augment_mirror is not None:
            if not is_image_space(self.observation_space, check_channels=False):
                raise ValueError(
                    f"augment_mirror = {self.augment_mirror} flips images, but the observation "
                    f"space is {self.observation_space}: use augment_mirror=None for vector "
                    "observations"
                )
            self._action_mirror = ActionMirror(self.action_space, self.augment_mirror)
            self.augment_mirror = self._action_mirror.entries
        super()._setup_model()
        self.policy.reseed(0 if self.seed is None else self.seed)
        discrete = isinstance(self.action_space, spaces.Discrete)
        default = (
            [(0, 1.0), (25_000, 0.1), (50_000, 0.01)]
            if discrete
            else [(0, 0.25), (25_000, 0.05), (50_000, 0.005)]
        )
        self.exploration_schedule = self._check_exploration(
            PiecewiseSchedule(self._exploration_points or default), self.action_space
        )
        self.exploration_rate = self.exploration_schedule(self.num_timesteps)

    @staticmethod
    def _check_exploration(
        schedule: PiecewiseSchedule, action_space: spaces.Space
    ) -> PiecewiseSchedule:
        """``schedule`` if each value is a finite std >= 0 (Box) or an epsilon in [0, 1]
        (Discrete); else a ``ValueError`` naming the value and its env step."""
        discrete = isinstance(action_space, spaces.Discrete)
        high, what = (1.0, "an epsilon in [0, 1]") if discrete else (math.inf, "a std >= 0")
        for step, value in schedule.points:
            if not (math.isfinite(value) and 0.0 <= value <= high):
                raise ValueError(
                    f"exploration_schedule value {value!r} at env step {step} is not allowed: "
                    f"each value must be {what} for {action_space}"
                )
        return schedule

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

    def collision_estimates(
        self, observation: np.ndarray, action_sequences: np.ndarray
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
        obs_tensor, vectorized = self.policy.obs_to_tensor(np.asarray(observation))
        if vectorized:
            raise ValueError(
                f"observation has shape {np.shape(observation)}: collision_estimates takes one "
                f"observation of the env's observation space {self.observation_space}"
            )
        model = self.policy.planning_model(deterministic=True)
        with th.no_grad():
            state = self.policy.encode(obs_tensor, model)
            found = self.policy.estimates(
                state, sequences[None], self.policy.dropout_scales(True), model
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

    # ---- acting ------------------------------------------------------------------------------
    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Random for the first :attr:`random_phase` env steps; then the plan plus scheduled
        exploration. SB3 passes ``learning_starts``, the default of :attr:`random_phase`."""
        if self.num_timesteps < self.random_phase:
            unscaled = self._random_actions(n_envs)
            buffer_action = (
                self.policy.scale_action(unscaled)
                if isinstance(self.action_space, spaces.Box)
                else unscaled
            )
            return unscaled, buffer_action
        first = self._planned_actions(n_envs)
        rate = self.exploration_rate
        if isinstance(self.action_space, spaces.Discrete):
            actions = first[:, 0].astype(np.int64)
            explore = np.random.random(n_envs) < rate
            actions[explore] = np.random.randint(0, int(self.action_space.n), explore.sum())
            return actions, actions
        scaled = np.clip(first + rate * np.random.standard_normal(first.shape), -1.0, 1.0)
        return self.policy.unscale_action(scaled), scaled

    @property
    def random_phase(self) -> int:
        """Env steps of uniformly random actions: ``random_steps``, else ``learning_starts``."""
        return self.learning_starts if self.random_steps is None else self.random_steps

    def _due(self, held: np.ndarray | None, age: np.ndarray, limit: int, n_envs: int) -> np.ndarray:
        """(n_envs,) bool: the envs whose ``held`` actions (or plans) need a new draw: all of
        them at the first step, otherwise those held ``limit`` steps and those whose episode
        just ended."""
        if held is None or len(held) != n_envs:
            return np.ones(n_envs, dtype=bool)
        due = age >= limit
        if len(self._episode_ended) == n_envs:
            due |= self._episode_ended
        return due

    def _random_actions(self, n_envs: int) -> np.ndarray:
        """Uniform actions, one per env (n_envs, ...) unscaled: a new draw after
        ``random_hold`` steps, or at once where the env's episode just ended."""
        due = self._due(self._random_action, self._random_age, self.random_hold, n_envs)
        if due.any():
            draws = np.array([self.action_space.sample() for _ in range(int(due.sum()))])
            if due.all():
                self._random_action, self._random_age = draws, np.zeros(n_envs, dtype=np.int64)
            else:
                assert self._random_action is not None
                self._random_action[due], self._random_age[due] = draws, 0
        assert self._random_action is not None
        self._random_age += 1
        return self._random_action.copy()

    def _planned_actions(self, n_envs: int) -> np.ndarray:
        """This step's action (n_envs, A) of each env's plan, scaled / indices: a new plan after
        ``replan_interval`` executed actions, or at once where the env's episode just ended."""
        due = self._due(self._plan, self._plan_age, self.replan_interval, n_envs)
        if due.any():
            assert self._last_obs is not None
            self.policy.set_training_mode(False)
            obs, _ = self.policy.obs_to_tensor(self._last_obs)
            model = self.policy.model_average if self.explore_with_average else None
            best = self.policy.plan(obs, deterministic=False, model=model)[0].cpu().numpy()
            if due.all():  # the first plan, and every step with replan_interval=1
                self._plan, self._plan_age = best, np.zeros(n_envs, dtype=np.int64)
            else:
                self._plan[due], self._plan_age[due] = best[due], 0
        first = self._plan[np.arange(n_envs), self._plan_age]
        self._plan_age += 1
        return first

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._episode_ended = np.array(dones, dtype=bool)

    def _on_step(self) -> None:
        """After each env step: exploration schedule, target network, logs."""
        self.exploration_rate = self.exploration_schedule(self.num_timesteps)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        if self.bootstrap and self.num_timesteps % self.target_update_interval < self.n_envs:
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
        online = policy.encode(data.bootstrap_observations)
        _, b_online = policy.model.unroll(
            *(s.repeat_interleave(candidates.shape[1], 0) for s in online),
            candidates.reshape(-1, *candidates.shape[2:]),
        )
        best = b_online[:, -1].reshape(batch, -1).argmax(dim=1)
        chosen = candidates[th.arange(batch, device=self.device), best]
        _, b_target = policy.evaluate(data.bootstrap_observations, chosen, policy.model_target)
        bootstrap = self.gamma ** data.bootstrap_steps.float() * data.bootstrap_valid
        return returns + bootstrap * b_target[:, -1]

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

    def _ensemble_loss(self, data: SequenceSamples) -> tuple[th.Tensor, dict[str, float]]:
        """Sum over members of each member's cross-entropy on its bootstrap resample (the
        stored Poisson counts weight the windows; without them, dropout alone: weight 1)."""
        logits = self.policy.member_logits(data.observations, data.actions)  # (B, N, H)
        bce = functional.binary_cross_entropy_with_logits(
            logits, data.labels.expand_as(logits), reduction="none"
        )
        weights = data.masks[None]
        if data.member_weights is not None:
            weights = weights * data.member_weights.t()[:, :, None]
        member_losses = (bce * weights).sum(dim=(1, 2)) / weights.sum(dim=(1, 2)).clamp_min(1.0)
        predicted = (logits.mean(dim=0) > 0).float()
        accuracy = ((predicted == data.labels).float() * data.masks).sum()
        return member_losses.sum(), {
            "train/collision_loss": member_losses.mean().item(),
            "train/collision_accuracy": (accuracy / data.masks.sum().clamp_min(1)).item(),
        }

    def _augmented(self, data: SequenceSamples) -> SequenceSamples:
        """The windows with their images randomly mirrored (``augment_mirror``) and shifted
        (``augment_shift``); unchanged without either."""
        if not self.augment_shift and self._action_mirror is None:
            return data
        channels_last = not is_image_space_channels_first(self.observation_space)
        images = {
            name: getattr(data, name)
            for name in ("observations", "bootstrap_observations")
            if getattr(data, name) is not None and (name == "observations" or self.bootstrap)
        }
        actions = data.actions
        if self._action_mirror is not None:
            # Copying just the mirrored rows: 0.62 against 1.05 ms with th.where (uint8, B = 32).
            rows = (th.rand(len(actions), device=actions.device) < 0.5).nonzero().squeeze(1)
            actions = actions.index_copy(0, rows, self._action_mirror(actions[rows]))
            images = {
                name: x.index_copy(0, rows, mirror_images(x[rows], channels_last))
                for name, x in images.items()
            }
        if self.augment_shift:
            images = {
                name: random_shift(x, self.augment_shift, channels_last)
                for name, x in images.items()
            }
        return data._replace(actions=actions, **images)

    def _loss(self, data: SequenceSamples) -> tuple[th.Tensor, dict[str, float]]:
        data = self._augmented(data)
        if isinstance(self.policy.model, GCGEnsemble):
            return self._ensemble_loss(data)
        y_hat, b_hat = self.policy.evaluate(data.observations, data.actions)
        logs: dict[str, float] = {}
        loss = th.zeros((), device=self.device)
        if self.objective in ("collision", "hybrid"):
            bce = functional.binary_cross_entropy_with_logits(y_hat, data.labels, reduction="none")
            collision_loss = (bce * data.masks).sum() / data.masks.sum().clamp_min(1.0)
            loss = loss + collision_loss
            logs["train/collision_loss"] = collision_loss.item()
            predicted = (y_hat > 0).float()
            accuracy = ((predicted == data.labels).float() * data.masks).sum()
            logs["train/collision_accuracy"] = (accuracy / data.masks.sum().clamp_min(1)).item()
        if self.bootstrap:
            assert data.value_masks is not None
            error = (b_hat[:, -1] - self._value_targets(data)) ** 2
            value_loss = (error * data.value_masks).sum() / data.value_masks.sum().clamp_min(1.0)
            loss = loss + value_loss
            logs["train/value_loss"] = value_loss.item()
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
        if reset_num_timesteps or self._last_obs is None:
            self._plan = None  # SB3 resets the env: the running plans end with the episodes
            if self.replay_buffer is not None:
                self.replay_buffer.cut_episodes()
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
        return [
            *super()._excluded_save_params(),
            "exploration_schedule",
            "_plan",
            "_plan_age",
            "_episode_ended",
            "_random_action",
            "_random_age",
            "_action_mirror",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
