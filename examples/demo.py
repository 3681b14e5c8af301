"""Demo: train GCG briefly on GCGHallway-v0, then compare it with a random and a scripted policy.

GCG (collision preset, H = 16) trains for ``--train-steps`` env steps (a few minutes on a laptop
CPU), then each policy drives ``--episodes`` evaluation episodes; the demo prints how far each
gets before colliding and writes a plot (``results.png``) and a picture of the hallway and the
camera (``hallway.png``).

The scripted policy reads only the camera image: in each column it measures how tall the wall or
obstacle is (taller is nearer) and steers towards the most open direction.

Usage::

    python examples/demo.py [--train-steps 4000] [--episodes 10] [--out demo_output]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import gcg_envs
from gcg_envs.evaluation import evaluate_distance
from gcg_envs.raycast import CameraRenderer


def open_space_policy(
    obs: np.ndarray, smoothing: int = 15, gain: float = 2.0, centre_bias: float = 5.0
) -> np.ndarray:
    """Steer towards the most open image column, preferring columns near the centre.

    :param obs: stacked camera frames (H, W, k) uint8; the newest is the last channel.
    :param smoothing: width of the moving average over columns [px].
    :param gain: steering per unit of normalised column offset.
    :param centre_bias: cost [px of column height] of looking at the image edge.
    :return: the normalised steering action, shape (1,), float32.
    """
    frame = obs[..., -1]
    height, width = frame.shape
    background = np.where(
        np.arange(height) < height / 2, CameraRenderer.CEILING, CameraRenderer.FLOOR
    )
    nearness = (frame != background[:, None]).sum(axis=0).astype(float)  # taller is nearer
    nearness = np.convolve(nearness, np.ones(smoothing) / smoothing, mode="same")
    offset = (width / 2 - 0.5 - np.arange(width)) / (width / 2)  # +1 far left, -1 far right
    target = int(np.argmin(nearness + centre_bias * np.abs(offset)))
    return np.array([np.clip(gain * offset[target], -1.0, 1.0)], dtype=np.float32)


def save_picture(path: Path, seed: int) -> None:
    """Top-down view after 40 scripted steps next to the four stacked camera frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gym.make("GCGHallway-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)
    for _ in range(40):
        obs, _, terminated, truncated, _ = env.step(open_space_policy(obs))
        if terminated or truncated:
            break
    top = env.render()
    env.close()
    fig = plt.figure(figsize=(11, 5.2))
    grid = fig.add_gridspec(4, 2, width_ratios=[1.3, 1])
    ax = fig.add_subplot(grid[:, 0])
    ax.imshow(top)
    ax.set_title("GCGHallway-v0, top-down (rays in yellow)")
    ax.axis("off")
    for k in range(4):
        ax = fig.add_subplot(grid[k, 1])
        ax.imshow(obs[..., k], cmap="gray", vmin=0, vmax=255)
        ax.set_title(f"camera frame t-{3 - k} (36x64)", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_results(path: Path, results: dict[str, list[float]], train_steps: int) -> None:
    """Bar chart of the mean distance per policy, with every episode as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    names = list(results)
    means = [float(np.mean(results[n])) for n in names]
    ax.bar(names, means, color=["#999999", "#6a9fd4", "#d46a6a"][: len(names)])
    for i, name in enumerate(names):
        ax.scatter(np.full(len(results[name]), i), results[name], color="k", s=10, zorder=3)
    ax.set_ylabel("distance before collision [m]")
    ax.set_title(f"GCGHallway-v0: GCG after {train_steps} env steps vs baselines")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train_gcg(steps: int, seed: int, num_samples: int):
    """GCG, collision preset (H = 16, each sampled action held 2 steps, as the learning
    benchmark trains), trained for ``steps`` env steps."""
    from gcg_agent import GCG

    env = gym.make("GCGHallway-v0")
    model = GCG(
        "CnnPolicy",
        env,
        num_samples=num_samples,
        learning_starts=min(1000, steps // 2),
        gradient_steps=1,
        learning_rate=3e-4,
        planner_kwargs={"hold": 2},
        seed=seed,
        device="cpu",
    )
    return model.learn(steps)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="GCGHallway-v0 demo")
    parser.add_argument("--train-steps", type=int, default=4000, help="GCG env steps")
    parser.add_argument("--num-samples", type=int, default=128, help="GCG planner K")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    args = parser.parse_args(argv)
    for name in ("train_steps", "num_samples", "episodes"):
        if getattr(args, name) < 1:
            parser.error(
                f"--{name.replace('_', '-')} must be a positive integer, got {getattr(args, name)}"
            )
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make("GCGHallway-v0")
    rng = np.random.default_rng(args.seed)

    def random_policy(obs: np.ndarray) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=1).astype(np.float32)

    print(
        f"gcg-nav {gcg_envs.__version__}: GCGHallway-v0, training GCG for {args.train_steps} "
        f"env steps (K = {args.num_samples})...",
        flush=True,
    )
    start = time.perf_counter()
    model = train_gcg(args.train_steps, args.seed, args.num_samples)
    print(f"  trained in {time.perf_counter() - start:.0f} s")

    def gcg_policy(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    print(f"evaluating, {args.episodes} episodes per policy (500 m cap):")
    results: dict[str, list[float]] = {}
    for name, policy in (
        ("random", random_policy),
        ("scripted", open_space_policy),
        ("GCG", gcg_policy),
    ):
        start = time.perf_counter()
        results[name] = evaluate_distance(env, policy, args.episodes, seed=1000 + args.seed)
        print(
            f"  {name:>9}: {np.mean(results[name]):6.1f} m mean distance before collision "
            f"(per episode: {', '.join(f'{d:.0f}' for d in results[name])}) "
            f"[{time.perf_counter() - start:.1f} s]"
        )
    plot = args.out / "results.png"
    plot_results(plot, results, args.train_steps)
    picture = args.out / "hallway.png"
    save_picture(picture, args.seed)
    print(f"  plot: {plot}\n  picture: {picture}")


if __name__ == "__main__":
    main()
