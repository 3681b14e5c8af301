"""The generalized computation graph and the GCG policy that plans with it.

``GCGModel`` is ``G(o_t, a_t .. a_{t+H-1}) -> (y_hat, b_hat)``, each (B, H): an observation
encoder (SB3 features extractor, then an MLP) gives the initial state of an LSTM that runs over
the embedded future actions; per-step heads read the LSTM output. ``y_hat`` is a collision logit
(collision presets) and ``b_hat`` a value (value presets). One module serves every preset.

``GCGPolicy`` owns the model (and a target copy for bootstrapped presets), the optimizer and a
planner; ``predict`` plans K action sequences and returns the first action of the best (MPC).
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
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from gcg_agent.encoders import ConvEncoder
from gcg_agent.lstm_step import fused_lstm_weights, lstm_step
from gcg_agent.planners import Planner, make_planner
from gcg_agent.uncertainty import GCGEnsemble, SpeedCost, risk_estimates

__all__ = ["OBJECTIVES", "PLANNING_DTYPES", "CnnPolicy", "GCGModel", "GCGPolicy", "MlpPolicy"]

_TORCH_VERSION = tuple(int(part) for part in th.__version__.split(".")[:2])

#: Planning objectives: what a sequence's score is made of.
OBJECTIVES = ("collision", "value", "hybrid")

#: Precisions the planner may score its K sequences in (see ``GCGPolicy``'s ``planning_dtype``).
PLANNING_DTYPES = ("float32", "bfloat16")


class GCGModel(nn.Module):
    """``G(obs, actions[H]) -> (y_hat[H], b_hat[H])``.

    :param features_extractor: SB3 features extractor of the (preprocessed) observation.
    :param action_space: ``Box`` (actions in [-1, 1]) or ``Discrete`` (one-hot inputs).
    :param obs_net_arch: hidden sizes of the MLP after the features extractor.
    :param action_net_arch: hidden sizes of the per-step action embedding.
    :param rnn_units: LSTM hidden size; its initial (h, c) comes from the observation encoding.
    :param head_net_arch: hidden sizes of the y-hat and b-hat heads.
    :param activation_fn: activation between layers.
    :param dropout: drop probability before the last layer of the y-hat head (0: none).
    """

    def __init__(
        self,
        features_extractor: BaseFeaturesExtractor,
        action_space: spaces.Space,
        obs_net_arch: list[int],
        action_net_arch: list[int],
        rnn_units: int = 64,
        head_net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        head_net_arch = [32] if head_net_arch is None else head_net_arch
        self.features_extractor = features_extractor
        # Convolutions train about 25% faster on CPU with channels-last weights and inputs.
        self.channels_last = any(isinstance(m, nn.Conv2d) for m in features_extractor.modules())
        if self.channels_last:
            features_extractor.to(memory_format=th.channels_last)
        self.n_actions = int(action_space.n) if isinstance(action_space, spaces.Discrete) else 0
        action_in = self.n_actions or int(np.prod(action_space.shape))
        obs_layers = create_mlp(features_extractor.features_dim, -1, obs_net_arch, activation_fn)
        self.obs_net = nn.Sequential(*obs_layers)
        obs_out = obs_net_arch[-1] if obs_net_arch else features_extractor.features_dim
        self.initial_state = nn.Linear(obs_out, 2 * rnn_units)
        self.action_net = nn.Sequential(*create_mlp(action_in, -1, action_net_arch, activation_fn))
        action_out = action_net_arch[-1] if action_net_arch else action_in
        self.rnn = nn.LSTM(action_out, rnn_units, batch_first=True)
        y_layers = create_mlp(rnn_units, 1, head_net_arch, activation_fn)
        if dropout:
            y_layers.insert(len(y_layers) - 1, nn.Dropout(dropout))
        self.y_head = nn.Sequential(*y_layers)
        self.b_head = nn.Sequential(*create_mlp(rnn_units, 1, head_net_arch, activation_fn))
        self.rnn_units = rnn_units
        #: :meth:`rollout` scores up to this many sequences with ``nn.LSTM``'s fused kernel and
        #: more with its chunked cell loop. On a 2-core CPU, plans with the kernel take
        #: 0.68-0.87x the loop's time at 128-512 rows, 0.79-0.96x at 768, 0.92-0.97x at 1024
        #: and 1.24x at 4096 (``python -m benchmarks.rollout_paths``; ``docs/benchmarks.md``).
        self.fused_rows = 512

    def action_inputs(self, actions: th.Tensor) -> th.Tensor:
        """The action embedding's inputs for actions (..., A) in the model's action format:
        one-hot vectors (..., n) for Discrete actions (stored as their index), else unchanged."""
        if not self.n_actions:
            return actions
        return nn.functional.one_hot(actions[..., 0].long(), self.n_actions).float()

    def encode(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Initial LSTM state (h0, c0), each (B, rnn_units), from extracted features (B, F)."""
        h0, c0 = self.initial_state(self.obs_net(features)).chunk(2, dim=-1)
        return th.tanh(h0).contiguous(), c0.contiguous()

    @th.no_grad()
    def rollout(
        self,
        h0: th.Tensor,
        c0: th.Tensor,
        actions: th.Tensor,
        values: bool = True,
        chunk: int = 1024,
        fused_rows: int | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Inference-only :meth:`unroll` for planning, equal to it up to float rounding.

        Faster for thousands of sequences: it works through ``chunk`` sequences at a time so
        that the gates stay in cache, folds the input and recurrent matmuls of each step into
        one, and evaluates the heads once over every step. Up to ``fused_rows`` sequences
        (default: :attr:`fused_rows`) go through ``nn.LSTM``'s fused kernel in one call
        instead, which is faster for so few. ``h0``/``c0`` may be (1, U), shared by every
        sequence (one observation), or (N, U). Skips b-hat when ``values`` is False.
        """
        rnn, units = self.rnn, self.rnn_units
        n, horizon = actions.shape[:2]
        if n <= (self.fused_rows if fused_rows is None else fused_rows):
            out = self._lstm_outputs(h0.expand(n, units), c0.expand(n, units), actions)
            return self.y_head(out)[..., 0], self.b_head(out)[..., 0] if values else None
        actions = self.action_inputs(actions)
        weight, bias = fused_lstm_weights(rnn)  # one matmul of [x_t, h] per step
        width = rnn.input_size
        y_hat = th.empty((n, horizon), device=actions.device)
        b_hat = th.empty((n, horizon), device=actions.device) if values else None
        shared = h0.shape[0] == 1
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            rows = stop - start
            steps = actions[start:stop].transpose(0, 1).reshape(horizon * rows, -1)
            embedded = self.action_net(steps).view(horizon, rows, width)  # time-major
            hidden = th.empty((horizon, rows, units), device=actions.device)
            state = th.empty((rows, width + units), device=actions.device)
            state[:, width:] = h0 if shared else h0[start:stop]
            c = c0.expand(rows, units) if shared else c0[start:stop]
            for t in range(horizon):
                state[:, :width] = embedded[t]
                h, c = lstm_step(th.addmm(bias, state, weight), c, out=hidden[t])
                state[:, width:] = h
            # The heads once over all steps: one matmul per layer instead of one per step.
            flat = hidden.view(horizon * rows, units)
            y_hat[start:stop] = self.y_head(flat).view(horizon, rows).t()
            if b_hat is not None:
                b_hat[start:stop] = self.b_head(flat).view(horizon, rows).t()
        return y_hat, b_hat

    @th.no_grad()
    def rollout_time_major(
        self, h0: th.Tensor, c0: th.Tensor, actions: th.Tensor, values: bool = True
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """:meth:`rollout` through ``nn.LSTM``'s fused kernel in time-major order, for every
        sequence: the embedding, the kernel and the heads work on (H, N, ...) tensors, which
        saves the two transposes of ``batch_first`` (0.92x the time of the batch-first kernel
        in bfloat16 at K = 4096). The planner's path under ``planning_dtype="bfloat16"``.
        ``h0``/``c0`` (1, U) or (N, U); y_hat and b_hat (N, H), b_hat None unless ``values``.
        """
        rnn, units = self.rnn, self.rnn_units
        n, horizon = actions.shape[:2]
        steps = self.action_inputs(actions).transpose(0, 1).reshape(horizon * n, -1)
        embedded = self.action_net(steps).view(horizon, n, -1)
        state = (h0.expand(n, units)[None], c0.expand(n, units)[None])
        weights = [rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0]
        out = th.lstm(embedded, state, weights, True, 1, 0.0, False, False, False)[0]
        flat = out.view(horizon * n, units)
        y_hat = self.y_head(flat).view(horizon, n).t()
        return y_hat, self.b_head(flat).view(horizon, n).t() if values else None

    def unroll(
        self, h0: th.Tensor, c0: th.Tensor, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """Run the LSTM from (h0, c0) (N, U) over ``actions`` (N, H, A): y_hat, b_hat (N, H)."""
        out = self._lstm_outputs(h0, c0, actions)
        return self.y_head(out)[..., 0], self.b_head(out)[..., 0]

    def _lstm_outputs(self, h0: th.Tensor, c0: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``nn.LSTM``'s outputs (N, H, U) from (h0, c0) (N, U) over ``actions`` (N, H, A)."""
        embedded = self.action_net(self.action_inputs(actions))
        out, _ = self.rnn(embedded, (h0[None].contiguous(), c0[None].contiguous()))
        return out


class GCGPolicy(BasePolicy):
    """GCG policy: the computation graph, its optimizer and an MPC planner.

    :param observation_space: observation space (images channel-first, as SB3 passes them).
    :param action_space: ``Box`` or ``Discrete``.
    :param lr_schedule: learning-rate schedule (SB3).
    :param horizon: H, actions per sequence.
    :param num_samples: K, sequences the planner scores per observation.
    :param planner: ``"random_shooting"`` or ``"cem"``.
    :param planner_kwargs: extra planner settings (random shooting: hold; CEM: iterations,
        elites, init_std, smoothing).
    :param objective: ``"collision"`` (minus the summed collision probability), ``"value"``
        (b-hat after H actions) or ``"hybrid"`` (both, b-hat weighted by ``value_weight``).
    :param value_weight: weight of b-hat in the ``hybrid`` objective.
    :param speed_weight: reward per unit of normalised speed command (second action entry),
        summed over the sequence, added to the objective (0: off).
    :param use_target: also build a target copy of the model (bootstrapped presets).
    :param use_average: also keep ``model_average``, a running (Polyak) average of the model's
        weights that the algorithm updates after each gradient step; deterministic plans score
        with it, stochastic (exploration) plans with the online model.
    :param net_arch: hidden sizes of the MLP after the features extractor (default: [128] after
        the 256 units of NatureCNN or :class:`~gcg_agent.encoders.ConvEncoder`, as the paper's
        FC 256 + FC 128; [256, 128] for vector inputs).
    :param action_net_arch: hidden sizes of the action embedding (default [16, 16]).
    :param rnn_units: LSTM size (default 64, as the paper).
    :param head_net_arch: hidden sizes of the per-step heads (default [32]).
    :param activation_fn: activation function.
    :param features_extractor_class: SB3 features extractor (NatureCNN: conv 32/64/64, kernels
        8/4/3, strides 4/2/1, then FC).
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: divide images by 255.
    :param optimizer_class: optimizer (Adam).
    :param optimizer_kwargs: its keyword arguments.
    :param planner_seed: seed of the planner's samples for ``deterministic=True``.
    :param ensemble_size: B, collision models trained on their own bootstrap resamples (1: one
        model, the GCG paper). B > 1 or ``dropout > 0`` makes the model a ``GCGEnsemble``.
    :param dropout: drop probability before the last layer of the y-hat heads (0: none).
    :param mc_samples: M, dropout passes per member at planning time (1 when ``dropout`` is 0).
    :param risk_lambda: lambda_STD >= 0: plan with sigmoid(E[f] + lambda_STD * std) of the
        pre-sigmoid outputs f over members and passes (0: sigmoid(E[f])).
    :param risk_const: lambda_CONST >= 0: a constant margin added to E[f] instead (ablation).
    :param speed_cost: plan with the speed-dependent cost of
        :class:`~gcg_agent.uncertainty.SpeedCost` (a dict of its fields) instead of minus the
        summed collision probability; needs a Box action whose second entry is the speed.
    :param planning_dtype: precision of the sequence scoring at planning time: ``"float32"``
        (default) or ``"bfloat16"``, which runs the action embedding, the LSTM and the heads
        under ``torch.autocast`` (the observation encoder and the objective stay float32) and
        sends every sequence through ``nn.LSTM``'s fused kernel. On CPUs with AMX (Intel Xeon
        Sapphire Rapids and later) that cuts a K = 4096 plan's time by about a third; without
        bfloat16 matrix units it is about 10x slower (the same CPU limited to AVX2; measured on
        CPUs only). Exploration plans use it too; gradient steps are always float32. Not for
        ensembles.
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
        speed_weight: float = 0.0,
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
        if objective not in OBJECTIVES:
            raise ValueError(
                f"objective = {objective!r} is not known: must be one of {list(OBJECTIVES)}"
            )
        if speed_weight and not (
            isinstance(action_space, spaces.Box) and action_space.shape[0] >= 2
        ):
            raise ValueError(
                f"speed_weight = {speed_weight} needs a Box action space whose "
                f"second entry is the speed, got {action_space}"
            )
        if speed_cost is not None and not (
            isinstance(action_space, spaces.Box) and action_space.shape[0] >= 2
        ):
            raise ValueError(
                f"speed_cost needs a Box action space whose second entry is the speed, got "
                f"{action_space}"
            )
        self.ensemble_size, self.dropout, self.mc_samples = ensemble_size, dropout, mc_samples
        self.planning_dtype = planning_dtype
        self.risk_lambda, self.risk_const = risk_lambda, risk_const
        self.speed_cost = None if speed_cost is None else dict(speed_cost)
        self.cost = None if speed_cost is None else SpeedCost.from_kwargs(self.speed_cost)
        if net_arch is None:
            image = issubclass(features_extractor_class, (NatureCNN, ConvEncoder))
            net_arch = [128] if image else [256, 128]
        self.horizon, self.num_samples = horizon, num_samples
        self.planner_name = planner
        self.planner_kwargs = dict(planner_kwargs or {})
        self.objective, self.value_weight, self.speed_weight = objective, value_weight, speed_weight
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
        self._build(lr_schedule)

    def _make_model(self) -> GCGModel | GCGEnsemble:
        def member() -> GCGModel:
            return GCGModel(
                self.make_features_extractor(),
                self.action_space,
                self.net_arch,
                self.action_net_arch,
                self.rnn_units,
                self.head_net_arch,
                self.activation_fn,
                self.dropout,
            )

        if self.ensemble_size == 1 and not self.dropout:
            return member()
        return GCGEnsemble([member() for _ in range(self.ensemble_size)], self.dropout)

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
        if value != "float32" and (self.ensemble_size > 1 or self.dropout):
            raise ValueError(
                f"planning_dtype = {value!r} scores one model's rollout, but ensemble_size = "
                f"{self.ensemble_size} and dropout = {self.dropout} make an ensemble: use "
                "planning_dtype='float32'"
            )
        self._planning_dtype = value

    @property
    def uses_estimates(self) -> bool:
        """Whether planning scores risk estimates (ensemble, dropout, margins or speed cost)
        rather than the plain sigmoid of one model's y-hat."""
        return isinstance(self.model, GCGEnsemble) or bool(
            self.risk_lambda or self.risk_const or self.cost
        )

    def _build(self, lr_schedule: Schedule) -> None:
        self.model = self._make_model()
        self.model_target = self._make_model() if self.use_target else None
        if self.model_target is not None:
            self.model_target.load_state_dict(self.model.state_dict())
            self.model_target.train(False)
        self.model_average = self._make_model() if self.use_average else None
        if self.model_average is not None:
            self.model_average.load_state_dict(self.model.state_dict())
            self.model_average.train(False)
        kwargs = dict(self.optimizer_kwargs)
        adam = self.optimizer_class in (th.optim.Adam, th.optim.AdamW)
        if adam and not {"fused", "foreach"} & set(kwargs):
            # One fused kernel for every tensor: 3x faster steps than the per-tensor loop on
            # CPU (fused CPU Adam(W) needs torch 2.4; before it, one kernel per op for all).
            kwargs["fused" if _TORCH_VERSION >= (2, 4) else "foreach"] = True
        self.optimizer = self.optimizer_class(self.model.parameters(), lr=lr_schedule(1), **kwargs)
        # Listed once: SB3 switches the mode three times per env step and every gradient step
        # walks the tensors twice (clipping, the average); listing them once made a training
        # env step 9% faster on a 2-core CPU (docs/benchmarks.md). The modules and tensors
        # never change afterwards: loading weights copies into them.
        self._online_modules = list(self.model.modules())
        self._custom_train = any(type(m).train is not nn.Module.train for m in self._online_modules)
        self.online_parameters: list[nn.Parameter] = list(self.model.parameters())
        self.average_parameters: list[nn.Parameter] = (
            [] if self.model_average is None else list(self.model_average.parameters())
        )

    @property
    def device(self) -> th.device:
        """The device of the online model's weights (SB3's property walks the module tree)."""
        return self.online_parameters[0].device

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            horizon=self.horizon,
            num_samples=self.num_samples,
            planner=self.planner_name,
            planner_kwargs=self.planner_kwargs,
            objective=self.objective,
            value_weight=self.value_weight,
            speed_weight=self.speed_weight,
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
            risk_lambda=self.risk_lambda,
            risk_const=self.risk_const,
            speed_cost=self.speed_cost,
            planning_dtype=self.planning_dtype,
        )
        return data

    # ---- model evaluation ------------------------------------------------------------------
    def encode(
        self, obs: PyTorchObs, model: GCGModel | GCGEnsemble | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """Initial LSTM state of ``model`` (default: the online model) for observations (N, ...):
        (h0, c0), each (N, U), or (B, N, U) for an ensemble of B members."""
        model = self.model if model is None else model
        inputs = preprocess_obs(obs, self.observation_space, self.normalize_images)
        if model.channels_last and inputs.dim() == 4:
            inputs = inputs.contiguous(memory_format=th.channels_last)
        if isinstance(model, GCGEnsemble):
            states = [m.encode(m.features_extractor(inputs)) for m in model.members]
            return th.stack([s[0] for s in states]), th.stack([s[1] for s in states])
        return model.encode(model.features_extractor(inputs))

    def member_logits(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """Training forward of every ensemble member: collision logits (B, N, H) for
        observations (N, ...) and actions (N, H, A), dropout as in the current mode."""
        assert isinstance(self.model, GCGEnsemble)
        h0, c0 = self.encode(obs)
        return th.stack(
            [m.unroll(h0[i], c0[i], actions)[0] for i, m in enumerate(self.model.members)]
        )

    def evaluate(
        self, obs: PyTorchObs, actions: th.Tensor, model: GCGModel | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """``G(obs, actions)``: y_hat, b_hat (B, H) for observations (B, ...) and (B, H, A)."""
        model = self.model if model is None else model
        h0, c0 = self.encode(obs, model)
        return model.unroll(h0, c0, actions)

    def planning_model(self, deterministic: bool) -> GCGModel | GCGEnsemble:
        """The network a plan scores with: the averaged weights for deterministic plans when
        ``use_average`` is set, else the online model."""
        if deterministic and self.model_average is not None:
            return self.model_average
        return self.model

    def estimates(
        self,
        state: tuple[th.Tensor, th.Tensor],
        candidates: th.Tensor,
        scales: th.Tensor | None,
        model: GCGModel | GCGEnsemble | None = None,
    ) -> dict[str, th.Tensor]:
        """Collision ``mean``, ``std`` and ``risk`` (N, K, H) of candidates (N, K, H, A) from the
        encodings of N observations by ``model`` (default: the online model); ``scales`` are the
        ensemble's dropout scales."""
        model = self.model if model is None else model
        batch, k = candidates.shape[:2]
        if isinstance(model, GCGEnsemble):
            assert scales is not None
            h0, c0 = state if batch == 1 else (s.repeat_interleave(k, dim=1) for s in state)
            flat = candidates.reshape(batch * k, *candidates.shape[2:])
            logits = model.rollout_logits(h0, c0, flat, scales).flatten(0, 1)
        else:
            logits = self.rollout_candidates(state, candidates, model, values=False)[0][None]
        found = risk_estimates(logits, self.risk_lambda, self.risk_const)
        return {key: value.reshape(batch, k, -1) for key, value in found.items()}

    def dropout_scales(self, deterministic: bool) -> th.Tensor | None:
        """The M dropout passes of one plan (None without an ensemble); deterministic plans
        draw them from their own fixed seed, so that a plan stays a function of the obs."""
        if not isinstance(self.model, GCGEnsemble):
            return None
        generator = (
            th.Generator(device=self.device).manual_seed(self.planner_seed + 2)
            if deterministic
            else self.generator(False)
        )
        return self.model.dropout_scales(self.mc_samples, generator, self.device)

    def rollout_candidates(
        self,
        state: tuple[th.Tensor, th.Tensor],
        candidates: th.Tensor,
        model: GCGModel,
        values: bool,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """``model.rollout`` of candidates (B, K, H, A) from encodings (B, U): y_hat and b_hat
        (None unless ``values``), each (B K, H), rows ordered observation-major."""
        batch, k = candidates.shape[:2]
        h0, c0 = state if batch == 1 else (s.repeat_interleave(k, dim=0) for s in state)
        flat = candidates.reshape(batch * k, *candidates.shape[2:])
        if self.planning_dtype == "float32":
            return model.rollout(h0, c0, flat, values=values)
        # In bfloat16 nn.LSTM's fused (oneDNN) kernel beats the chunked cell loop: 16.6-20.8
        # against 29.7-31.5 ms at K = 4096 on a 2-core Xeon with AMX (the kernel is the faster
        # path at small K in float32 already).
        with th.autocast(flat.device.type, dtype=th.bfloat16):
            y_hat, b_hat = model.rollout_time_major(h0, c0, flat, values=values)
        return y_hat.float(), None if b_hat is None else b_hat.float()

    def score_sequences(
        self,
        state: tuple[th.Tensor, th.Tensor],
        candidates: th.Tensor,
        model: GCGModel | GCGEnsemble | None = None,
        scales: th.Tensor | None = None,
    ) -> th.Tensor:
        """Planning objective of candidates (B, K, H, A) from encodings (B, U) by ``model``
        (default: the online model): (B, K)."""
        model = self.model if model is None else model
        if self.uses_estimates:
            risk = self.estimates(state, candidates, scales, model)["risk"]
            if self.cost is not None:
                return -self.cost(candidates[..., 1], risk)
            return -risk.sum(dim=-1)
        assert isinstance(model, GCGModel)
        batch, k = candidates.shape[:2]
        y_hat, b_hat = self.rollout_candidates(
            state, candidates, model, values=self.objective != "collision"
        )
        if self.objective == "value":
            score = b_hat[:, -1]
        else:
            score = -th.sigmoid(y_hat).sum(dim=1)
            if self.objective == "hybrid":
                score = score + self.value_weight * b_hat[:, -1]
        score = score.reshape(batch, k)
        if self.speed_weight:
            score = score + self.speed_weight * candidates[..., 1].sum(dim=-1)
        return score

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
        self,
        obs: PyTorchObs,
        deterministic: bool = True,
        warm_start: th.Tensor | None = None,
        model: GCGModel | GCGEnsemble | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Best action sequences (B, H, A) in the model's action format, and the planner state.

        Deterministic planning draws one set of samples from a fixed seed and scores it for every
        observation, so an observation's plan does not depend on the others in the batch; it
        scores with ``model``, by default :meth:`planning_model` (the averaged weights when
        ``use_average`` is set).
        """
        model = self.planning_model(deterministic) if model is None else model
        state = self.encode(obs, model)
        scales = self.dropout_scales(deterministic)
        return self.planner.plan(
            lambda c: self.score_sequences(state, c, model, scales),
            state[0].shape[-2],
            self.generator(deterministic),
            self.device,
            warm_start,
            shared=deterministic,
        )

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        best, _ = self.plan(observation, deterministic)
        first = best[:, 0]
        return first[:, 0].long() if isinstance(self.action_space, spaces.Discrete) else first

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Plan and return the first action of the best sequence (MPC).

        ``state`` is the planner's warm start (CEM: the previous plan, shifted by one step), as a
        recurrent policy's state; it is reset where ``episode_start`` is set. Random shooting has
        no state. With ``deterministic=True`` and ``state=None`` the result is a pure function of
        the observation and the weights.
        """
        self.set_training_mode(False)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        warm = None
        if state is not None and state[0] is not None:
            warm = th.as_tensor(state[0], device=self.device)
            if episode_start is not None:
                keep = th.as_tensor(~np.asarray(episode_start, dtype=bool), device=self.device)
                width = warm.shape[-1]
                fresh = th.full_like(warm, 1.0 / width) if self.planner.discrete else 0 * warm
                warm = th.where(keep[:, None, None], warm, fresh)
        best, new_state = self.plan(obs_tensor, deterministic, warm)
        first = best[:, 0]
        if isinstance(self.action_space, spaces.Discrete):
            actions = first[:, 0].long().cpu().numpy()
        else:
            actions = self.unscale_action(first.cpu().numpy())
        if not vectorized:
            actions = actions.squeeze(axis=0)
        out_state = None if new_state is None else (new_state.cpu().numpy(),)
        return actions, out_state  # type: ignore[return-value]

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def set_training_mode(self, mode: bool) -> None:
        """Put the online model in training (dropout on) or evaluation mode. The target and the
        average always stay in evaluation mode; only the online model's modules are visited,
        which SB3 calls three times per env step. The flags are set on the listed modules directly
        unless one of them overrides ``train``."""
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
    """GCG policy for vector observations (e.g. ``depth`` or highway-env kinematics)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", FlattenExtractor)
        super().__init__(*args, **kwargs)


CnnPolicy = GCGPolicy
