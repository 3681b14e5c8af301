"""Weight-averaging ablation: one training run, evaluated with its online and averaged weights.

Runs :mod:`benchmarks.learn_gcg` (same arguments) and at every evaluation point also evaluates
exponential moving averages of the weights, one per ``--taus`` value, on the same episodes, so
that the online and averaged columns of a row come from the same training run. The averages
start from the initial weights and move ``tau`` of the way to the online weights after every
env step with a gradient step (GCG's ``average_tau`` starts with the plain mean instead, which
differs only in the first ``1 / tau`` steps). Each seed's JSON gets an ``averages`` list of
``{"env_steps": ..., "average_<tau>": metres, "distances_<tau>": [metres per episode]}`` rows
beside its ``curve``.

Usage::

    python -m benchmarks.average_ablation --taus 0.002 0.0005 --seeds 0 --steps 50000 \\
        --learning-rate 3e-4 --hold 2 --eval-hold 4 --out results/average_ablation
"""

from __future__ import annotations

import argparse
import copy
import functools
from typing import Any

import numpy as np
import torch as th

from benchmarks import learn_gcg


class AveragedDistanceEval(learn_gcg.DistanceEval):
    """:class:`~benchmarks.learn_gcg.DistanceEval` that also evaluates weight averages.

    :param taus: one exponential moving average of the weights per value, each in (0, 1].
    """

    def __init__(self, *args: Any, taus: tuple[float, ...] = (0.002,), **kwargs: Any) -> None:
        bad = [tau for tau in taus if not 0.0 < tau <= 1.0]
        if not taus or bad:
            raise ValueError(f"taus {list(taus)} are not allowed: give one or more in (0, 1]")
        super().__init__(*args, **kwargs)
        self.taus = tuple(taus)
        self.averages: dict[float, dict[str, th.Tensor]] = {}
        self.rows: list[dict[str, Any]] = []

    def _on_training_start(self) -> None:
        if self.model.policy.model_average is not None:
            raise ValueError(
                f"average_tau = {self.model.average_tau}: the ablation swaps its averages into "
                "the online model, which deterministic plans would not use; run it without "
                "--average-tau"
            )
        weights = self.model.policy.model.state_dict()
        self.averages = {tau: copy.deepcopy(weights) for tau in self.taus}

    def _on_step(self) -> bool:
        if self.model._n_updates > 0:
            online = self.model.policy.model.state_dict()
            with th.no_grad():
                for tau, average in self.averages.items():
                    for key, value in online.items():
                        if value.dtype.is_floating_point:
                            average[key].lerp_(value, tau)
        if self.num_timesteps % self.every == 0:
            self.rows.append({"env_steps": self.num_timesteps, **self._evaluate_averages()})
            means = {k: v for k, v in self.rows[-1].items() if not k.startswith("distances")}
            print(f"  seed {self.seed} averages: {means}", flush=True)
        return super()._on_step()

    def _evaluate_averages(self) -> dict[str, Any]:
        policy = self.model.policy
        online = copy.deepcopy(policy.model.state_dict())
        found: dict[str, Any] = {}
        try:
            for tau, average in self.averages.items():
                policy.model.load_state_dict(average)
                distances = [float(d) for d in self.evaluate()]
                found[f"average_{tau:g}"] = float(np.mean(distances))
                found[f"distances_{tau:g}"] = distances
        finally:
            policy.model.load_state_dict(online)
        return found

    def results(self) -> dict[str, Any]:
        return {**super().results(), "taus": list(self.taus), "averages": self.rows}


def main(argv: list[str] | None = None) -> None:
    """``--taus`` here, every other argument is :mod:`benchmarks.learn_gcg`'s."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], add_help=False)
    parser.add_argument("--taus", type=float, nargs="+", default=[0.002, 0.0005])
    args, rest = parser.parse_known_args(argv)
    learn_gcg.main(rest, functools.partial(AveragedDistanceEval, taus=tuple(args.taus)))


if __name__ == "__main__":
    main()
