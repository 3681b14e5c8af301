"""Planner probes on fixed weights: candidate sets, selection rules and objectives that GCG's
planner does not offer, each tried at evaluation only.

Like ``benchmarks.eval_planners``: one saved model, the same episodes for every variant, so the
differences come from the planning alone. A variant is ``base`` (random shooting with each
sampled action held 4 steps, K = 256, the learning benchmark's evaluation planner) or
comma-separated ``key=value`` changes to it:

- ``hold=N``, ``k=K``: random shooting's hold and sample count.
- ``obj=firstP``: score only the first P of the H steps (minus the summed collision
  probability of steps 1..P); ``obj=discG``: minus the sum of ``G**t p_t``; ``obj=last``: minus
  the probability of the last step alone (a collision within H).
- ``sobol=1``: the K candidates from a scrambled Sobol sequence (seed 0) instead of uniform draws.
- ``select=topk,topk=N``: execute the mean of the N best sequences' first actions.
- ``robust=D``: score each candidate by the worst of itself and its copies shifted by +D and -D
  in every action entry (clipped to [-1, 1]): 3 K rollouts.
- ``seg=L1-L2-...``: piecewise-constant candidates with these segment lengths (summing to H),
  e.g. ``seg=2-2-4-8``: fine steps first, coarse ones later; overrides ``hold``.
- ``holds=N1-N2-...``: one candidate set of K sequences split evenly among these holds (the
  first gets the remainder), e.g. ``holds=2-4``: K / 2 held 2 steps and K / 2 held 4, so the
  model picks the hold in each plan; overrides ``hold``.
- ``steer=W``: subtract ``W`` times the mean absolute action over the H steps (a preference
  for going straight where the collision estimates tie); ``smooth=W``: subtract ``W`` times the
  mean absolute change between consecutive actions of a sequence.

Usage::

    python -m benchmarks.planner_probes docs/results/learn_gcg_avg/model_seed_0.zip \\
        --variants base obj=first8 robust=0.15 --eval-seed 30000 --threads 1
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th
from gymnasium import spaces

from benchmarks.eval_planners import run
from gcg_agent import GCG
from gcg_agent.planners import RandomShooting, ScoreFn

KEYS = ("hold", "k", "obj", "sobol", "select", "topk", "robust", "steer", "smooth", "seg", "holds")


class ProbePlanner(RandomShooting):
    """Random shooting with a Sobol candidate set, top-k averaging or a worst-of-three score.

    :param sobol: draw the candidates from a scrambled Sobol sequence (seed 0).
    :param topk: execute the mean of the ``topk`` best sequences (0: the best one).
    :param robust: score shift D for the worst-of-three score (0: off).
    :param segments: piecewise-constant candidates with these segment lengths (steps).
    :param holds: split the ``num_samples`` candidates evenly among these holds (steps).
    """

    def __init__(
        self,
        action_space: spaces.Space,
        horizon: int,
        num_samples: int,
        hold: int,
        sobol: bool = False,
        topk: int = 0,
        robust: float = 0.0,
        segments: tuple[int, ...] = (),
        holds: tuple[int, ...] = (),
    ) -> None:
        super().__init__(action_space, horizon, num_samples, hold)
        if self.discrete:
            raise ValueError("planner probes need a Box action space")
        if segments and (sum(segments) != horizon or min(segments) < 1):
            raise ValueError(f"seg={segments}: positive lengths summing to H = {horizon} needed")
        if sobol + bool(segments) + bool(holds) > 1:
            raise ValueError(
                f"sobol={sobol}, seg={segments}, holds={holds}: each sets the whole candidate "
                "set, give at most one"
            )
        if holds and (min(holds) < 1 or len(holds) > num_samples):
            raise ValueError(f"holds={holds}: 1 to K = {num_samples} holds of at least 1 step")
        self.sobol, self.topk, self.robust, self.segments = sobol, topk, robust, segments
        self.holds = holds

    def plan(
        self,
        score: ScoreFn,
        batch: int,
        generator: th.Generator,
        device: th.device,
        warm_start: th.Tensor | None = None,
        shared: bool = False,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        if self.sobol:
            segments = -(-self.horizon // self.hold)
            engine = th.quasirandom.SobolEngine(segments * self.action_dim, scramble=True, seed=0)
            draws = engine.draw(self.num_samples).view(self.num_samples, segments, -1) * 2 - 1
            candidates = draws.repeat_interleave(self.hold, dim=-2)[None, :, : self.horizon]
        elif self.segments:
            shape = (1, self.num_samples, len(self.segments), self.action_dim)
            draws = th.rand(shape, generator=generator, device=device) * 2.0 - 1.0
            lengths = th.tensor(self.segments, device=device)
            candidates = draws.repeat_interleave(lengths, dim=-2)
        elif self.holds:
            counts = [self.num_samples // len(self.holds)] * len(self.holds)
            counts[0] += self.num_samples - sum(counts)
            pairs = zip(counts, self.holds, strict=True)
            parts = [self.uniform((1, n), generator, device, hold) for n, hold in pairs]
            candidates = th.cat(parts, dim=1)
        else:
            candidates = self.uniform((1, self.num_samples), generator, device, self.hold)
        candidates = candidates.expand(batch, *candidates.shape[1:])
        if self.robust:
            shifted = [candidates, (candidates + self.robust).clamp(-1, 1)]
            shifted.append((candidates - self.robust).clamp(-1, 1))
            scores = score(th.cat(shifted, dim=1)).view(batch, 3, -1).min(dim=1).values
        else:
            scores = score(candidates)
        if not self.topk:
            return candidates[th.arange(batch, device=device), scores.argmax(dim=1)], None
        top = scores.topk(self.topk, dim=1).indices
        weights = th.zeros_like(scores).scatter_(1, top, 1.0 / self.topk)
        return (weights[:, :, None, None] * candidates).sum(dim=1), None


def objective_score(model: GCG, name: str) -> Callable[..., th.Tensor]:
    """A ``score_sequences`` replacement for the collision objective ``name`` (see the module
    docstring): (B, K) scores of candidates (B, K, H, A)."""
    policy = model.policy
    if name.startswith("first"):
        steps = int(name[5:])

        def first(state: Any, candidates: th.Tensor, net: Any = None, scales: Any = None) -> Any:
            return type(policy).score_sequences(policy, state, candidates[:, :, :steps], net)

        return first

    def weighted(state: Any, candidates: th.Tensor, net: Any = None, scales: Any = None) -> Any:
        net = policy.model if net is None else net
        batch, k = candidates.shape[:2]
        p = th.sigmoid(policy.rollout_candidates(state, candidates, net, values=False)[0])
        if name == "last":
            return -p[:, -1].reshape(batch, k)
        weights = float(name[4:]) ** th.arange(p.shape[1], dtype=p.dtype)
        return -(p * weights).sum(dim=1).reshape(batch, k)

    if name == "last" or name.startswith("disc"):
        return weighted
    raise ValueError(f"obj={name!r}: must be firstP, discG or last")


def with_action_costs(score: Callable[..., th.Tensor], steer: float, smooth: float) -> Any:
    """``score`` minus ``steer`` x mean |a_t| and ``smooth`` x mean |a_t - a_(t-1)| of each
    candidate (B, K, H, A), both averaged over steps and action entries."""

    def costed(state: Any, candidates: th.Tensor, net: Any = None, scales: Any = None) -> Any:
        cost = steer * candidates.abs().mean(dim=(-2, -1))
        if smooth:
            cost = cost + smooth * candidates.diff(dim=-2).abs().mean(dim=(-2, -1))
        return score(state, candidates, net, scales) - cost

    return costed


def step_counts(key: str, text: str) -> tuple[int, ...]:
    """``"2-2-4-8"`` -> (2, 2, 4, 8); a ValueError naming ``key`` and ``text`` if it is not such
    a list (``key`` is the variant key it came with: ``seg`` or ``holds``)."""
    if not all(n.isdigit() for n in text.split("-")):
        raise ValueError(f"{key}={text!r}: expected step counts joined by '-', e.g. 2-2-4-8")
    return tuple(int(n) for n in text.split("-"))


def configurer(model: GCG) -> Callable[[str], None]:
    """Sets ``model``'s planner and objective for each variant."""
    policy = model.policy

    def configure(variant: str) -> None:
        parts = {} if variant == "base" else dict(p.split("=", 1) for p in variant.split(","))
        unknown = sorted(set(parts) - set(KEYS))
        if unknown:
            raise ValueError(f"variant {variant!r}: unknown keys {unknown}, allowed: {KEYS}")
        policy.planner = ProbePlanner(
            model.action_space,
            model.horizon,
            int(parts.get("k", 256)),
            int(parts.get("hold", 4)),
            sobol=parts.get("sobol") == "1",
            topk=int(parts.get("topk", 8)) if parts.get("select") == "topk" else 0,
            robust=float(parts.get("robust", 0.0)),
            segments=step_counts("seg", parts["seg"]) if "seg" in parts else (),
            holds=step_counts("holds", parts["holds"]) if "holds" in parts else (),
        )
        policy.__dict__.pop("score_sequences", None)  # back to the class's objective
        if "obj" in parts:
            policy.score_sequences = objective_score(model, parts["obj"])  # type: ignore[method-assign]
        steer, smooth = float(parts.get("steer", 0.0)), float(parts.get("smooth", 0.0))
        if steer or smooth:
            policy.score_sequences = with_action_costs(policy.score_sequences, steer, smooth)  # type: ignore[method-assign]

    return configure


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    return run(argv, __doc__.split("\n\n")[0], "base", configurer)


if __name__ == "__main__":
    main()
