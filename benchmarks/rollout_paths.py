"""The two paths of ``GCGModel.rollout``: nn.LSTM's fused kernel against the chunked cell loop.

For each K, times whole plans (``model.predict(obs, deterministic=True)`` on one GCGHallway-v0
observation, H = 16) with ``fused_rows = 0`` (always the chunked cell loop) and ``fused_rows =
K`` (nn.LSTM's fused kernel over all K sequences) in one process, alternating the two paths
plan by plan, so that the machine's drift hits both alike. Reports the medians and their ratio,
the figures behind the default ``GCGModel.fused_rows`` (512).

Usage::

    python -m benchmarks.rollout_paths                         # K = 128 ... 4096
    python -m benchmarks.rollout_paths --num-samples 256 512 --repeats 20
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import time
from pathlib import Path

import gymnasium as gym
import torch as th

import gcg_envs
from benchmarks.options import require_positive
from benchmarks.planner_latency import machine, print_header
from gcg_agent import GCG


def interleaved_ms(model: GCG, obs, rows: int, repeats: int) -> dict[str, list[float]]:
    """Plan times [ms] with the chunked loop (``"loop"``) and the fused kernel (``"fused"``),
    alternating the two ``repeats`` times after two warm-up plans each."""
    net = model.policy.model
    paths = {"loop": 0, "fused": rows}
    times: dict[str, list[float]] = {name: [] for name in paths}
    for rep in range(repeats + 2):
        for name, fused_rows in paths.items():
            net.fused_rows = fused_rows
            start = time.perf_counter()
            model.predict(obs, deterministic=True)
            if rep >= 2:
                times[name].append((time.perf_counter() - start) * 1e3)
    return times


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--num-samples", type=int, nargs="+", default=[128, 256, 384, 512, 768, 1024, 4096]
    )
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    require_positive(parser, args, ("horizon", "repeats", "threads"))
    if min(args.num_samples) < 1:
        parser.error(f"--num-samples must be positive integers, got {args.num_samples}")
    th.set_num_threads(args.threads)
    env = gym.make("GCGHallway-v0")
    obs, _ = env.reset(seed=0)
    rows = []
    for k in args.num_samples:
        model = GCG("CnnPolicy", env, horizon=args.horizon, num_samples=k, device="cpu", seed=0)
        times = interleaved_ms(model, obs, k, args.repeats)
        loop, fused = (statistics.median(times[name]) for name in ("loop", "fused"))
        rows.append({"num_samples": k, "loop_ms": loop, "fused_ms": fused, "runs_ms": times})
    result = {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "threads": args.threads,
        "horizon": args.horizon,
        "repeats": args.repeats,
        "rows": rows,
        "gcg_nav": gcg_envs.__version__,
        "torch": th.__version__,
    }
    print_header("rollout_paths", args.threads, argv)
    print("| K | chunked cell loop ms | nn.LSTM fused kernel ms | kernel / loop |")
    print("|---:|---:|---:|---:|")
    for row in rows:
        ratio = row["fused_ms"] / row["loop_ms"]
        print(
            f"| {row['num_samples']} | {row['loop_ms']:.1f} | {row['fused_ms']:.1f} | {ratio:.2f} |"
        )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
