"""Ensemble planning cost: ms per plan of a B-member ensemble with M dropout passes against the
single GCG model at the same K and H, measured in the same run.

Target (uncertainty issue): B = 5 members with M = 10 passes plan in at most 1.5 x B times the
single model's time, i.e. ``ratio / B <= 1.5``.

Usage::

    python -m benchmarks.ensemble_latency                       # K = 4096, H = 16, B = 5, M = 10
    python -m benchmarks.ensemble_latency --num-samples 1024 --members 3 --mc-samples 4
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
from pathlib import Path

import gymnasium as gym
import torch as th

import gcg_envs
from benchmarks.options import require_positive
from benchmarks.planner_latency import best_ms, print_header
from gcg_agent import GCG
from gcg_bench.results import atomic_write_json, machine


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-samples", type=int, default=4096)
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--mc-samples", type=int, default=10)
    parser.add_argument("--dropout", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    require_positive(
        parser, args, ("num_samples", "horizon", "members", "mc_samples", "repeats", "threads")
    )
    th.set_num_threads(args.threads)
    env = gym.make("GCGHallway-v0")
    obs, _ = env.reset(seed=0)
    common = {"horizon": args.horizon, "num_samples": args.num_samples, "device": "cpu", "seed": 0}
    single = GCG("CnnPolicy", env, **common)
    ensemble = GCG(
        "CnnPolicy",
        env,
        ensemble_size=args.members,
        dropout=args.dropout,
        mc_samples=args.mc_samples,
        risk_lambda=1.0,
        **common,
    )
    timings = {}
    for name, model in (("single", single), ("ensemble", ensemble), ("single_again", single)):
        timings[name] = best_ms(lambda m=model: m.predict(obs, deterministic=True), args.repeats)
    single_ms = min(timings["single"][0], timings["single_again"][0])
    ensemble_ms = timings["ensemble"][0]
    ratio = ensemble_ms / single_ms
    result = {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "threads": args.threads,
        "num_samples": args.num_samples,
        "horizon": args.horizon,
        "members": args.members,
        "mc_samples": args.mc_samples,
        "single_ms_median": single_ms,
        "ensemble_ms_median": ensemble_ms,
        "ratio": ratio,
        "ratio_per_member": ratio / args.members,
        "runs_ms": {name: runs for name, (_, runs) in timings.items()},
        "gcg_nav": gcg_envs.__version__,
        "torch": th.__version__,
    }
    print_header("ensemble_latency", args.threads, argv)
    print("| K | H | B | M | single ms | ensemble ms | ratio | ratio / B (target <= 1.5) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {args.num_samples} | {args.horizon} | {args.members} | {args.mc_samples} | "
        f"{single_ms:.1f} | {ensemble_ms:.1f} | {ratio:.2f} | {ratio / args.members:.2f} |"
    )
    if args.json:
        atomic_write_json(args.json, result, indent=2)
    return result


if __name__ == "__main__":
    main()
