"""Planner latency: milliseconds per GCG plan and the FLOP/s it achieves against a matmul peak.

Times ``model.predict(obs, deterministic=True)`` for one GCGHallway-v0 observation (encode the
image, score K action sequences of H steps, pick the best), counts the floating-point operations
of the model from its layer sizes, and in the same run measures the machine's fp32 matmul peak
(best of several 1024^3 matrix products) and a plain ``nn.LSTM`` over the same K x H inputs.
With ``--planning-dtype bfloat16`` the policy scores the sequences in bfloat16 and the fraction
of the peak is taken against the bfloat16 matmul peak of the same run (the float32 one is
reported too).

Usage::

    python -m benchmarks.planner_latency                      # K = 4096, H = 16
    python -m benchmarks.planner_latency --num-samples 1024 --repeats 5
    python -m benchmarks.planner_latency --planning-dtype bfloat16
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import time
from pathlib import Path

import gymnasium as gym
import torch as th
from torch import nn

import gcg_envs
from benchmarks.options import require_positive
from gcg_agent import GCG
from gcg_agent.model import GCGNetwork
from gcg_agent.policies import PLANNING_DTYPES
from gcg_bench.results import atomic_write_json, machine


def _linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def plan_flops(net: GCGNetwork, num_samples: int, horizon: int, values: bool) -> float:
    """Multiply-adds x 2 of one plan's sequence scoring (the encoder is counted separately)."""
    per_step = sum(m.in_features * m.out_features for m in _linears(net.action_net))
    per_step += (net.rnn.input_size + net.rnn_units) * 4 * net.rnn_units  # LSTM gates
    per_step += sum(m.in_features * m.out_features for m in _linears(net.y_head))
    if values:
        per_step += sum(m.in_features * m.out_features for m in _linears(net.b_head))
    return 2.0 * per_step * num_samples * horizon


def encoder_flops(net: GCGNetwork, obs: th.Tensor) -> float:
    """Multiply-adds x 2 of the convolutions and fully connected layers for one observation."""
    total, x = 0.0, obs.float()[None]
    for layer in net.features_extractor.cnn:
        if isinstance(layer, nn.Conv2d):
            out = layer(x)
            kernel = layer.in_channels * layer.kernel_size[0] * layer.kernel_size[1]
            total += 2.0 * out.numel() * kernel
            x = out
        else:
            x = layer(x)
    total += sum(2.0 * m.in_features * m.out_features for m in _linears(net.features_extractor))
    total += sum(2.0 * m.in_features * m.out_features for m in _linears(net.obs_net))
    total += 2.0 * net.initial_state.in_features * net.initial_state.out_features
    return total


def best_ms(fn, repeats: int, warmup: int = 2) -> tuple[float, list[float]]:
    """Median and all timings [ms] of ``fn()``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), times


def matmul_peak(size: int = 1024, repeats: int = 10, dtype: th.dtype = th.float32) -> float:
    """Matmul FLOP/s in ``dtype``, best of ``repeats`` (size^3 products)."""
    a, b = th.randn(size, size, dtype=dtype), th.randn(size, size, dtype=dtype)
    best = min(best_ms(lambda: a @ b, repeats)[1])
    return 2.0 * size**3 / (best / 1e3)


def print_header(benchmark: str, threads: int, argv: list[str] | None) -> None:
    """The two comment lines every latency table starts with: date, machine, command."""
    print(
        f"# {benchmark.replace('_', ' ')}, {dt.date.today().isoformat()}, {machine()}, "
        f"{threads} threads, torch {th.__version__}"
    )
    print(f"# command: python -m benchmarks.{benchmark} {' '.join(argv or [])}".rstrip())


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-samples", type=int, default=4096)
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--env", default="GCGHallway-v0")
    parser.add_argument(
        "--planning-dtype",
        choices=PLANNING_DTYPES,
        default="float32",
        help="precision of the sequence scoring (GCGPolicy's planning_dtype)",
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    require_positive(parser, args, ("num_samples", "horizon", "repeats", "threads"))
    th.set_num_threads(args.threads)
    env = gym.make(args.env)
    model = GCG(
        "CnnPolicy",
        env,
        horizon=args.horizon,
        num_samples=args.num_samples,
        device="cpu",
        seed=0,
        policy_kwargs={"planning_dtype": args.planning_dtype},
    )
    obs, _ = env.reset(seed=0)
    net = model.policy.model.members[0]
    plan_ms, plan_runs = best_ms(lambda: model.predict(obs, deterministic=True), args.repeats)
    obs_tensor = model.policy.obs_to_tensor(obs)[0][0]
    flops = plan_flops(net, args.num_samples, args.horizon, values=False)
    flops += encoder_flops(net, obs_tensor)
    peak_fp32 = matmul_peak()
    peak_bf16 = None if args.planning_dtype == "float32" else matmul_peak(dtype=th.bfloat16)
    peak = peak_fp32 if peak_bf16 is None else peak_bf16
    lstm = nn.LSTM(net.rnn.input_size, net.rnn_units, batch_first=True)
    inputs = th.randn(args.num_samples, args.horizon, net.rnn.input_size)
    with th.inference_mode():
        lstm_ms, _ = best_ms(lambda: lstm(inputs), max(3, args.repeats // 4))
    achieved = flops / (plan_ms / 1e3)
    result = {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "threads": args.threads,
        "num_samples": args.num_samples,
        "horizon": args.horizon,
        "rnn_units": net.rnn_units,
        "planning_dtype": args.planning_dtype,
        "plan_ms_median": plan_ms,
        "plan_ms_runs": plan_runs,
        "plan_gflop": flops / 1e9,
        "achieved_gflops": achieved / 1e9,
        "matmul_peak_gflops": peak_fp32 / 1e9,
        "matmul_peak_bf16_gflops": None if peak_bf16 is None else peak_bf16 / 1e9,
        "fraction_of_peak": achieved / peak,
        "fraction_of_fp32_peak": achieved / peak_fp32,
        "plain_lstm_ms": lstm_ms,
        "gcg_nav": gcg_envs.__version__,
        "torch": th.__version__,
    }
    print_header("planner_latency", args.threads, argv)
    print(
        "| K | H | dtype | ms per plan (median) | GFLOP per plan | achieved GFLOP/s | matmul "
        "peak GFLOP/s (that dtype) | fraction of peak | plain nn.LSTM ms (float32) |"
    )
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {args.num_samples} | {args.horizon} | {args.planning_dtype} | {plan_ms:.1f} | "
        f"{flops / 1e9:.2f} | {achieved / 1e9:.1f} | {peak / 1e9:.1f} | {achieved / peak:.0%} | "
        f"{lstm_ms:.1f} |"
    )
    if peak_bf16 is not None:
        print(f"# float32 matmul peak {peak_fp32 / 1e9:.1f} GFLOP/s: {achieved / peak_fp32:.0%}")
    if args.json:
        atomic_write_json(args.json, result, indent=2)
    return result


if __name__ == "__main__":
    main()
