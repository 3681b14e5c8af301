"""How a planner scores action sequences: collision, value, hybrid, risk and speed cost.

The GCG paper (Kahn et al., ICRA 2018, https://arxiv.org/abs/1709.10489) scores a sequence by
minus its summed collision probabilities (``collision``), by the value b-hat after H actions
(``value``, the double-Q presets) or by both (``hybrid``). The uncertainty-aware paper (Kahn et
al. 2017, https://arxiv.org/abs/1702.01182) replaces the probability by a risk-averse estimate
over the samples of a bootstrap ensemble with MC dropout (:func:`risk_estimates`) and the sum by
a speed-dependent cost (:class:`SpeedCost`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch as th

__all__ = ["OBJECTIVES", "Objective", "SpeedCost", "risk_estimates"]

#: What a sequence's score is made of.
OBJECTIVES = ("collision", "value", "hybrid")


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
    if logits.shape[0] == 1:  # one model, one pass: no spread
        mean, std = logits[0], th.zeros_like(logits[0])
    else:
        mean, std = logits.mean(dim=0), logits.var(dim=0, correction=0).sqrt()
    margin = mean + risk_lambda * std + risk_const if risk_lambda or risk_const else mean
    return {"mean": th.sigmoid(mean), "std": std, "risk": th.sigmoid(margin)}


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
        low, high = _speed_range(kwargs["speed_range"])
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
        """[m/s] the speed the task cost rewards."""
        return self.speed_range[1] if self.target_speed is None else self.target_speed

    def speeds(self, normalised: th.Tensor) -> th.Tensor:
        """[m/s] speeds of normalised speed actions in [-1, 1]."""
        low, high = self.speed_range
        return low + (normalised + 1.0) * 0.5 * (high - low)

    def __call__(self, normalised_speed: th.Tensor, risk: th.Tensor) -> th.Tensor:
        """Cost (...,) of sequences from speed actions and risks, each (..., H)."""
        v = self.speeds(normalised_speed)
        task = self.task_weight * (v - self.target) ** 2
        return (task + risk * self.collision_weight * v**self.power).sum(dim=-1)


def _speed_range(value: Any) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        low = high = math.nan
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low < high):
        raise ValueError(
            f"speed_cost['speed_range'] = {value!r} must be [min, max] in m/s with 0 <= min < max"
        )
    return low, high


@dataclass(frozen=True)
class Objective:
    """The score of candidate sequences, higher is better.

    :param kind: ``"collision"`` (minus the summed collision risk, or minus ``speed_cost``),
        ``"value"`` (b-hat after H actions) or ``"hybrid"`` (the collision score plus
        ``value_weight`` times b-hat after H actions).
    :param value_weight: weight of b-hat in the hybrid score.
    :param risk_lambda: lambda_STD of :func:`risk_estimates`.
    :param risk_const: lambda_CONST of :func:`risk_estimates`.
    :param speed_cost: the speed-dependent cost, or None (the GCG paper's sum of risks).
    """

    kind: str = "collision"
    value_weight: float = 1.0
    risk_lambda: float = 0.0
    risk_const: float = 0.0
    speed_cost: SpeedCost | None = None

    def __post_init__(self) -> None:
        if self.kind not in OBJECTIVES:
            raise ValueError(
                f"objective = {self.kind!r} is not known: must be one of {list(OBJECTIVES)}"
            )

    @property
    def needs_values(self) -> bool:
        """Whether the score reads b-hat."""
        return self.kind != "collision"

    def __call__(
        self, logits: th.Tensor, values: th.Tensor | None, actions: th.Tensor
    ) -> th.Tensor:
        """Scores (N, K) of candidates.

        :param logits: collision logit samples (S, N, K, H) (S = members x dropout passes).
        :param values: b-hat (N, K, H), needed unless ``kind == "collision"``.
        :param actions: the candidates (N, K, H, A), normalised; the speed is entry 1.
        """
        if self.kind == "value":
            assert values is not None
            return values[..., -1]
        risk = risk_estimates(logits, self.risk_lambda, self.risk_const)["risk"]
        if self.speed_cost is not None:
            score = -self.speed_cost(actions[..., 1], risk)
        else:
            score = -risk.sum(dim=-1)
        if self.kind == "hybrid":
            assert values is not None
            score = score + self.value_weight * values[..., -1]
        return score
