"""Render the pictures of the 3D env cards (docs/envs/hallway3d.md, docs/envs/forest3d.md).

For each 3D env id, after a few seeded straight steps, writes to ``docs/envs/img/``:
``<name>_camera.png``, the four stacked camera frames of the observation, oldest first, enlarged
4x, and ``<name>_outside.png``, the ``rgb_array`` render (the agent seen from behind and above).

Usage::

    python scripts/make_env3d_images.py
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "envs" / "img"
#: env id -> (picture name, seed, straight action, steps)
PICTURES = {
    "GCGHallway3D-v0": ("hallway3d", 3, [0.0], 12),
    "GCGForest3D-v0": ("forest3d", 0, [0.0, 0.0], 8),
}


def frames_strip(obs: np.ndarray, scale: int = 4, gap: int = 4) -> np.ndarray:
    """The stacked frames (H, W, k) side by side, enlarged, separated by white columns."""
    frames = [np.kron(obs[..., k], np.ones((scale, scale), np.uint8)) for k in range(obs.shape[-1])]
    white = np.full((frames[0].shape[0], gap), 255, np.uint8)
    return np.concatenate([x for f in frames for x in (f, white)][:-1], axis=1)


def save_png(image: np.ndarray, path: Path) -> None:
    """Write a gray (H, W) or RGB (H, W, 3) uint8 image."""
    import pygame

    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    surface = pygame.surfarray.make_surface(np.ascontiguousarray(rgb.transpose(1, 0, 2)))
    pygame.image.save(surface, str(path))
    print(f"wrote {path}")


def main() -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    sys.path.insert(0, str(ROOT))
    import gymnasium as gym

    import gcg_envs  # noqa: F401

    OUT.mkdir(parents=True, exist_ok=True)
    for env_id, (name, seed, action, steps) in PICTURES.items():
        env = gym.make(env_id, render_mode="rgb_array")
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(np.array(action, np.float32))
            if terminated or truncated:
                raise RuntimeError(f"{env_id} seed {seed} ends within {steps} straight steps")
        save_png(frames_strip(obs), OUT / f"{name}_camera.png")
        save_png(env.render(), OUT / f"{name}_outside.png")
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
