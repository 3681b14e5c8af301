"""Regenerate the env cards' config tables and the 2D card's pictures.

Writes ``docs/img/hallway_topdown.png`` (top-down render), ``docs/img/hallway_camera.png`` (the
four stacked camera frames of the same moment, enlarged) and, between the ``config-table``
markers, the table of every key of :data:`gcg_envs.config.SCHEMA` in ``docs/envs/hallway.md``
and of GCGForest3D-v0's own ``forest.*`` keys in ``docs/envs/forest3d.md`` (which imports
pybullet, the 3d extra).

Usage::

    python scripts/make_env_docs.py          # write
    python scripts/make_env_docs.py --check  # exit 1 if a table in a card is out of date
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CARD = ROOT / "docs" / "envs" / "hallway.md"
FOREST_CARD = ROOT / "docs" / "envs" / "forest3d.md"
START, END = "<!-- config-table:start -->", "<!-- config-table:end -->"


def _rows(schema: Mapping[str, Any], path: str = "") -> Iterator[str]:
    from gcg_envs.config import Param

    for key, spec in schema.items():
        name = f"{path}.{key}" if path else key
        if isinstance(spec, Param):
            unit = spec.unit or "-"
            yield f"| `{name}` | `{spec.default!r}` | {unit} | {spec.doc} |"
        else:
            yield from _rows(spec, name)


def config_table(schema: Mapping[str, Any] | None = None, path: str = "") -> str:
    """Markdown table of every key of ``schema`` (default :data:`gcg_envs.config.SCHEMA`), its
    keys named below ``path``."""
    from gcg_envs.config import SCHEMA

    header = ["| key | default | unit | meaning |", "|---|---|---|---|"]
    return "\n".join([*header, *_rows(SCHEMA if schema is None else schema, path)])


def card_with_table(text: str, table: str | None = None) -> str:
    """The card text with the table between the markers replaced by ``table`` (default: the
    current :func:`config_table`)."""
    before, rest = text.split(START, 1)
    _, after = rest.split(END, 1)
    return f"{before}{START}\n{config_table() if table is None else table}\n{END}{after}"


def tables() -> dict[Path, str]:
    """Each card and the config table it holds."""
    from gcg_envs.forest3d import FOREST_SCHEMA

    return {CARD: config_table(), FOREST_CARD: config_table(FOREST_SCHEMA, "forest")}


def write_pictures(seed: int = 3, steps: int = 12) -> None:
    """Top-down view and camera frames of GCGHallway-v0 after a few straight steps."""
    import gymnasium as gym
    from make_env3d_images import frames_strip, save_png  # this folder's picture helpers

    import gcg_envs  # noqa: F401

    env = gym.make("GCGHallway-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        if terminated or truncated:
            raise RuntimeError(f"seed {seed} collides within {steps} straight steps")
    top = env.render()
    env.close()
    out = ROOT / "docs" / "img"
    out.mkdir(parents=True, exist_ok=True)
    save_png(top, out / "hallway_topdown.png")
    save_png(frames_strip(obs), out / "hallway_camera.png")  # oldest first, 4x, 4 px gaps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only check the config table")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    stale = []
    for card, table in tables().items():
        text = card.read_text()
        updated = card_with_table(text, table)
        if updated == text:
            continue
        stale.append(card)
        if not args.check:
            card.write_text(updated)
            print(f"wrote the config table of {card}")
    if args.check:
        for card in stale:
            print(f"{card} is out of date: run python scripts/make_env_docs.py", file=sys.stderr)
        return 1 if stale else 0
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    write_pictures()
    return 0


if __name__ == "__main__":
    sys.exit(main())
