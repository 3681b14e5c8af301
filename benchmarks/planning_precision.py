"""Planning in bfloat16 against float32: does the cheaper precision pick the same sequences?

Drives a saved GCG model with its own deterministic (float32) policy and, at every observation it
visits, scores one candidate set of K sequences (the deterministic draw of random shooting with
``--num-samples`` and ``--hold``) in float32 and in bfloat16 (``GCGPolicy.planning_dtype``).
Reports how often the two pick the same sequence, the regret of the bfloat16 pick under the
float32 objective (the float32 best score minus the float32 score of the bfloat16 pick; the
objective is minus the summed collision probability over H steps), the spread of the float32
scores (best minus median) for scale, and the median time of the two scorings.

Usage::

    python -m benchmarks.planning_precision docs/results/learn_gcg_average_intel/model_seed_0.zip \\
        --num-samples 4096 --hold 1 --steps 300 --eval-seed 40000 --threads 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import gcg_envs  # noqa: F401 - registers the env ids
from benchmarks.options import require_positive
from gcg_agent import GCG
from gcg_agent.planners import make_planner


def compare(model: GCG, obs: np.ndarray, candidates: th.Tensor) -> dict[str, float]:
    """Scores of ``candidates`` (1, K, H, A) for one observation in both precisions."""
    policy = model.policy
    net = policy.planning_model(True)
    state = policy.encode(policy.obs_to_tensor(obs)[0], net)
    scores, seconds = {}, {}
    for dtype in ("float32", "bfloat16"):
        policy.planning_dtype = dtype
        start = time.perf_counter()
        scores[dtype] = policy.score_sequences(state, candidates, net)[0]
        seconds[dtype] = time.perf_counter() - start
    policy.planning_dtype = "float32"
    full, low = scores["float32"], scores["bfloat16"]
    pick = int(low.argmax())
    return {
        "same": float(pick == int(full.argmax())),
        "regret": float(full.max() - full[pick]),
        "spread": float(full.max() - full.median()),
        "ms_float32": seconds["float32"] * 1e3,
        "ms_bfloat16": seconds["bfloat16"] * 1e3,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--env", default="GCGHallway-v0")
    parser.add_argument("--num-samples", type=int, default=4096)
    parser.add_argument("--hold", type=int, default=1)
    parser.add_argument("--steps", type=int, default=300, help="observations compared")
    parser.add_argument("--eval-seed", type=int, default=40_000, help="episode i: seed + i")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    require_positive(parser, args, ("num_samples", "hold", "steps", "threads"))
    th.set_num_threads(args.threads)
    env = gym.make(args.env)
    model = GCG.load(args.model, env=env, device="cpu")
    policy = model.policy
    if policy.planning_dtype != "float32":
        parser.error(f"{args.model} plans in {policy.planning_dtype}: compare a float32 model")
    planner = make_planner(
        "random_shooting", model.action_space, model.horizon, args.num_samples, hold=args.hold
    )
    candidates = planner.uniform((1, args.num_samples), policy.generator(True), policy.device)
    rows, episode = [], 0
    obs, _ = env.reset(seed=args.eval_seed)
    with th.no_grad():
        for _ in range(args.steps):
            rows.append(compare(model, obs, candidates))
            obs, _, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            if terminated or truncated:
                episode += 1
                obs, _ = env.reset(seed=args.eval_seed + episode)
    result = {
        "model": str(args.model),
        "num_samples": args.num_samples,
        "hold": args.hold,
        "steps": args.steps,
        "episodes_started": episode + 1,
        "threads": args.threads,
        "same_pick": statistics.mean(r["same"] for r in rows),
        "regret_mean": statistics.mean(r["regret"] for r in rows),
        "regret_max": max(r["regret"] for r in rows),
        "spread_median": statistics.median(r["spread"] for r in rows),
        "ms_float32_median": statistics.median(r["ms_float32"] for r in rows),
        "ms_bfloat16_median": statistics.median(r["ms_bfloat16"] for r in rows),
    }
    print(
        "| K | hold | observations | same pick | mean regret | max regret | median spread | "
        "float32 ms | bfloat16 ms |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {args.num_samples} | {args.hold} | {args.steps} | {result['same_pick']:.1%} | "
        f"{result['regret_mean']:.2g} | {result['regret_max']:.2g} | "
        f"{result['spread_median']:.3g} | {result['ms_float32_median']:.1f} | "
        f"{result['ms_bfloat16_median']:.1f} |"
    )
    if args.json:
        args.json.write_text(json.dumps({**result, "rows": rows}, indent=1))
    return result


if __name__ == "__main__":
    main()
