"""SB3 conventions that a user of SB3 relies on: policy-only save and load, predict on one
observation or a batch, the "mixing Gym API" error, CEM's plan as a recurrent state, VecNormalize
refused. (GCG("CnnPolicy", env) with default settings on any image env: test_image_envs.py.)"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize, VecTransposeImage

from gcg_agent import GCG, CnnPolicy, GCGPolicy, MlpPolicy
from tests.agent.common import DEPTH_ENV, tiny

ROOT = Path(__file__).resolve().parents[2]

PLANNERS: dict[str, dict[str, Any]] = {
    "random_shooting": {"planner_kwargs": {"hold": 2}},
    "cem": {"planner": "cem", "planner_kwargs": {"iterations": 2, "elites": 4}},
}
MODELS: dict[str, dict[str, Any]] = {
    "single": {"average_tau": 0.01},  # as the settings of record: plans with averaged weights
    "ensemble-dropout": {"ensemble_size": 2, "dropout": 0.2, "mc_samples": 3, "risk_lambda": 0.5},
}
#: (env config, policy alias, the classes that load its policy)
OBSERVATIONS: dict[str, tuple[dict[str, Any] | None, str, tuple[type[GCGPolicy], ...]]] = {
    "image": (None, "CnnPolicy", (GCGPolicy, CnnPolicy)),
    "vector": (DEPTH_ENV, "MlpPolicy", (MlpPolicy, GCGPolicy)),
}


def observations(env: gym.Env, n: int = 3) -> np.ndarray:
    """n observations of different hallways, stacked: a batch."""
    return np.stack([env.reset(seed=seed)[0] for seed in range(n)])


@pytest.mark.parametrize("members", list(MODELS))
@pytest.mark.parametrize("planner", list(PLANNERS))
@pytest.mark.parametrize("obs_type", list(OBSERVATIONS))
def test_policy_save_and_load_give_the_same_deterministic_actions(
    obs_type, planner, members, tmp_path
):
    config, alias, loaders = OBSERVATIONS[obs_type]
    env = gym.make("GCGHallway-v0", config=config)
    model = tiny(env, policy=alias, learning_starts=30, **PLANNERS[planner], **MODELS[members])
    model.learn(50)
    obs = observations(env)
    actions, state = model.predict(obs, deterministic=True)
    assert (state is None) == (planner == "random_shooting")
    model.policy.save(tmp_path / "policy.pth")
    for loader in loaders:
        policy = loader.load(tmp_path / "policy.pth", device="cpu")
        assert type(policy) is loader  # as SB3: the class load is called on
        saved, restored = model.policy.state_dict(), policy.state_dict()
        assert saved.keys() == restored.keys()
        assert all(th.equal(saved[key], restored[key]) for key in saved)
        again, again_state = policy.predict(obs, deterministic=True)
        np.testing.assert_array_equal(again, actions)
        if state is not None:  # CEM's plans, the recurrent state
            np.testing.assert_array_equal(again_state[0], state[0])
        assert policy.objective == model.policy.objective
    other = tiny(env, policy=alias, seed=1, **PLANNERS[planner], **MODELS[members])
    # ... and the weights decide the actions: the test would see weights that were not loaded
    assert not np.array_equal(other.predict(obs, deterministic=True)[0], actions)


@pytest.mark.parametrize("members", list(MODELS))
@pytest.mark.parametrize("planner", list(PLANNERS))
@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_predict_takes_one_observation_or_a_batch(env_id, planner, members):
    """Batched deterministic predictions equal one-by-one ones, whatever the row; one
    observation without a batch axis gives its action without one."""
    env = gym.make(env_id)
    model = tiny(env, learning_starts=30, **PLANNERS[planner], **MODELS[members]).learn(50)
    obs = observations(env)
    batched, _ = model.predict(obs, deterministic=True)
    assert len(batched) == 3
    single = np.stack([model.predict(o[None], deterministic=True)[0][0] for o in obs])
    np.testing.assert_array_equal(batched, single)
    alone, _ = model.predict(obs[1], deterministic=True)
    assert alone.shape == batched.shape[1:]
    np.testing.assert_array_equal(alone, batched[1])
    repeated, _ = model.predict(np.stack([obs[1]] * 3), deterministic=True)
    np.testing.assert_array_equal(repeated, np.stack([single[1]] * 3))
    explored, _ = model.predict(obs, deterministic=False)
    assert explored.shape == batched.shape


def test_predict_on_the_reset_tuple_is_sb3s_mixing_gym_api_error():
    env = gym.make("GCGHallway-v0")
    model = tiny(env)
    with pytest.raises(ValueError, match="mixing Gym API"):
        model.predict(env.reset())
    with pytest.raises(ValueError, match="mixing Gym API"):
        model.policy.predict(env.reset(), deterministic=True)


def test_cem_state_is_passed_like_a_recurrent_state():
    """The state is the plan (n_envs, H, A); episode_start resets a row's plan, the other rows
    keep theirs."""
    venv = make_vec_env("GCGHallway-v0", n_envs=2, seed=0)
    model = tiny(venv, learning_starts=20, **PLANNERS["cem"]).learn(40)
    obs = venv.reset()
    actions, state = model.predict(obs, deterministic=True)
    assert state[0].shape == (2, 16, 1)
    again, _ = model.predict(
        obs, state=state, episode_start=np.array([True, True]), deterministic=True
    )
    np.testing.assert_array_equal(actions, again)  # a reset state plans from scratch
    half, half_state = model.predict(
        obs, state=state, episode_start=np.array([True, False]), deterministic=True
    )
    np.testing.assert_array_equal(half[0], actions[0])
    kept, kept_state = model.predict(
        obs[1:], state=(state[0][1:],), episode_start=np.array([False]), deterministic=True
    )
    np.testing.assert_array_equal(half[1], kept[0])  # row 1 warm-started from its own plan
    np.testing.assert_array_equal(half_state[0][1], kept_state[0][0])
    assert not np.array_equal(half_state[0][1], state[0][1])  # the plan moved on
    evaluate_policy(model, venv, n_eval_episodes=2)
    discrete = tiny(gym.make("GCGHallwayDiscrete-v0"), **PLANNERS["cem"])
    _, probs = discrete.predict(observations(gym.make("GCGHallwayDiscrete-v0")))
    assert probs[0].shape == (3, 16, 3)  # per-step action probabilities
    np.testing.assert_allclose(probs[0].sum(-1), 1.0, rtol=1e-5)


def depth_env() -> gym.Env:
    return gym.make("GCGHallway-v0", config=DEPTH_ENV)


def test_vec_normalize_is_refused_with_a_clear_message(tmp_path):
    """GCG's buffer stores the raw observations: VecNormalize would train and plan on
    different inputs. Refused at construction, on load and by set_env."""
    normalized = VecNormalize(DummyVecEnv([depth_env]))
    with pytest.raises(ValueError, match="GCG does not support VecNormalize"):
        tiny(normalized, policy="MlpPolicy")
    hallway = DummyVecEnv([lambda: gym.make("GCGHallway-v0")])
    images = VecTransposeImage(VecNormalize(hallway, norm_obs=False))
    with pytest.raises(ValueError, match="VecNormalize"):  # also under other wrappers
        tiny(images)
    model = tiny(depth_env(), policy="MlpPolicy")
    model.save(tmp_path / "m")
    with pytest.raises(ValueError, match="VecNormalize"):
        GCG.load(tmp_path / "m", env=normalized)
    with pytest.raises(ValueError, match="VecNormalize"):
        model.set_env(normalized)
    model.set_env(DummyVecEnv([depth_env]))  # any other env is fine


def test_policy_kwargs_are_the_users_and_0_1_0_files_still_load(tmp_path):
    """SB3 stores policy_kwargs as given and compares them on load; GCG's own settings are not
    among them. The pretrained model of record (saved by 0.1.0 with GCG's settings inside
    policy_kwargs) loads with its settings."""
    env = gym.make("GCGHallway-v0")
    model = tiny(env, policy_kwargs={"net_arch": [32]}, num_samples=24)
    assert model.policy_kwargs == {"net_arch": [32]}
    assert model.policy.num_samples == 24 and model.policy.net_arch == [32]
    model.save(tmp_path / "m")
    loaded = GCG.load(tmp_path / "m", env=env, policy_kwargs={"net_arch": [32]})
    assert loaded.policy_kwargs == {"net_arch": [32]} and loaded.policy.num_samples == 24
    with pytest.raises(ValueError, match="do not equal the stored policy kwargs"):
        GCG.load(tmp_path / "m", env=env, policy_kwargs={"net_arch": [64]})  # SB3's own check
    with pytest.raises(ValueError, match=r"policy_kwargs\['horizon'\] = 5 is not allowed.*"):
        tiny(env, policy_kwargs={"horizon": 5})
    # the pretrained model of 0.1.0 (seed 0 of the learning run of record), saved by 0.1.0
    pretrained = GCG.load(ROOT / "tests/agent/data/gcg_0.1.0_GCGHallway-v0.zip", env=env)
    assert pretrained.policy_kwargs == {}
    assert (pretrained.horizon, pretrained.policy.num_samples) == (16, 256)
    assert pretrained.policy.planner_kwargs == {"hold": 2}
    assert pretrained.policy.model_average is not None  # average_tau 0.001
