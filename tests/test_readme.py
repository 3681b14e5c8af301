"""Every ```python block of the README runs as written after the README's install, with the
step counts cut (the only edits, listed in SUBSTITUTIONS)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"^```python\n(.*?)^```", README, flags=re.DOTALL | re.MULTILINE)

#: The only changes made to the README's code before running it: fewer env steps and episodes
#: (50k steps of training take about 20 minutes). Each must occur in the README, so that a change
#: there cannot silently turn a cut into a full run.
SUBSTITUTIONS = {
    "model.learn(50_000)": "model.learn(300)",
    "episodes=10": "episodes=1",
}


def test_the_readme_has_the_expected_python_blocks():
    assert len(BLOCKS) >= 3, f"expected the env, training and pretrained blocks, got {len(BLOCKS)}"
    for old in SUBSTITUTIONS:
        assert any(old in block for block in BLOCKS), f"README no longer contains {old!r}"


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path):
    code = BLOCKS[index]
    for old, new in SUBSTITUTIONS.items():
        code = code.replace(old, new)
    # In a working directory of its own (model.save writes there) that sees the repository's
    # docs/ as a clone's root does: the pretrained model's path is relative to it.
    (tmp_path / "docs").symlink_to(ROOT / "docs", target_is_directory=True)
    script = tmp_path / f"readme_block_{index}.py"
    script.write_text(code)
    result = subprocess.run(
        [sys.executable, str(script)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, "SDL_VIDEODRIVER": "dummy", "OMP_NUM_THREADS": "1"},
    )
    assert result.returncode == 0, f"README block {index} failed:\n{code}\n{result.stderr}"
