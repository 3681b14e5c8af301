"""Demo: what GCG reaches on GCGHallway-v0, and that it learns.

Four policies drive the same ``--episodes`` evaluation episodes of GCGHallway-v0 (500 m cap):

- ``random``: uniformly random steering;
- ``scripted``: a hand-written policy that reads only the camera image (in each column it
  measures how tall the wall or obstacle is, taller is nearer, and steers towards the most open
  direction);
- ``GCG, pretrained``: the pretrained model of record (the settings of record, 50k env steps),
  ``docs/results/pretrained/gcg_GCGHallway-v0.zip``;
- ``GCG, this demo``: GCG trained here for ``--train-steps`` env steps with the settings of
  record (``gcg_bench/hyperparams/gcg.yml``) except ``learning_starts``: 1000 random steps
  instead of 20000, so that it learns within the demo's few minutes.

The demo prints each one's mean distance before a collision and writes ``results.png`` (the
four side by side) and ``pretrained_gcg.gif`` (the pretrained GCG driving the loop: top-down
view beside its camera) to ``--out``. About 3 minutes on a 2-core CPU with the defaults.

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
from gcg_envs.evaluation import evaluate_distance, evaluate_distance_batched
from gcg_envs.raycast import CameraRenderer

ENV_ID = "GCGHallway-v0"
PRETRAINED = Path(__file__).resolve().parents[1] / "docs/results/pretrained/gcg_GCGHallway-v0.zip"
DEMO_LEARNING_STARTS = 1000  # the settings of record use 20000: too many for a few minutes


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


def load_pretrained(path: Path) -> Any:
    """The pretrained GCG at ``path``, or SystemExit with what to do when it is missing."""
    if not path.is_file():
        raise SystemExit(
            f"demo: no pretrained model at {path}. The model of record ships with the git "
            "repository (docs/results/pretrained/gcg_GCGHallway-v0.zip): run the demo from a "
            "clone, or pass --pretrained PATH to a model saved with GCG.save()."
        )
    from gcg_agent import GCG

    return GCG.load(path, device="cpu")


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


def animate(
    path: Path, policy: Callable[[np.ndarray], np.ndarray], frames: int, seed: int, side: int = 264
) -> float:
    """A GIF of ``policy`` driving the loop in lifelong mode (after a collision the car backs up
    and goes on): the top-down view (``side`` px) beside the newest camera frame.

    :return: metres driven forward in the animation.
    """
    from PIL import Image, ImageDraw, ImageFont

    from gcg_envs import rendering

    env = gym.make(ENV_ID, render_mode="rgb_array", config={"mode": "lifelong"})
    obs, info = env.reset(seed=seed)
    scale = 3  # camera 64 x 36 px -> 192 x 108
    cam_h, cam_w = obs.shape[0] * scale, obs.shape[1] * scale
    canvases, collisions = [], 0
    try:
        font: Any = ImageFont.load_default(size=13)
    except TypeError:  # Pillow < 10.1: the small bitmap font
        font = ImageFont.load_default()
    for step in range(frames):
        top = Image.fromarray(env.render()).resize((side, side), Image.Resampling.BOX)
        camera = Image.fromarray(obs[..., -1]).resize((cam_w, cam_h), Image.Resampling.NEAREST)
        canvas = Image.new("RGB", (side + cam_w + 16, side), (45, 45, 52))
        canvas.paste(top, (0, 0))
        canvas.paste(camera.convert("RGB"), (side + 8, 28))
        text = ImageDraw.Draw(canvas)
        text.text((side + 8, 8), "camera (what GCG sees)", fill=(230, 230, 230), font=font)
        text.text(
            (side + 8, 28 + cam_h + 12),
            f"step {step}\n{info.get('distance', 0.0):.1f} m driven\n{collisions} collisions",
            fill=(230, 230, 230),
            font=font,
            spacing=6,
        )
        canvases.append(canvas)
        obs, _, _, _, info = env.step(policy(obs))
        collisions += bool(info["collision"])
    env.close()
    # One palette for every frame (from a few of them, and a patch of each of the renderer's
    # colours so that the small car keeps its red), so that the GIF stores only what changes.
    sample = canvases[:: max(1, len(canvases) // 5)][:5]
    width, height = canvases[0].size
    strip = Image.new("RGB", (width, height * (len(sample) + 1)))
    for k, canvas in enumerate(sample):
        strip.paste(canvas, (0, k * height))
    colours = (rendering.CAR, rendering.RAY, rendering.OBSTACLE, rendering.WALL, rendering.FLOOR)
    for k, colour in enumerate(colours):
        patch = (k * width // len(colours), len(sample) * height, (k + 1) * width // len(colours))
        strip.paste(colour, (*patch, (len(sample) + 1) * height))
    palette = strip.quantize(colors=32, method=Image.Quantize.MEDIANCUT)
    images = [c.quantize(palette=palette, dither=Image.Dither.NONE) for c in canvases]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=100, loop=0, optimize=True
    )
    return float(info["distance"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=f"{ENV_ID} demo")
    parser.add_argument("--train-steps", type=int, default=4000, help="env steps of GCG here")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes each")
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pretrained", type=Path, default=PRETRAINED, help="a GCG.save() zip")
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
        "scripted": lambda: evaluate_distance(env, open_space_policy, args.episodes, seed),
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
        gif, lambda obs: pretrained.predict(obs, deterministic=True)[0], args.gif_frames, seed
    )
    print(
        f"  plot: {plot}\n  animation: {gif} ({args.gif_frames} frames, the pretrained GCG "
        f"drives {driven:.0f} m) [{time.perf_counter() - start:.1f} s]"
    )


if __name__ == "__main__":
    main()
