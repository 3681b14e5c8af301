"""gcg-bench's runner: the evaluation protocol, its random streams, and running a run on."""

from __future__ import annotations

import random

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from gcg_bench.cli import main
from gcg_bench.hyperparams import algo_kwargs
from gcg_bench.registry import make_env
from gcg_bench.results import load_results, result_path
from gcg_bench.runner import RunTask, _Recorder
from gcg_envs.evaluation import evaluate_distance_batched


def _task(tmp_path, **kwargs) -> RunTask:
    base = {"algo": "gcg", "env": "GCGHallway-v0", "seed": 3, "steps": 100, "out": str(tmp_path)}
    return RunTask(**{"hyperparams": {}, **base, **kwargs})


def _state() -> dict:
    return {"num_timesteps": 0, "curve": [], "collision_steps": [], "collision_speeds": []}


def test_default_eval_seed_and_cap_are_the_recorded_learning_curves():
    """10_000 + 100 * seed, as the learning curves before gcg-bench; the eval envs' 1000-step cap
    is the one of ``gym.make("GCGHallway-v0")`` (its config's max_episode_steps)."""
    assert _task("x").settings["eval_seed"] == 10_300
    assert _task("x", eval_seed=7).settings["eval_seed"] == 7
    capped, plain = make_env("GCGHallway-v0", max_episode_steps=1000), gym.make("GCGHallway-v0")
    assert capped.spec.max_episode_steps == 1000
    assert plain.unwrapped.config["max_episode_steps"] == 1000
    capped.close()
    plain.close()


def test_evaluation_runs_the_episodes_side_by_side_and_leaves_the_random_streams(tmp_path):
    """The runner's evaluation is evaluate_distance_batched over eval_episodes envs made by
    gym.make, seeded 10_000 + 100 * seed; it and a checkpoint leave the global random streams
    that training draws from as they were."""
    from gcg_agent import GCG

    task = _task(tmp_path, eval_episodes=3, eval_max_steps=40)
    recorder = _Recorder(task, _state(), None)
    env = make_env("GCGHallway-v0")
    tiny = {"num_samples": 8, "buffer_size": 200, "learning_starts": 30}  # else as of record
    model = GCG(env=env, seed=0, device="cpu", **algo_kwargs("gcg", "GCGHallway-v0", tiny))
    model.learn(60)  # trains: the evaluation plans with the running average of the weights
    random.seed(1)
    np.random.seed(1)
    th.manual_seed(1)
    before = (random.getstate(), np.random.get_state()[1].copy(), th.get_rng_state().clone())
    recorder.evaluate(model)
    recorder.checkpoint(model)
    assert random.getstate() == before[0]
    assert (np.random.get_state()[1] == before[1]).all()
    assert th.equal(th.get_rng_state(), before[2])
    (point,) = recorder.state["curve"]
    envs = [gym.make("GCGHallway-v0", max_episode_steps=40) for _ in range(3)]
    expected = evaluate_distance_batched(
        envs, lambda obs: model.predict(obs, deterministic=True)[0], seed=10_000 + 100 * 3
    )
    assert point["distances"] == expected and point["mean_distance"] == np.mean(expected)
    assert {"env_steps", "train_collisions", "wall_clock_s", "eval_s"} <= set(point)
    recorder.close()
    for e in [env, *envs]:
        e.close()


TINY = [
    "run", "--envs", "GCGHallwayDiscrete-v0", "--algos", "gcg", "--seeds", "0",
    "--eval-every", "60", "--eval-episodes", "1", "--eval-max-steps", "30", "--threads", "1",
    "--workers", "1", "--set", "gcg.num_samples=8", "--set", "gcg.learning_starts=50",
    "--set", "gcg.buffer_size=2000",
]  # fmt: skip


def test_a_finished_run_continues_to_more_steps_from_its_kept_checkpoint(tmp_path, capsys):
    out = ["--out", str(tmp_path)]
    assert main([*TINY, *out, "--steps", "120", "--keep-checkpoint"]) == 0
    (first,) = load_results(tmp_path)
    ckpt = result_path(tmp_path, "GCGHallwayDiscrete-v0", "gcg", 0).with_suffix(".ckpt")
    assert (ckpt / "model.zip").exists() and (ckpt / "replay_buffer.pkl").exists()
    capsys.readouterr()
    assert main([*TINY, *out, "--steps", "240"]) == 0
    assert "0 complete (skipped), 1 to resume, 0 new" in capsys.readouterr().out
    (longer,) = load_results(tmp_path)
    assert longer["steps"] == 240 and longer["resumed"] and longer["continued_from_steps"] == 120
    assert [p["env_steps"] for p in longer["curve"]] == [60, 120, 180, 240]
    assert longer["curve"][:2] == first["curve"]
    assert longer["collision_steps"][: first["train_collisions"]] == first["collision_steps"]
    assert not ckpt.exists()  # not kept this time
    with pytest.raises(SystemExit):  # no checkpoint left to go on from
        main([*TINY, *out, "--steps", "300"])
    assert "--keep-checkpoint keeps it" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # fewer steps than the result: another run
        main([*TINY, *out, "--steps", "180"])
    assert "steps: 240 there, 180 now" in capsys.readouterr().err
