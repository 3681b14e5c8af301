"""GIFs of an agent driving: the env's outside view beside the camera frame the agent sees.

:func:`animate` is what ``gcg-bench enjoy`` and the demo write (as rl-baselines3-zoo's
``enjoy``/``record_video`` do for its agents). Our envs run in lifelong mode for it: after a
collision the robot backs up and goes on, so one GIF shows it drive, collide and recover.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from gcg_bench.registry import ENVS, make_env

__all__ = ["animate", "make_render_env"]


def make_render_env(env_id: str) -> gym.Env:
    """The benchmark env ``env_id`` with ``render_mode="rgb_array"``; our envs in lifelong mode."""
    from gcg_envs.config import merge_config

    spec = ENVS[env_id]
    if spec.module != "gcg_envs":
        return make_env(env_id, render_mode="rgb_array")
    config = merge_config(spec.make_kwargs.get("config", {}), {"mode": "lifelong"})
    return make_env(env_id, render_mode="rgb_array", config=config)


def animate(path: Path, env_id: str, policy: Callable[[np.ndarray], Any], frames: int,
            seed: int = 0, side: int = 264, label: str = "camera (what the agent sees)",
            ) -> float:  # fmt: skip
    """Write a GIF of ``policy`` driving ``env_id`` for ``frames`` steps: the outside view
    (``side`` px high) beside the newest camera frame, with the distance and collisions so far.

    :param policy: maps one observation (H, W, k) to one action.
    :return: metres driven in the animation.
    """
    from PIL import Image, ImageDraw, ImageFont

    from gcg_envs import rendering

    if frames < 1:
        raise ValueError(f"frames must be a positive number of steps, got {frames}")
    env = make_render_env(env_id)
    obs, info = env.reset(seed=seed)
    scale = 3  # camera 64 x 36 px -> 192 x 108
    cam_h, cam_w = obs.shape[0] * scale, obs.shape[1] * scale
    canvases, collisions, driven, before = [], 0, 0.0, 0.0  # before: [m] of ended episodes
    try:
        font: Any = ImageFont.load_default(size=13)
    except TypeError:  # Pillow < 10.1: the small bitmap font
        font = ImageFont.load_default()
    for step in range(frames):
        outside = Image.fromarray(env.render())  # type: ignore[arg-type]
        outside = outside.resize((round(side * outside.width / outside.height), side))
        camera = Image.fromarray(obs[..., -1]).resize((cam_w, cam_h), Image.Resampling.NEAREST)
        canvas = Image.new("RGB", (outside.width + cam_w + 16, side), (45, 45, 52))
        canvas.paste(outside, (0, 0))
        canvas.paste(camera.convert("RGB"), (outside.width + 8, 28))
        text = ImageDraw.Draw(canvas)
        text.text((outside.width + 8, 8), label, fill=(230, 230, 230), font=font)
        text.text(
            (outside.width + 8, 28 + cam_h + 12),
            f"step {step}\n{driven:.1f} m driven\n{collisions} collisions",
            fill=(230, 230, 230),
            font=font,
            spacing=6,
        )
        canvases.append(canvas)
        obs, _, terminated, truncated, info = env.step(policy(obs))
        driven = before + float(info["distance"])
        collisions += bool(info.get(ENVS[env_id].collision_key))
        if terminated or truncated:
            before = driven
            obs, info = env.reset()
    env.close()
    # One palette for every frame (from a few of them, and a patch of each of the 2D renderer's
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
    return driven
