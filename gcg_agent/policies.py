"""The GCG policy: the computation graph, its optimizer and a model-predictive planner.

``GCGPolicy.predict`` samples K action sequences, scores them with the model and the planning
objective, and returns the first action of the best (MPC). ``CnnPolicy`` (images, NatureCNN),
``MlpPolicy`` (vectors and Discrete observations) and ``MultiInputPolicy`` (Dict observations,
SB3's ``CombinedExtractor``) are the SB3 aliases.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from gcg_agent.model import GCGModel, GCGNetwork, State
from gcg_agent.objective import Objective, SpeedCost, risk_estimates
from gcg_agent.planners import Planner, make_planner

__all__ = ["PLANNING_DTYPES", "CnnPolicy", "GCGPolicy", "MlpPolicy", "MultiInputPolicy"]

_TORCH_VERSION = tuple(int(part) for part in th.__version__.split(".")[:2])

#: Precisions the planner may score its K sequences in (see ``GCGPolicy``'s ``planning_dtype``).
PLANNING_DTYPES = ("float32", "bfloat16")


class GCGPolicy(BasePolicy):
    """GCG policy: the computation graph, its optimizer and an MPC planner.

    :class:`~gcg_agent.GCG` sets the planning and uncertainty arguments from its own (its
    docstring gives their meaning and paper values); the architecture is set through
    ``policy_kwargs``.

    :param observation_space: observation space: ``Box`` (images channel-first, as SB3 passes
        them), ``Discrete`` (one-hot encoded by SB3's ``preprocess_obs``) or a ``Dict`` of those.
    :param action_space: ``Box`` or ``Discrete``.
    :param lr_schedule: learning-rate schedule (SB3).
    :param horizon: H, actions per sequence.
    :param num_samples: K, sequences the planner scores per observation.
    :param planner: ``"random_shooting"`` or ``"cem"``.
    :param planner_kwargs: the planner's settings (random shooting: ``hold``; CEM:
        ``iterations``, ``elites``, ``init_std``, ``smoothing``).
    :param objective: ``"collision"``, ``"value"`` or ``"hybrid"``
        (:class:`~gcg_agent.objective.Objective`).
    :param value_weight: weight of b-hat in the ``hybrid`` objective.
    :param use_target: also build a target copy of the model (bootstrapped presets).
    :param use_average: also keep ``model_average``, a running average of the model's weights
        that deterministic plans score with (the algorithm updates it).
    :param net_arch: hidden sizes of the MLP after the features extractor (default: [128]
        after NatureCNN's 256 features, the paper's FC 256 + FC 128; [256, 128] otherwise).
    :param action_net_arch: hidden sizes of the action embedding (default [16, 16]).
    :param rnn_units: LSTM size (default 64, as the paper).
    :param head_net_arch: hidden sizes of the per-step heads (default [32]).
    :param activation_fn: activation function.
    :param features_extractor_class: SB3 features extractor (default NatureCNN: conv 32/64/64,
        kernels 8/4/3, strides 4/2/1, then FC 256, the paper's encoder).
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: divide images by 255.
    :param optimizer_class: optimizer (Adam).
    :param optimizer_kwargs: its keyword arguments.
    :param planner_seed: seed of the planner's samples for ``deterministic=True``.
    :param ensemble_size: B, members of the bootstrap ensemble (1: one model).
    :param dropout: drop probability before the last layer of the y-hat heads (0: none).
    :param mc_samples: M, dropout passes per member when planning.
    :param risk_lambda: lambda_STD of the risk-averse estimate.
    :param risk_const: lambda_CONST, a constant margin (ablation).
    :param speed_cost: :class:`~gcg_agent.objective.SpeedCost` fields, or None.
    :param planning_dtype: precision of the sequence scoring: ``"float32"`` (default) or
        ``"bfloat16"`` (the action embedding, the LSTM and the heads under
        ``torch.autocast``; faster only on CPUs with bfloat16 matrix units, such as AMX; see
        docs/benchmarks.md). Gradient steps are always float32.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        horizon: int = 16,
        num_samples: int = 4096,
        planner: str = "random_shooting",
        planner_kwargs: dict[str, Any] | None = None,
        objective: str = "collision",
        value_weight: float = 1.0,
        use_target: bool = False,
        use_average: bool = False,
        net_arch: list[int] | None = None,
        action_net_arch: list[int] | None = None,
        rnn_units: int = 64,
        head_net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        planner_seed: int = 0,
        ensemble_size: int = 1,
        dropout: float = 0.0,
        mc_samples: int = 1,
        risk_lambda: float = 0.0,
        risk_const: float = 0.0,
        speed_cost: dict[str, Any] | None = None,
        planning_dtype: str = "float32",
    ) -> None:
        if features_extractor_class is NatureCNN and features_extractor_kwargs is None:
            features_extractor_kwargs = {"features_dim": 256}
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=isinstance(action_space, spaces.Box),
        )
        if speed_cost is not None and not (
            isinstance(action_space, spaces.Box) and action_space.shape[0] >= 2
        ):
            raise ValueError(
                f"speed_cost needs a Box action space whose second entry is the speed, got "
                f"{action_space}"
            )
        self.speed_cost = None if speed_cost is None else dict(speed_cost)
        self.objective = Objective(
            objective,
            value_weight,
            risk_lambda,
            risk_const,
            None if speed_cost is None else SpeedCost.from_kwargs(self.speed_cost or {}),
        )
        self.ensemble_size, self.dropout, self.mc_samples = ensemble_size, dropout, mc_samples
        self.planning_dtype = planning_dtype
        if net_arch is None:
            net_arch = [128] if issubclass(features_extractor_class, NatureCNN) else [256, 128]
        self.horizon, self.num_samples = horizon, num_samples
        self.planner_name = planner
        self.planner_kwargs = dict(planner_kwargs or {})
        self.use_target, self.use_average = use_target, use_average
        self.net_arch = net_arch
        self.action_net_arch = [16, 16] if action_net_arch is None else action_net_arch
        self.rnn_units, self.head_net_arch = rnn_units, head_net_arch
        self.activation_fn = activation_fn
        self.planner_seed = planner_seed
        self.planner: Planner = make_planner(
            planner, action_space, horizon, num_samples, **self.planner_kwargs
        )
        self._generator: th.Generator | None = None
        self._warm_start: th.Tensor | None = None  # predict's planner state, in and out
        self._build(lr_schedule)

    def _make_model(self) -> GCGModel:
        def member() -> GCGNetwork:
            return GCGNetwork(
                self.make_features_extractor(),
                self.action_space,
                self.net_arch,
                self.action_net_arch,
                self.rnn_units,
                self.head_net_arch,
                self.activation_fn,
                self.dropout,
            )

        return GCGModel(member, self.ensemble_size, self.dropout)

    @property
    def planning_dtype(self) -> str:
        """Precision of the sequence scoring, one of :data:`PLANNING_DTYPES`. Settable, also
        on a loaded model (``model.policy.planning_dtype = "bfloat16"``)."""
        return self._planning_dtype

    @planning_dtype.setter
    def planning_dtype(self, value: str) -> None:
        if value not in PLANNING_DTYPES:
            raise ValueError(
                f"planning_dtype = {value!r} is not known: must be one of {list(PLANNING_DTYPES)}"
            )
        self._planning_dtype = value

    def _build(self, lr_schedule: Schedule) -> None:
        self.model = self._make_model()
        self.model_target = self._frozen_copy() if self.use_target else None
        self.model_average = self._frozen_copy() if self.use_average else None
        kwargs = dict(self.optimizer_kwargs)
        if self.optimizer_class in (th.optim.Adam, th.optim.AdamW) and not (
            {"fused", "foreach"} & set(kwargs)
        ):
            # One kernel for every tensor: 3x faster steps on CPU (fused CPU Adam needs torch 2.4).
            kwargs["fused" if _TORCH_VERSION >= (2, 4) else "foreach"] = True
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.model.parameters(), lr=lr_schedule(1), **kwargs
        )
        # Listed once: SB3 switches the mode three times per env step and every gradient step
        # walks the tensors twice (clipping, the average). Loading weights copies into them.
        self._online_modules = list(self.model.modules())
        self._custom_train = any(type(m).train is not nn.Module.train for m in self._online_modules)
        self.online_parameters: list[th.Tensor] = list(self.model.parameters())
        self.average_parameters: list[th.Tensor] = (
            [] if self.model_average is None else list(self.model_average.parameters())
        )

    def _frozen_copy(self) -> GCGModel:
        """A copy of the online model's weights, always in evaluation mode."""
        copy = self._make_model()
        copy.load_state_dict(self.model.state_dict())
        copy.train(False)
        return copy

    @property
    def device(self) -> th.device:
        """The device of the online model's weights (SB3's property walks the module tree)."""
        return self.online_parameters[0].device

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            lr_schedule=self._dummy_schedule,  # as SB3's policies: not needed to load a policy
            horizon=self.horizon,
            num_samples=self.num_samples,
            planner=self.planner_name,
            planner_kwargs=self.planner_kwargs,
            objective=self.objective.kind,
            value_weight=self.objective.value_weight,
            use_target=self.use_target,
            use_average=self.use_average,
            net_arch=self.net_arch,
            action_net_arch=self.action_net_arch,
            rnn_units=self.rnn_units,
            head_net_arch=self.head_net_arch,
            activation_fn=self.activation_fn,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            normalize_images=self.normalize_images,
            planner_seed=self.planner_seed,
            ensemble_size=self.ensemble_size,
            dropout=self.dropout,
            mc_samples=self.mc_samples,
            risk_lambda=self.objective.risk_lambda,
            risk_const=self.objective.risk_const,
            speed_cost=self.speed_cost,
            planning_dtype=self.planning_dtype,
        )
        return data

    # ---- the model ---------------------------------------------------------------------------
    def encode(self, obs: PyTorchObs, model: GCGModel | None = None) -> State:
        """Initial LSTM states (h0, c0), each (B, N, U), of ``model`` (default: the online
        model) for observations (N, ...)."""
        model = self.model if model is None else model
        inputs = preprocess_obs(obs, self.observation_space, self.normalize_images)
        if isinstance(inputs, th.Tensor) and model.channels_last and inputs.dim() == 4:
            inputs = inputs.contiguous(memory_format=th.channels_last)
        return model.encode(inputs)

    def evaluate(
        self, obs: PyTorchObs, actions: th.Tensor, model: GCGModel | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """``G(obs, actions)`` of every member: y_hat, b_hat (B, N, H) for observations
        (N, ...) and actions (N, H, A)."""
        model = self.model if model is None else model
        return model(self.encode(obs, model), actions)

    def planning_model(self, deterministic: bool) -> GCGModel:
        """The weights a plan scores with: the average for deterministic plans when
        ``use_average`` is set, else the online model."""
        if deterministic and self.model_average is not None:
            return self.model_average
        return self.model

    def dropout_scales(self, deterministic: bool) -> th.Tensor | None:
        """The M dropout passes of one plan (None without dropout); deterministic plans draw
        them from their own fixed seed, so that a plan stays a function of the observation."""
        generator = (
            th.Generator(device=self.device).manual_seed(self.planner_seed + 2)
            if deterministic
            else self.generator(False)
        )
        return self.model.dropout_scales(self.mc_samples, generator, self.device)

    def rollout(
        self,
        state: State,
        candidates: th.Tensor,
        model: GCGModel,
        scales: th.Tensor | None,
        values: bool,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Collision logit samples (S, N, K, H) and b-hat (N, K, H) (None unless ``values``)
        of candidates (N, K, H, A) from the encodings ``state`` of N observations."""
        batch, k = candidates.shape[:2]
        if state[0].shape[1] > 1:
            state = (state[0].repeat_interleave(k, dim=1), state[1].repeat_interleave(k, dim=1))
        flat = candidates.reshape(batch * k, *candidates.shape[2:])
        if self.planning_dtype == "float32":
            logits, b_hat = model.rollout(state, flat, scales, values)
        else:
            with th.autocast(flat.device.type, dtype=th.bfloat16):
                logits, b_hat = model.rollout(state, flat, scales, values)
            logits, b_hat = logits.float(), None if b_hat is None else b_hat.float()
        logits = logits.view(-1, batch, k, logits.shape[-1])
        return logits, None if b_hat is None else b_hat.view(batch, k, -1)

    def collision_estimates(
        self, state: State, candidates: th.Tensor, model: GCGModel, scales: th.Tensor | None
    ) -> dict[str, th.Tensor]:
        """Collision ``mean``, ``std`` and ``risk`` (N, K, H) of candidates (N, K, H, A)
        (:func:`~gcg_agent.objective.risk_estimates`)."""
        logits, _ = self.rollout(state, candidates, model, scales, values=False)
        return risk_estimates(logits, self.objective.risk_lambda, self.objective.risk_const)

    # ---- planning ----------------------------------------------------------------------------
    def generator(self, deterministic: bool) -> th.Generator:
        """The planner's random source: a fresh generator seeded with ``planner_seed`` when
        deterministic (one per observation), else a running stream (see :meth:`reseed`)."""
        if deterministic:
            return th.Generator(device=self.device).manual_seed(self.planner_seed)
        if self._generator is None:
            self._generator = th.Generator(device=self.device).manual_seed(self.planner_seed + 1)
        return self._generator

    def reseed(self, seed: int) -> None:
        """Restart the stochastic planning stream (the algorithm calls it with its seed)."""
        self._generator = th.Generator(device=self.device).manual_seed(int(seed))

    @th.no_grad()
    def plan(
        self, obs: PyTorchObs, deterministic: bool = True, warm_start: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Best action sequences (N, H, A) in the model's action format, and the planner state.

        Deterministic planning draws one set of samples from a fixed seed and scores it for
        every observation, so an observation's plan does not depend on the others in the
        batch; it scores with :meth:`planning_model`.
        """
        model = self.planning_model(deterministic)
        state = self.encode(obs, model)
        scales = self.dropout_scales(deterministic)

        def score(candidates: th.Tensor) -> th.Tensor:
            logits, values = self.rollout(
                state, candidates, model, scales, self.objective.needs_values
            )
            return self.objective(logits, values, candidates)

        return self.planner.plan(
            score,
            state[0].shape[1],
            self.generator(deterministic),
            self.device,
            warm_start,
            shared=deterministic,
        )

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        best, self._warm_start = self.plan(observation, deterministic, self._warm_start)
        first = best[:, 0]
        return first[:, 0].long() if isinstance(self.action_space, spaces.Discrete) else first

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Plan and return the first action of the best sequence (MPC), as SB3's ``predict``.

        ``state`` is the planner's warm start (CEM: the previous plan, shifted by one step), as
        a recurrent policy's state; it is reset where ``episode_start`` is set. Random shooting
        has no state. With ``deterministic=True`` and ``state=None`` the result is a pure
        function of the observation and the weights.
        """
        self._warm_start = None
        if state is not None and state[0] is not None:
            warm = th.as_tensor(state[0], device=self.device)
            if episode_start is not None:
                keep = th.as_tensor(~np.asarray(episode_start, dtype=bool), device=self.device)
                width = warm.shape[-1]
                fresh = th.full_like(warm, 1.0 / width) if self.planner.discrete else 0 * warm
                warm = th.where(keep[:, None, None], warm, fresh)
            self._warm_start = warm
        actions, _ = super().predict(observation, None, episode_start, deterministic)
        new_state, self._warm_start = self._warm_start, None
        return actions, None if new_state is None else (new_state.cpu().numpy(),)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def set_training_mode(self, mode: bool) -> None:
        """Put the online model in training (dropout on) or evaluation mode. The target and the
        average always stay in evaluation mode. SB3 calls this three times per env step, so the
        flags are set on the listed modules directly unless one of them overrides ``train``."""
        self.training = mode
        if self._custom_train:
            self.model.train(mode)
        else:
            for module in self._online_modules:  # 10x faster than nn.Module.__setattr__
                object.__setattr__(module, "training", mode)
        for frozen in (self.model_target, self.model_average):
            if frozen is not None and frozen.training:  # e.g. after nn.Module.train()
                frozen.train(False)


class MlpPolicy(GCGPolicy):
    """GCG policy for vector observations (e.g. ``depth`` or highway-env kinematics) and
    Discrete ones (one-hot)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", FlattenExtractor)
        super().__init__(*args, **kwargs)


class MultiInputPolicy(GCGPolicy):
    """GCG policy for Dict observations, e.g. a camera image and the robot's state: SB3's
    ``CombinedExtractor`` (NatureCNN for each image key, flattened vectors, concatenated)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(*args, **kwargs)


CnnPolicy = GCGPolicy
