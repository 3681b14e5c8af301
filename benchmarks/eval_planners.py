"""Planner ablation at evaluation time: one trained GCG model, several planners.

Loads a saved GCG model and evaluates its deterministic policy on the same episodes with each
planner setting, so the differences come from the planner alone (the weights are fixed).

Usage::

    python -m benchmarks.eval_planners results/learn_gcg/model_seed_0.zip \\
        --variants random_shooting:256 random_shooting:1024 hold:4 cem:256 --eval-seed 10000
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import gcg_envs  # noqa: F401 - registers the env ids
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


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--env", default="GCGHallway-v0")
    parser.add_argument("--variants", nargs="+", default=["random_shooting:256"])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--eval-seed", type=int, default=10_000, help="episode i: seed + i")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    model = GCG.load(args.model, device="cpu")
    envs = [gym.make(args.env) for _ in range(args.episodes)]  # the episodes side by side
    rows = []
    for variant in args.variants:
        model.policy.planner = planner_of(variant, model)
        start = time.perf_counter()
        distances = evaluate_distance_batched(
            envs, lambda obs: model.predict(obs, deterministic=True)[0], args.eval_seed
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
    if args.json:
        args.json.write_text(json.dumps({"model": str(args.model), "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
