"""The docs stay in sync with the code, and the README's demo runs."""

from __future__ import annotations

import importlib.metadata
import os
import re
import subprocess
import sys
from pathlib import Path

import gcg_envs

ROOT = Path(__file__).resolve().parents[1]


def test_env_card_config_table_is_up_to_date():
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_env_docs.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr


def test_env_card_pictures_exist():
    for name in ("hallway_topdown.png", "hallway_camera.png"):
        assert (ROOT / "docs" / "img" / name).stat().st_size > 1000


def test_readme_lists_every_env_id():
    import gcg_envs

    readme = (ROOT / "README.md").read_text()
    for env_id in [*gcg_envs.ENV_IDS, *gcg_envs.ENV_IDS_3D]:
        assert f"`{env_id}`" in readme


def test_demo_runs_and_writes_the_plot_and_the_animation(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "demo.py"),
            "--episodes",
            "1",
            "--train-steps",
            "60",
            "--num-samples",
            "8",
            "--gif-frames",
            "8",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "SDL_VIDEODRIVER": "dummy"},
    )
    assert result.returncode == 0, result.stderr
    assert "mean distance before collision" in result.stdout
    for name in ("random:", "scripted:", "GCG, pretrained (50k steps):", "GCG, this demo"):
        assert name in result.stdout
    assert "learning_starts = 30 instead of 20000" in result.stdout
    assert (tmp_path / "results.png").stat().st_size > 1000
    from PIL import Image

    with Image.open(tmp_path / "pretrained_gcg.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 8


def test_demo_without_the_pretrained_model_says_where_it_belongs(tmp_path):
    missing = tmp_path / "missing.pt"
    result = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "demo.py"), "--pretrained", str(missing)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, "SDL_VIDEODRIVER": "dummy"},
    )
    assert result.returncode != 0
    assert f"no pretrained agent at {missing}" in result.stderr
    assert "gcg_bench/pretrained/" in result.stderr and "gcg-bench export" in result.stderr
    assert "Training" not in result.stdout  # it stops before spending minutes on training
    assert not (tmp_path / "demo_output").exists()


def test_readme_images_are_small():
    for name in ("demo_results.png", "demo_pretrained_gcg.gif"):
        size = (ROOT / "docs" / "img" / name).stat().st_size
        assert 1000 < size < 400_000, f"docs/img/{name}: {size} bytes"


def test_relative_links_in_the_docs_point_to_files():
    import re

    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" not in target:
                assert (page.parent / target).exists(), f"{page.name} links to missing {target}"


def test_gcg_bench_guide_names_every_algorithm_and_env():
    from gcg_bench.registry import ALGOS, ENVS

    guide = (ROOT / "docs" / "gcg-bench.md").read_text()
    for name in [*ALGOS, *ENVS]:
        assert f"`{name}`" in guide


def test_one_version_in_the_package_the_changelog_and_the_citation():
    """gcg_envs.__version__ is the version pip installs (pyproject reads it), the changelog's
    newest section and the citation's."""
    version = gcg_envs.__version__
    assert importlib.metadata.version("gcg-nav") == version
    changelog = (ROOT / "CHANGELOG.md").read_text()
    sections = re.findall(r"^## (\d+\.\d+\.\d+) \((\d{4}-\d{2}-\d{2})\)$", changelog, re.M)
    assert sections[0][0] == version and sections[-1][0] == "0.1.0"
    for heading in re.findall(r"^### (.+)$", changelog, re.M):
        assert heading in ("Added", "Changed", "Removed", "Fixed"), heading
    citation = (ROOT / "CITATION.cff").read_text()
    assert f"\nversion: {version}\n" in citation
    assert f"\ndate-released: {sections[0][1]}\n" in citation
