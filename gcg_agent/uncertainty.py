"""Uncertainty-aware collision prediction: bootstrap ensembles with MC dropout, risk-averse
estimates and a speed-dependent collision cost.

Paper: Kahn, Villaflor, Pong, Abbeel, Levine, "Uncertainty-Aware Reinforcement Learning for
Collision Avoidance", 2017, https://arxiv.org/abs/1702.01182

* :class:`GCGEnsemble` holds B :class:`~gcg_agent.policies.GCGModel` members. Each is trained on
  its own bootstrap resample of the replay data: every stored transition carries B Poisson(1)
  counts (:func:`bootstrap_counts`), the online approximation of sampling with replacement, that
  weight its loss per member. The y-hat heads have dropout before their last layer.
* At planning time the members run as one batched forward (stacked weights, ``baddbmm``) and
  dropout stays on for M passes. A pass drops the same hidden units for every candidate sequence
  and step (one sampled network per pass, as MC dropout samples weights), so the M passes only
  repeat the head's last layer: one (B, n, hidden) x (B, hidden, M) product per step.
  Without dropout (one pass) each member plans with its own ``rollout`` instead, whose
  ``nn.LSTM`` kernel is faster for the few hundred sequences of a training plan.
* :func:`risk_estimates` turns the B x M pre-sigmoid outputs ``f`` into ``mean`` = sigmoid(E[f]),
  ``std`` = sqrt(Var[f]) and ``risk`` = sigmoid(E[f] + lambda_STD * std + lambda_CONST).
* :class:`SpeedCost` is the planning cost ``C = C_task + risk * C_coll(v)`` with
  ``C_coll = collision_weight * v ** power`` and ``C_task = task_weight * (v - target_speed)^2``
  per step, ``v`` the commanded speed [m/s].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from torch import nn

from gcg_agent.lstm_step import fused_lstm_weights, lstm_step

__all__ = ["GCGEnsemble", "SpeedCost", "bootstrap_counts", "risk_estimates"]


def bootstrap_counts(rng: np.random.Generator, shape: tuple[int, ...], members: int) -> np.ndarray:
    """Poisson(1) counts of shape ``shape + (members,)``, uint8: how often each member's
    bootstrap resample holds each transition (about 37% of them not at all)."""
    return np.minimum(rng.poisson(1.0, size=(*shape, members)), 255).astype(np.uint8)


def risk_estimates(
    logits: th.Tensor, risk_lambda: float = 0.0, risk_const: float = 0.0
) -> dict[str, th.Tensor]:
    """Collision estimates from samples of the pre-sigmoid output.

    :param logits: ``f``, shape (S, ...) with S = members x dropout passes.
    :param risk_lambda: lambda_STD >= 0, the weight of the spread.
    :param risk_const: lambda_CONST >= 0, a constant margin (the seed paper's ablation).
    :return: ``mean`` = sigmoid(E[f]), ``std`` = sqrt(Var[f]) (population variance over the S
        samples), ``risk`` = sigmoid(E[f] + risk_lambda * std + risk_const); each (...).
    """
    mean = logits.mean(dim=0)
    std = logits.var(dim=0, correction=0).sqrt() if logits.shape[0] > 1 else th.zeros_like(mean)
    return {
        "mean": th.sigmoid(mean),
        "std": std,
        "risk": th.sigmoid(mean + risk_lambda * std + risk_const),
    }


@dataclass(frozen=True)
class SpeedCost:
    """Planning cost of a sequence with commanded speeds (the seed paper's speed-dependent cost).

    Per step: ``task_weight * (v - target_speed)^2 + risk * collision_weight * v ** power``,
    summed over the H steps; the planner maximises minus the cost.

    :param speed_range: [m/s] the speeds of the normalised speed action -1 and +1 (the env's
        ``config["action"]["speed_range"]``).
    :param target_speed: [m/s] the speed the task rewards (default: the top of the range).
    :param task_weight: weight of the task cost [1 / (m/s)^2].
    :param collision_weight: lambda_COLL, the collision cost per (m/s)^power.
    :param power: exponent of the speed in the collision cost (2: kinetic energy).
    """

    speed_range: tuple[float, float]
    target_speed: float | None = None
    task_weight: float = 1.0
    collision_weight: float = 10.0
    power: float = 2.0

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> SpeedCost:
        """Validated cost from a ``speed_cost`` dict; errors name the bad key and value."""
        allowed = {"speed_range", "target_speed", "task_weight", "collision_weight", "power"}
        unknown = sorted(set(kwargs) - allowed)
        if unknown:
            raise ValueError(f"speed_cost keys {unknown} are not known: allowed {sorted(allowed)}")
        if "speed_range" not in kwargs:
            raise ValueError(
                "speed_cost needs 'speed_range': [min, max] in m/s, the speeds of the "
                "normalised speed action -1 and +1"
            )
        low, high = _pair(kwargs["speed_range"])
        target = kwargs.get("target_speed")
        cost = cls(
            (low, high),
            None if target is None else float(target),
            float(kwargs.get("task_weight", 1.0)),
            float(kwargs.get("collision_weight", 10.0)),
            float(kwargs.get("power", 2.0)),
        )
        for name in ("task_weight", "collision_weight", "power"):
            value = getattr(cost, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"speed_cost[{name!r}] = {value!r} must be a finite number >= 0")
        if cost.target_speed is not None and not low <= cost.target_speed <= high:
            raise ValueError(
                f"speed_cost['target_speed'] = {cost.target_speed!r} must lie in speed_range "
                f"[{low}, {high}] m/s"
            )
        return cost

    @property
    def target(self) -> float:
        return self.speed_range[1] if self.target_speed is None else self.target_speed

    def speeds(self, normalised: th.Tensor) -> th.Tensor:
        """[m/s] speeds of normalised speed actions in [-1, 1]."""
        low, high = self.speed_range
        return low + (normalised + 1.0) * 0.5 * (high - low)

    def __call__(self, normalised_speed: th.Tensor, risk: th.Tensor) -> th.Tensor:
        """Cost (..., ) of sequences from speed actions and risks, each (..., H)."""
        v = self.speeds(normalised_speed)
        task = self.task_weight * (v - self.target) ** 2
        return (task + risk * self.collision_weight * v**self.power).sum(dim=-1)


def _pair(value: Any) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        low = high = math.nan
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low < high):
        raise ValueError(
            f"speed_cost['speed_range'] = {value!r} must be [min, max] in m/s with 0 <= min < max"
        )
    return low, high


class GCGEnsemble(nn.Module):
    """B collision models evaluated together.

    :param members: the B :class:`~gcg_agent.policies.GCGModel` (same architecture, own
        weights); their y-hat heads end with ``Dropout(dropout)`` before the last ``Linear``
        when ``dropout > 0``.
    :param dropout: the drop probability of the heads' last hidden layer, in [0, 1).
    """

    def __init__(self, members: Sequence[nn.Module], dropout: float = 0.0) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)
        self.dropout = float(dropout)
        first = self.members[0]
        self.n_actions, self.rnn_units = first.n_actions, first.rnn_units
        self.channels_last = first.channels_last

    def __len__(self) -> int:
        return len(self.members)

    def _stacked_linear(self, index: int) -> tuple[th.Tensor, th.Tensor]:
        """Weights (B, in, out) and biases (B, 1, out) of layer ``index`` of every y-head."""
        layers = [m.y_head[index] for m in self.members]
        return (
            th.stack([layer.weight.t() for layer in layers]),
            th.stack([layer.bias for layer in layers])[:, None],
        )

    def dropout_scales(self, passes: int, generator: th.Generator, device: th.device) -> th.Tensor:
        """Kept-unit scales (B, hidden, M) of M dropout passes: 0 or 1 / (1 - p); ones when
        ``dropout`` is 0 (then one pass)."""
        hidden = self.members[0].y_head[-1].in_features
        shape = (len(self), hidden, passes if self.dropout else 1)
        if not self.dropout:
            return th.ones(shape, device=device)
        keep = th.rand(shape, generator=generator, device=device) >= self.dropout
        return keep.float() / (1.0 - self.dropout)

    @th.no_grad()
    def rollout_logits(
        self,
        h0: th.Tensor,
        c0: th.Tensor,
        actions: th.Tensor,
        scales: th.Tensor,
        chunk: int = 512,
    ) -> th.Tensor:
        """Pre-sigmoid collision outputs of every member and dropout pass.

        :param h0: initial LSTM states (B, 1, U) (one observation) or (B, n, U).
        :param c0: the same for the cell state.
        :param actions: candidate sequences (n, H, A) in the model's action format.
        :param scales: dropout scales (B, hidden, M) from :meth:`dropout_scales` (ones, M = 1,
            without dropout).
        :param chunk: sequences per block of the dropout path (keeps the gates in cache).
        :return: ``f`` of shape (B, M, n, H).
        """
        if not self.dropout:
            # One pass: each member's own rollout, which uses nn.LSTM's fused kernel for few
            # sequences (B = 2, K = 256: 6.2-6.4 against 7.7-9.3 ms per plan, 2-core Xeon).
            return th.stack(
                [
                    m.rollout(h0[i], c0[i], actions, values=False)[0]
                    for i, m in enumerate(self.members)
                ]
            )[:, None]
        first = self.members[0]
        actions = first.action_inputs(actions)
        members, units = len(self), self.rnn_units
        n, horizon = actions.shape[:2]
        width = first.rnn.input_size
        fused = [fused_lstm_weights(m.rnn) for m in self.members]
        weight = th.stack([w for w, _ in fused])  # (B, width + U, 4U)
        bias = th.stack([b for _, b in fused])[:, None]
        head = list(first.y_head)
        linear_at = [i for i, layer in enumerate(head) if isinstance(layer, nn.Linear)]
        hidden_layers = {i: self._stacked_linear(i) for i in linear_at[:-1]}
        last_w, last_b = self._stacked_linear(linear_at[-1])  # (B, hidden, 1), (B, 1, 1)
        pass_w = last_w * scales  # (B, hidden, M)
        out = th.empty((members, scales.shape[-1], n, horizon), device=actions.device)
        shared = h0.shape[1] == 1
        embedded_all = th.stack(
            [m.action_net(actions.reshape(n * horizon, -1)) for m in self.members]
        ).view(members, n, horizon, width)
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            rows = stop - start
            embedded = embedded_all[:, start:stop]
            state = th.empty((members, rows, width + units), device=actions.device)
            state[..., width:] = h0 if shared else h0[:, start:stop]
            c = c0.expand(members, rows, units) if shared else c0[:, start:stop]
            for t in range(horizon):
                state[..., :width] = embedded[:, :, t]
                h, c = lstm_step(th.baddbmm(bias, state, weight), c)
                state[..., width:] = h
                x = h
                for index, layer in enumerate(head[: linear_at[-1]]):
                    if isinstance(layer, nn.Linear):
                        w, b = hidden_layers[index]
                        x = th.baddbmm(b, x, w)
                    elif not isinstance(layer, nn.Dropout):
                        x = layer(x)
                out[:, :, start:stop, t] = th.baddbmm(last_b, x, pass_w).transpose(1, 2)
        return out
