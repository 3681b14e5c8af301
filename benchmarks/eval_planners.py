"""Planner ablation at evaluation time: one trained GCG model, several planners.

Loads a saved GCG model and evaluates its deterministic policy on the same episodes with each
planner setting, so the differences come from the planner alone (the weights are fixed). A
variant may end in ``@bfloat16`` to score its sequences in that precision
(``GCGPolicy.planning_dtype``; without the suffix, float32).

Usage::

    python -m benchmarks.eval_planners results/learn_gcg/model_seed_0.zip \\
        --variants random_shooting:256 random_shooting:1024 hold:4 cem:256 --eval-seed 10000
    python -m benchmarks.eval_planners MODEL --variants hold:2 hold:2@bfloat16
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import gcg_envs  # noqa: F401 - registers the env ids
from benchmarks.options import add_episode_options, require_positive
from gcg_agent import GCG
from gcg_agent.planners import make_planner
from gcg_envs.evaluation import evaluate_distance_batched


def planner_of(variant: str, model: GCG) -> Any:
    """``random_shooting:K``, ``hold:N`` (random shooting, the model's K, each action held N
    steps), ``hold:N:K`` (the same with K sequences) or ``cem:K`` (3 iterations, K / 8 elites)."""
    name, _, value = variant.partition(":")
    numbers = value.split(":")
    if not all(n.isdigit() for n in numbers) or len(numbers) > (2 if name == "hold" else 1):
        raise ValueError(
            f"variant {variant!r}: expected name:integer (hold also name:integer:integer), "
            "e.g. random_shooting:256, hold:4 or hold:4:512"
        )
    space, horizon, k = model.action_space, model.horizon, model.num_samples
    if name == "random_shooting":
        return make_planner("random_shooting", space, horizon, int(value))
    if name == "hold":
        k = int(numbers[1]) if len(numbers) == 2 else k
        return make_planner("random_shooting", space, horizon, k, hold=int(numbers[0]))
    if name == "cem":
        return make_planner(
            "cem", space, horizon, int(value), iterations=3, elites=max(1, int(value) // 8)
        )
    raise ValueError(f"variant {variant!r}: name must be random_shooting, hold or cem")


def evaluate_rows(
    model: GCG,
    envs: list[gym.Env],
    variants: list[str],
    configure: Callable[[str], None],
    seed: int,
) -> list[dict[str, Any]]:
    """One row per variant: ``configure(variant)`` sets up ``model``'s planning, then one episode
    per env runs side by side (episode i from ``reset(seed=seed + i)``), the same episodes for
    every variant. Prints each row as it is done."""
    rows = []
    for variant in variants:
        configure(variant)
        start = time.perf_counter()
        distances = evaluate_distance_batched(
            envs, lambda obs: model.predict(obs, deterministic=True)[0], seed
        )
        rows.append(
            {
                "variant": variant,
                "mean_distance": float(np.mean(distances)),
                "distances": distances,
                "seconds": time.perf_counter() - start,
            }
        )
        print(f"{variant:22s} {np.mean(distances):6.1f} m  {np.round(distances).tolist()}")
    return rows


def run(
    argv: list[str] | None,
    description: str,
    default_variant: str,
    configurer: Callable[[GCG], Callable[[str], None]],
) -> list[dict[str, Any]]:
    """The command line of the fixed-weights ablations: parse ``argv``, load the model, give
    ``configurer(model)`` each variant and evaluate (:func:`evaluate_rows`); ``--json`` writes
    the rows."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("model", type=Path)
    parser.add_argument("--variants", nargs="+", default=[default_variant])
    add_episode_options(parser)
    args = parser.parse_args(argv)
    require_positive(parser, args, ("episodes", "threads"))
    th.set_num_threads(args.threads)
    model = GCG.load(args.model, device="cpu")
    envs = [gym.make(args.env) for _ in range(args.episodes)]  # the episodes side by side
    rows = evaluate_rows(model, envs, args.variants, configurer(model), args.eval_seed)
    if args.json:
        args.json.write_text(json.dumps({"model": str(args.model), "rows": rows}, indent=1))
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    def configurer(model: GCG) -> Callable[[str], None]:
        def configure(variant: str) -> None:
            planner, _, dtype = variant.partition("@")
            model.policy.planner = planner_of(planner, model)
            model.policy.planning_dtype = dtype or "float32"

        return configure

    return run(argv, __doc__.split("\n\n")[0], "random_shooting:256", configurer)


if __name__ == "__main__":
    main()
