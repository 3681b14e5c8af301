"""Demo: drive GCGHallway-v0 with a scripted vision policy and a random policy, print how far
each gets before colliding, and save a picture of the hallway and the camera.

The scripted policy reads only the camera image: in each column it measures how tall the wall or
obstacle is (taller is nearer) and steers towards the most open direction. It is a baseline to
beat, not a learner; the GCG agent will replace it in this demo.

Usage::

    python examples/demo.py [--episodes 10] [--out demo_output]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import gcg_envs
from gcg_envs.raycast import CameraRenderer

Policy = Callable[[np.ndarray], np.ndarray]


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


def evaluate(env: gym.Env, policy: Policy, episodes: int, seed: int) -> list[float]:
    """Metres driven per episode (each ends at a collision or the 1000-step cap)."""
    distances = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            done = terminated or truncated
        distances.append(info["distance"])
    return distances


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="GCGHallway-v0 demo")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be a positive integer, got {args.episodes}")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make("GCGHallway-v0")
    rng = np.random.default_rng(args.seed)

    def random_policy(obs: np.ndarray) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=1).astype(np.float32)

    print(
        f"gcg-nav {gcg_envs.__version__}: GCGHallway-v0, {args.episodes} episodes per policy "
        "(500 m cap)"
    )
    for name, policy in (("random", random_policy), ("scripted open-space", open_space_policy)):
        start = time.perf_counter()
        distances = evaluate(env, policy, args.episodes, args.seed)
        print(
            f"  {name:>20}: {np.mean(distances):6.1f} m mean distance before collision "
            f"(per episode: {', '.join(f'{d:.0f}' for d in distances)}) "
            f"[{time.perf_counter() - start:.1f} s]"
        )
    picture = args.out / "hallway.png"
    save_picture(picture, args.seed)
    print(f"  picture: {picture}")


if __name__ == "__main__":
    main()
