"""Demo: what GCG reaches on GCGHallway-v0, and that it learns.

Four policies drive the same ``--episodes`` evaluation episodes of GCGHallway-v0 (500 m cap):

- ``random``: uniformly random steering;
- ``scripted``: the scripted reference line of every env (``gcg_envs.scripted``): it reads only
  the camera image (in each column it measures how tall the wall or obstacle is, taller is
  nearer) and steers towards the most open direction;
- ``GCG, pretrained``: the pretrained agent of GCGHallway-v0 (the settings of record, 50k env
  steps, seed 10 of GCG-Nav 50k), ``gcg_bench.pretrained.load("GCGHallway-v0")``;
- ``GCG, this demo``: GCG trained here for ``--train-steps`` env steps with the settings of
  record (``gcg_bench/hyperparams/gcg.yml``) except ``learning_starts``: 1000 random steps
  instead of 20000, so that it learns within the demo's few minutes.

The demo prints each one's mean distance before a collision and writes ``results.png`` (the
four side by side) and ``pretrained_gcg.gif`` (the pretrained GCG driving the loop: top-down
view beside its camera; ``gcg-bench enjoy`` writes the same for any env) to ``--out``. About
3 minutes on a 2-core CPU with the defaults.

Usage::

    python examples/demo.py [--train-steps 4000] [--episodes 10] [--out demo_output]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import gcg_envs
from gcg_bench.animation import animate
from gcg_envs.evaluation import evaluate_distance, evaluate_distance_batched
from gcg_envs.scripted import scripted_action

ENV_ID = "GCGHallway-v0"
DEMO_LEARNING_STARTS = 1000  # the settings of record use 20000: too many for a few minutes


def load_pretrained(path: Path | None) -> Any:
    """The pretrained GCG of GCGHallway-v0 (or the export at ``path``), or SystemExit saying
    what is missing."""
    from gcg_bench import pretrained

    try:
        return pretrained.load(ENV_ID, path=path)
    except (FileNotFoundError, ValueError) as error:
        raise SystemExit(
            f"demo: {error}. The pretrained agents come with the package (gcg_bench/pretrained/); "
            "--pretrained takes a file written by `gcg-bench export`."
        ) from None


def train_gcg(steps: int, seed: int, num_samples: int | None) -> Any:
    """GCG with the settings of record, ``learning_starts`` cut to fit ``steps``."""
    from gcg_agent import GCG
    from gcg_bench.hyperparams import algo_kwargs

    overrides: dict[str, Any] = {"learning_starts": min(DEMO_LEARNING_STARTS, steps // 2)}
    if num_samples is not None:
        overrides["num_samples"] = num_samples
    kwargs = algo_kwargs("gcg", ENV_ID, overrides)
    model = GCG(env=gym.make(ENV_ID), seed=seed, device="cpu", **kwargs)
    return model.learn(steps)


def evaluate_gcg(model: Any, episodes: int, seed: int) -> list[float]:
    """Distances of ``episodes`` deterministic episodes, planned together in one batch."""
    envs = [gym.make(ENV_ID) for _ in range(episodes)]
    try:
        return evaluate_distance_batched(
            envs, lambda batch: model.predict(batch, deterministic=True)[0], seed
        )
    finally:
        for env in envs:
            env.close()


def plot_results(path: Path, results: dict[str, list[float]]) -> None:
    """Bar chart of the mean distance per policy, with every episode as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    names = list(results)
    means = [float(np.mean(results[n])) for n in names]
    labels = [f"{name}\n{mean:.1f} m" for name, mean in zip(names, means, strict=True)]
    ax.bar(labels, means, color=["#999999", "#6a9fd4", "#c0392b", "#e8a09a"][: len(names)])
    for i, name in enumerate(names):
        ax.scatter(np.full(len(results[name]), i), results[name], color="k", s=10, zorder=3)
    ax.set_ylabel("distance before collision [m]")
    ax.set_ylim(0, max(40.0, 1.15 * max(max(d) for d in results.values())))
    episodes = len(next(iter(results.values())))
    ax.set_title(f"{ENV_ID}: mean distance over {episodes} episodes (dots: each episode)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=f"{ENV_ID} demo")
    parser.add_argument("--train-steps", type=int, default=4000, help="env steps of GCG here")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes each")
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--pretrained", type=Path, default=None, help="a `gcg-bench export` file (.pt)"
    )
    parser.add_argument("--gif-frames", type=int, default=100, help="frames of the animation")
    parser.add_argument(
        "--num-samples", type=int, default=None, help="K of the GCG trained here (default 256)"
    )
    args = parser.parse_args(argv)
    for name in ("train_steps", "episodes", "gif_frames", "num_samples"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be a positive integer, got {value}")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    pretrained = load_pretrained(args.pretrained)  # before training: fail fast if it is missing
    args.out.mkdir(parents=True, exist_ok=True)
    import torch

    # One thread, as the figures of record: on a small shared CPU more threads wait on each other.
    torch.set_num_threads(1)

    from gcg_bench.hyperparams import algo_kwargs

    learning_starts = min(DEMO_LEARNING_STARTS, args.train_steps // 2)
    of_record = algo_kwargs("gcg", ENV_ID)["learning_starts"]
    print(
        f"gcg-nav {gcg_envs.__version__}: {ENV_ID}. Training GCG for {args.train_steps} env "
        f"steps with the settings of record (gcg_bench/hyperparams/gcg.yml), except "
        f"learning_starts = {learning_starts} instead of {of_record} so that it learns within "
        "the demo's few minutes...",
        flush=True,
    )
    start = time.perf_counter()
    model = train_gcg(args.train_steps, args.seed, args.num_samples)
    print(f"  trained in {time.perf_counter() - start:.0f} s", flush=True)

    rng = np.random.default_rng(args.seed)
    env = gym.make(ENV_ID)
    seed = 1000 + args.seed
    policies: dict[str, Callable[[], list[float]]] = {
        "random": lambda: evaluate_distance(
            env, lambda obs: rng.uniform(-1.0, 1.0, size=1).astype(np.float32), args.episodes, seed
        ),
        "scripted": lambda: evaluate_distance(
            env, lambda obs: scripted_action(obs[..., -1], env.action_space), args.episodes, seed
        ),
        "GCG, pretrained\n(50k steps)": lambda: evaluate_gcg(pretrained, args.episodes, seed),
        f"GCG, this demo\n({args.train_steps} steps)": lambda: evaluate_gcg(
            model, args.episodes, seed
        ),
    }
    print(f"evaluating, {args.episodes} episodes per policy (500 m cap):", flush=True)
    results: dict[str, list[float]] = {}
    for name, run in policies.items():
        start = time.perf_counter()
        results[name] = run()
        label = name.replace("\n", " ")
        print(
            f"  {label + ':':<30} {np.mean(results[name]):6.1f} m mean distance before collision "
            f"(per episode: {', '.join(f'{d:.0f}' for d in results[name])}) "
            f"[{time.perf_counter() - start:.1f} s]",
            flush=True,
        )
    env.close()
    plot = args.out / "results.png"
    plot_results(plot, results)
    gif = args.out / "pretrained_gcg.gif"
    start = time.perf_counter()
    driven = animate(
        gif,
        ENV_ID,
        lambda obs: pretrained.predict(obs, deterministic=True)[0],
        args.gif_frames,
        seed,
        label="camera (what GCG sees)",
    )
    print(
        f"  plot: {plot}\n  animation: {gif} ({args.gif_frames} frames, the pretrained GCG "
        f"drives {driven:.0f} m) [{time.perf_counter() - start:.1f} s]"
    )


if __name__ == "__main__":
    main()
