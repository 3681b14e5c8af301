"""GCG on ``device="cuda"``: learn, predict, save, load, the ensemble with dropout and CEM.

Skipped where CUDA is absent (the CPU machines of CI). On a GPU machine:
``python -m pytest tests/agent/test_cuda.py``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import gcg_envs  # noqa: F401
from gcg_agent import GCG, GCGPolicy
from tests.agent.common import tiny

pytestmark = pytest.mark.skipif(not th.cuda.is_available(), reason="CUDA not available")

ENSEMBLE = {"ensemble_size": 3, "dropout": 0.2, "mc_samples": 4, "risk_lambda": 0.5}
CEM = {"planner": "cem", "planner_kwargs": {"iterations": 2, "elites": 4}}


def batch(env: gym.Env, n: int = 3) -> np.ndarray:
    return np.stack([env.reset(seed=seed)[0] for seed in range(n)])


@pytest.mark.parametrize("kwargs", [{}, ENSEMBLE, CEM], ids=["single", "ensemble", "cem"])
@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_learn_predict_save_load_on_cuda(env_id, kwargs, tmp_path):
    env = gym.make(env_id)
    model = tiny(env, device="cuda", **kwargs).learn(100)
    assert model.device.type == "cuda" and model.policy.device.type == "cuda"
    assert all(p.device.type == "cuda" for p in model.policy.parameters())
    assert model._n_updates > 0 and np.isfinite(model.logger.name_to_value["train/loss"])
    obs = batch(env)
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env, device="cuda")
    assert loaded.policy.device.type == "cuda"
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    loaded.learn(50, reset_num_timesteps=False)
    on_cpu = GCG.load(tmp_path / "gcg", env=env, device="cpu")  # a GPU model on a CPU
    assert on_cpu.policy.device.type == "cpu"
    on_cpu.predict(obs, deterministic=True)
    model.policy.save(tmp_path / "policy")
    policy = GCGPolicy.load(tmp_path / "policy", device="cuda")
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], actions)


def test_collision_estimates_and_the_ensemble_spread_on_cuda():
    env = gym.make("GCGHallway-v0")
    model = tiny(env, device="cuda", **ENSEMBLE).learn(80)
    obs, _ = env.reset(seed=0)
    sequences = np.random.default_rng(0).uniform(-1, 1, (5, 16, 1)).astype(np.float32)
    found = model.collision_estimates(obs, sequences)
    assert found["mean"].shape == found["std"].shape == found["risk"].shape == (5, 16)
    assert (found["std"] > 0).any()
    assert (found["risk"] >= found["mean"]).all()
