"""The pretrained agents: in the wheel, loadable by env id outside a clone, read without
unpickling, each repeating the evaluation stored beside it; export and enjoy."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch as th

from gcg_bench import pretrained

ROOT = Path(__file__).resolve().parents[2]
#: The size budget of all pretrained agents together (issue 51).
MAX_TOTAL_BYTES = 8_000_000


def _env() -> dict[str, str]:
    return {**os.environ, "SDL_VIDEODRIVER": "dummy", "OMP_NUM_THREADS": "1"}


def test_there_is_an_agent_per_env_within_the_size_budget():
    pairs = pretrained.available()
    assert pairs, "no pretrained agents in gcg_bench/pretrained/"
    total = sum(p.stat().st_size for p in pretrained.PRETRAINED_DIR.glob("*.pt"))
    assert total <= MAX_TOTAL_BYTES, f"{total} bytes of pretrained agents"
    for algo, env_id in pairs:
        record = pretrained.record(env_id, algo)
        assert (record["algo"], record["env"], record["status"]) == (algo, env_id, "complete")
        assert record["pretrained"]["weights_dtype"] in ("float16", "float32")


@pytest.mark.slow(seconds=120)
@pytest.mark.parametrize(("algo", "env_id"), pretrained.available())
def test_each_agent_repeats_its_stored_evaluation(algo, env_id):
    th.set_num_threads(1)
    record = pretrained.record(env_id, algo)
    model = pretrained.load(env_id, algo)
    assert (
        pretrained.evaluate(model, env_id, record["settings"]) == record["pretrained"]["distances"]
    )


def test_a_file_that_would_unpickle_code_is_refused(tmp_path):
    path = tmp_path / "gcg_GCGHallway-v0.pt"
    th.save({"format": pretrained.FORMAT, "payload": Path("/")}, path)  # an arbitrary object
    with pytest.raises(pickle.UnpicklingError, match="Weights only load failed"):
        pretrained.load("GCGHallway-v0", path=path)
    th.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a gcg-nav pretrained agent"):
        pretrained.load("GCGHallway-v0", path=tmp_path / "other.pt")


def test_unknown_ids_and_agents_are_refused_in_one_line():
    with pytest.raises(ValueError, match="env 'Nope-v0' is not known"):
        pretrained.load("Nope-v0")
    with pytest.raises(ValueError, match="no pretrained random for 'GCGHallwayEmpty-v0'"):
        pretrained.load("GCGHallwayEmpty-v0", "random")


@pytest.mark.slow(seconds=90)
def test_the_wheel_holds_the_agents_and_they_load_by_id_outside_a_clone(tmp_path):
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp_path), str(ROOT)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    (wheel,) = tmp_path.glob("gcg_nav-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for algo, env_id in pretrained.available():
        assert f"gcg_bench/pretrained/{algo}_{env_id}.pt" in names
        assert f"gcg_bench/pretrained/{algo}_{env_id}.json" in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)  # the installed package, without the clone
    algo, env_id = pretrained.available()[0]
    code = (
        "import gcg_bench, gcg_bench.pretrained as p; "
        f"m = p.load({env_id!r}, {algo!r}); print(gcg_bench.__file__); "
        "import numpy as np; o = m.observation_space.sample(); print(m.predict(o)[0])"
    )
    # the clone's packages must not be importable: run from elsewhere, the wheel first
    env = {**_env(), "PYTHONPATH": str(site)}
    loaded = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
        cwd=tmp_path, env=env, check=False,
    )  # fmt: skip
    assert loaded.returncode == 0, loaded.stderr
    assert loaded.stdout.splitlines()[0].startswith(str(site))


@pytest.mark.slow(seconds=60)
def test_a_finished_run_exports_loads_and_enjoys(tmp_path):
    out = tmp_path / "results"
    run = subprocess.run(
        [sys.executable, "-m", "gcg_bench", "run", "--algos", "dqn", "--envs",
         "GCGHallwayDiscrete-v0", "--seeds", "1000", "--steps", "300", "--eval-every", "300",
         "--eval-episodes", "2", "--workers", "1", "--set", "dqn.learning_starts=100",
         "--out", str(out)],
        capture_output=True, text=True, timeout=600, env=_env(), cwd=ROOT, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    result = out / "GCGHallwayDiscrete-v0" / "dqn" / "seed_1000.json"
    path = pretrained.export(result, tmp_path / "agents")
    assert path.name == "dqn_GCGHallwayDiscrete-v0.pt"
    record = json.loads(path.with_suffix(".json").read_text())
    model = pretrained.load("GCGHallwayDiscrete-v0", path=path)
    assert (
        pretrained.evaluate(model, "GCGHallwayDiscrete-v0", record["settings"])
        == record["pretrained"]["distances"]
    )
    gif = tmp_path / "dqn.gif"
    enjoy = subprocess.run(
        [sys.executable, "-m", "gcg_bench", "enjoy", "GCGHallwayDiscrete-v0", "--model",
         str(path), "--frames", "5", "--out", str(gif)],
        capture_output=True, text=True, timeout=300, env=_env(), cwd=ROOT, check=False,
    )  # fmt: skip
    assert enjoy.returncode == 0, enjoy.stderr
    assert "dqn drives" in enjoy.stdout  # the algorithm is read from the file
    from PIL import Image

    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == 5


@pytest.mark.parametrize("algo", ["qrdqn", "sac"])
def test_target_nets_are_not_stored_and_are_rebuilt(algo):
    """SB3's ``<name>_target`` modules (sb3-contrib's ``quantile_net_target``, SAC's
    ``critic_target``) are left out of the file and refilled from the net they copy."""
    from gcg_bench.registry import ALGOS, make_env

    env_id = "GCGHallwayDiscrete-v0" if algo == "qrdqn" else "GCGHallway-v0"
    model = ALGOS[algo].load_class()("CnnPolicy", make_env(env_id), buffer_size=10)
    state = model.policy.state_dict()
    stored, aliases = pretrained._stored_weights(state, th.float32)
    assert any("_target." in key for key in state)
    assert not any("_target." in key for key in stored)
    full = pretrained._full_weights(stored, aliases, state)
    for key in state:
        source = key.replace("_target.", ".", 1)
        assert th.equal(full[key], state[source]), key
