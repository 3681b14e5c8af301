"""Join the benchmark: the example of docs/protocol.md (examples/join) runs, resumes and is
reported as gcg-bench's own algorithms are, named as ``module:Class`` or through its entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcg_bench import registry
from gcg_bench.registry import AlgoSpec, algo_from_class, register

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "join"
YAML = EXAMPLE / "my_bench" / "my_a2c.yml"
#: A short run: two evaluation points of two episodes.
SHORT = ["--envs", "GCGHallway-v0", "--seeds", "1000", "--steps", "400", "--eval-every", "200",
         "--eval-episodes", "2", "--workers", "1"]  # fmt: skip


def _bench(args: list[str], pythonpath: list[Path]) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(str(p) for p in [*pythonpath, ROOT])}  # fmt: skip
    return subprocess.run(
        [sys.executable, "-m", "gcg_bench", *args], capture_output=True, text=True, env=env,
        timeout=600, check=False, cwd=ROOT,
    )  # fmt: skip


def _entry_point_site(tmp_path: Path) -> Path:
    """A folder on the path with what ``pip install examples/join`` writes for its entry point."""
    info = tmp_path / "site" / "my_bench-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-bench\nVersion: 0.1.0\n")
    entry = (EXAMPLE / "pyproject.toml").read_text().split('"gcg_bench.algorithms"]\n')[1]
    name, _, value = entry.split("\n")[0].partition(" = ")  # TOML: the value is quoted
    value = value.strip('"')
    (info / "entry_points.txt").write_text(f"[gcg_bench.algorithms]\n{name} = {value}\n")
    return info.parent


@pytest.mark.slow(seconds=40)
def test_a_module_class_algorithm_runs_resumes_and_is_reported(tmp_path):
    out = tmp_path / "results"
    args = ["run", "--algos", "my_bench.algo:MyA2C", "--conf-file", str(YAML), *SHORT,
            "--out", str(out)]  # fmt: skip
    first = _bench(args, [EXAMPLE])
    assert first.returncode == 0, first.stderr
    result = json.loads((out / "GCGHallway-v0" / "MyA2C" / "seed_1000.json").read_text())
    assert result["status"] == "complete" and [p["env_steps"] for p in result["curve"]] == [
        200,
        400,
    ]
    assert result["hyperparams"]["n_steps"] == 16  # from its YAML
    again = _bench(args, [EXAMPLE])
    assert again.returncode == 0 and "1 complete (skipped)" in again.stdout
    report = _bench(["report", str(out), "--reference", "MyA2C"], [EXAMPLE])
    assert report.returncode == 0, report.stderr
    assert "MyA2C" in (out / "report.md").read_text()


@pytest.mark.slow(seconds=40)
def test_an_entry_point_algorithm_is_listed_and_runs_beside_ours(tmp_path):
    site = _entry_point_site(tmp_path)
    listed = _bench(["list"], [site, EXAMPLE])
    assert listed.returncode == 0 and "my-a2c" in listed.stdout, listed.stderr
    out = tmp_path / "results"
    run = _bench(["run", "--algos", "my-a2c,ppo", *SHORT, "--out", str(out)], [site, EXAMPLE])
    assert run.returncode == 0, run.stderr
    for algo in ("my-a2c", "ppo"):
        assert (out / "GCGHallway-v0" / algo / "seed_1000.json").is_file()


def test_bad_algorithms_of_ones_own_are_refused_in_one_line(tmp_path):
    with pytest.raises(ValueError, match="need --conf-file PATH"):
        algo_from_class("stable_baselines3:A2C", None)
    with pytest.raises(ValueError, match="is not module:Class"):
        algo_from_class("stable_baselines3.A2C", str(YAML))
    with pytest.raises(ValueError, match="cannot import it"):
        algo_from_class("no_such_module:Algo", str(YAML))
    taken = AlgoSpec("gcg", "stable_baselines3:A2C", {}, frozenset({"discrete"}))
    with pytest.raises(ValueError, match="'gcg' is taken"):
        register(taken)
    with pytest.raises(ValueError, match="name 'a b' is not allowed"):
        register(AlgoSpec("a b", "stable_baselines3:A2C", {}, frozenset({"discrete"})))
    with pytest.raises(ValueError, match="must be some of"):
        register(AlgoSpec("x", "stable_baselines3:A2C", {}, frozenset({"pixels"})))
    assert "x" not in registry.ALGOS and "a b" not in registry.ALGOS
    bad = _bench(["run", "--algos", "gcg", "--conf-file", str(YAML), *SHORT,
                  "--out", str(tmp_path)], [])  # fmt: skip
    assert bad.returncode == 2 and "is for module:Class algorithms" in bad.stderr


def test_a_broken_entry_point_is_named(tmp_path):
    site = _entry_point_site(tmp_path)
    points = site / "my_bench-0.1.0.dist-info" / "entry_points.txt"
    points.write_text("[gcg_bench.algorithms]\nmy-a2c = my_bench.nowhere:ALGORITHM\n")
    listed = _bench(["list"], [site, EXAMPLE])
    assert listed.returncode != 0
    assert "entry point my-a2c = my_bench.nowhere:ALGORITHM" in listed.stderr
