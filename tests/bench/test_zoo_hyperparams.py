"""gcg_bench/hyperparams/*.yml in rl-baselines3-zoo's format, read the way the zoo reads them.

rl-baselines3-zoo's ``ExperimentManager`` must find, for every (algo, env) pair that gcg-bench
runs, the section that gcg-bench passes to the constructor, with ``policy`` and ``n_timesteps``;
and ``python -m rl_zoo3.train`` trains DQN with dqn.yml.
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import yaml

from gcg_bench import hyperparams as hp
from gcg_bench.registry import ALGOS, ENVS

exp_manager = pytest.importorskip("rl_zoo3.exp_manager")

PAIRS = [
    (algo, env_id)
    for algo, spec in ALGOS.items()
    for env_id, env in ENVS.items()
    if env.actions in spec.actions
]
#: The algorithms of ours that the zoo trains, by the zoo's name; it has no GCG.
ZOO_ALGOS = {
    "stable_baselines3:DQN": "dqn",
    "stable_baselines3:PPO": "ppo",
    "stable_baselines3:SAC": "sac",
    "sb3_contrib:QRDQN": "qrdqn",
}
#: Keys the zoo takes out of a section before it calls the constructor.
ZOO_RUNNER_KEYS = ("n_timesteps", "n_envs")
#: Keys the zoo turns into constant schedules (a float stays what it means).
ZOO_SCHEDULES = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")


def _zoo_manager(algo: str, env_id: str, log_folder: Path, monkeypatch) -> Any:
    """The zoo's ``ExperimentManager`` as ``train.py`` builds it for ``--algo <algo> --env
    <env_id> --conf-file hyperparams/<algo>.yml``."""
    env = ENVS[env_id]
    importlib.import_module(env.module)  # --gym-packages
    if env.gym_id is not None:  # a config variant of gcg-bench: give the zoo an id to look up
        monkeypatch.setitem(gym.envs.registry, env_id, gym.spec(env.gym_id))
    zoo_algo = ZOO_ALGOS.get(ALGOS[algo].cls, "dqn")
    conf_file = str(hp.HYPERPARAMS_DIR / f"{algo}.yml")
    args = argparse.Namespace(algo=zoo_algo, env=env_id, conf_file=conf_file)
    return exp_manager.ExperimentManager(args, zoo_algo, env_id, str(log_folder), config=conf_file)


@pytest.mark.parametrize(("algo", "env_id"), PAIRS)
def test_the_zoo_reads_what_gcg_bench_passes(algo, env_id, tmp_path, monkeypatch):
    manager = _zoo_manager(algo, env_id, tmp_path, monkeypatch)
    section, _ = manager.read_hyperparameters()
    assert section["policy"] == hp.load_hyperparams(algo, env_id)["policy"]
    assert section["n_timesteps"] == hp.n_timesteps(algo, env_id)
    zoo_kwargs = {k: v for k, v in section.items() if k not in ZOO_RUNNER_KEYS}
    spec = ALGOS[algo]
    if spec.cls in ZOO_ALGOS:
        assert zoo_kwargs == hp.algo_kwargs(algo, env_id)
    else:  # GCG and the reference lines: read alike, but the zoo cannot train them; gcg-bench
        # adds GCG's preset and collision key
        extra = dict(spec.fixed)
        if spec.collision_key_arg is not None:
            extra[spec.collision_key_arg] = ENVS[env_id].collision_key
        assert {**zoo_kwargs, **extra} == hp.algo_kwargs(algo, env_id)

    # What the zoo does to a section before the constructor: nothing that gcg-bench does not.
    processed, env_wrapper, callbacks, vec_env_wrapper = manager._preprocess_hyperparams(
        dict(section)
    )
    assert (env_wrapper, callbacks, vec_env_wrapper) == (None, [], None)
    assert (manager.normalize, manager.frame_stack) == (False, None)
    assert manager.n_timesteps == hp.n_timesteps(algo, env_id)
    assert manager.n_envs == hp.load_hyperparams(algo, env_id).get("n_envs", 1)
    assert processed.keys() == zoo_kwargs.keys()
    for key, value in processed.items():
        assert (value(1.0) if key in ZOO_SCHEDULES else value) == zoo_kwargs[key], key


def test_every_section_has_a_policy_and_the_benchmark_budget():
    """50k env steps on our envs (the benchmark's budget), 15k on highway-fast-v0 (its
    comparison in docs/benchmarks.md)."""
    for algo, env_id in PAIRS:
        section = hp.sections(algo)[env_id]
        assert section["policy"] in ALGOS[algo].load_class().policy_aliases
        assert section["n_timesteps"] == (15_000 if env_id == "highway-fast-v0" else 50_000)
        assert "n_timesteps" not in hp.load_hyperparams(algo, env_id)  # a run lasts --steps
        assert "n_timesteps" not in hp.algo_kwargs(algo, env_id)
    for algo in ALGOS:  # and no section for an env the algorithm cannot run on
        assert set(hp.sections(algo)) == {e for a, e in PAIRS if a == algo}, algo


RECORDS = ["comparison", "comparison_100k", "highway", "gcg_nav_50k"]


@pytest.mark.parametrize("folder", RECORDS)
def test_the_results_of_record_were_made_with_these_settings(folder):
    """gcg-bench resumes or skips a run only when its stored hyperparameters equal the loaded
    ones: the results in docs/results still match (n_timesteps is not among them)."""
    paths = sorted((Path(__file__).parents[2] / "docs" / "results" / folder).rglob("seed_*.json"))
    assert paths
    for path in paths:
        result = json.loads(path.read_text())
        loaded = json.loads(json.dumps(hp.load_hyperparams(result["algo"], result["env"])))
        assert loaded == result["hyperparams"], path


def _write(tmp_path: Path, monkeypatch, text: str) -> Path:
    path = tmp_path / "gcg.yml"
    path.write_text(text)
    monkeypatch.setattr(hp, "HYPERPARAMS_DIR", tmp_path)
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("GCGHallway-v0: {n_timesteps: 100}\n", "section GCGHallway-v0 has no policy: every env"),
        ("GCGHallway-v0: {policy: CnnPolicy}\n", "section GCGHallway-v0 has no n_timesteps"),
        (
            ".d: &d {policy: CnnPolicy}\nGCGHallway-v0: {<<: *d, n_timesteps: 5.0e+4}\n",
            "n_timesteps = 50000.0 must be an integer >= 1",
        ),
        (
            ".d: &d {policy: CnnPolicy, learning_rate: 1e-4}\nGCGHallway-v0: {<<: *d}\n",
            r"\.d\.learning_rate = 1e-4 is a string to yaml.safe_load .* needs a dot",
        ),
        ("GCGHallway-v0-speed: {policy: CnnPolicy, n_timesteps: 100}\n", "no section for "),
        ("- policy\n", "expected one mapping per env id"),
        ("GCGHallway-v0: [policy]\n", "section 'GCGHallway-v0' is"),
    ],
)
def test_a_malformed_file_names_the_file_the_env_and_what_is_expected(
    text, message, tmp_path, monkeypatch
):
    path = _write(tmp_path, monkeypatch, text)
    with pytest.raises(ValueError, match=message) as error:
        hp.load_hyperparams("gcg", "GCGHallway-v0")
    assert str(path) in str(error.value)


def test_a_missing_section_names_the_env_and_an_unsupported_pair_says_so(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="dqn cannot run on GCGHallway-v0"):
        hp.load_hyperparams("dqn", "GCGHallway-v0")
    path = _write(tmp_path, monkeypatch, "GCGHallway-v0: {policy: CnnPolicy, n_timesteps: 1}\n")
    with pytest.raises(ValueError, match="no section for highway-fast-v0: expected a top-level"):
        hp.load_hyperparams("gcg", "highway-fast-v0")
    with pytest.raises(ValueError, match=f"{path}: no section for highway-fast-v0"):
        hp.n_timesteps("gcg", "highway-fast-v0")


def test_a_fixed_setting_may_be_written_for_the_zoo_but_not_changed(tmp_path, monkeypatch):
    """dqn-nstep.yml states n_steps: 5 so that the zoo's `dqn` trains 5-step DQN; gcg-bench
    sets it from the algorithm's name and leaves it out of the run record."""
    assert hp.sections("dqn-nstep")["GCGHallwayDiscrete-v0"]["n_steps"] == 5
    assert "n_steps" not in hp.load_hyperparams("dqn-nstep", "GCGHallwayDiscrete-v0")
    path = tmp_path / "dqn-nstep.yml"
    path.write_text("GCGHallwayDiscrete-v0: {policy: CnnPolicy, n_timesteps: 1, n_steps: 3}\n")
    monkeypatch.setattr(hp, "HYPERPARAMS_DIR", tmp_path)
    with pytest.raises(ValueError, match="n_steps = 3, but dqn-nstep fixes n_steps = 5"):
        hp.load_hyperparams("dqn-nstep", "GCGHallwayDiscrete-v0")


def test_the_budget_is_not_a_set_override():
    with pytest.raises(ValueError, match="n_timesteps is the zoo's budget; a gcg-bench run lasts"):
        hp.load_hyperparams("dqn", "GCGHallwayDiscrete-v0", {"n_timesteps": 100})


def test_the_files_read_alike_with_the_zoo_loader_and_the_set_loader():
    """yaml.safe_load (the zoo's) and the --set loader, which also reads 1e-4 as a float, agree
    on every file: no value depends on which one reads it."""
    for path in sorted(hp.HYPERPARAMS_DIR.glob("*.yml")):
        text = path.read_text()
        assert yaml.safe_load(text) == yaml.load(text, Loader=hp._Loader), path


@pytest.mark.slow(seconds=25)
def test_the_zoo_trains_dqn_with_dqn_yml(tmp_path):
    """``python -m rl_zoo3.train --algo dqn --env GCGHallwayDiscrete-v0 --gym-packages gcg_envs
    --conf-file gcg_bench/hyperparams/dqn.yml``, 200 steps with a smaller buffer and an earlier
    start, trains and saves a DQN with dqn.yml's settings."""
    from stable_baselines3 import DQN

    conf_file = hp.HYPERPARAMS_DIR / "dqn.yml"
    command = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "dqn", "--env", "GCGHallwayDiscrete-v0",
        "--gym-packages", "gcg_envs", "--conf-file", str(conf_file), "-n", "200", "--seed", "0",
        "-f", str(tmp_path), "--device", "cpu",
        "-params", "learning_starts:150", "buffer_size:1000",
    ]  # fmt: skip
    run = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    model = DQN.load(tmp_path / "dqn" / "GCGHallwayDiscrete-v0_1" / "GCGHallwayDiscrete-v0.zip")
    section = hp.sections("dqn")["GCGHallwayDiscrete-v0"]
    assert model.num_timesteps == 200
    assert (model.learning_starts, model.buffer_size) == (150, 1000)
    assert model.train_freq.frequency == section["train_freq"] == 1
    assert model.target_update_interval == section["target_update_interval"]
    assert model.exploration_final_eps == section["exploration_final_eps"]
    assert model.lr_schedule(1.0) == section["learning_rate"]
