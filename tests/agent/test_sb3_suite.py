"""SB3's own ``tests/test_save_load.py`` and ``tests/test_predict.py``, run against GCG.

Each test follows the SB3 test of the same name (SB3 2.9) with GCG in place of SB3's
algorithms, on the same envs (``IdentityEnv``, ``IdentityEnvBox``, ``FakeImageEnv``,
``Pendulum-v1``, ``CartPole-v1``) wrapped to report ``info["collision"]``, which GCG learns
from. What differs from SB3 is said at the test. Not ported: the tests of SB3's file helpers
(``open_path``, ``save_to_pkl``), of other algorithms' internals (``test_save_load_q_net``,
``test_save_load_pytorch_var``, ``test_save_load_no_target_params``: DQN's q-net, SAC's
entropy coefficient, DQN files of SB3 < 2.4) and the expensive 2 GB model.
"""

from __future__ import annotations

import base64
import json
import os
import pathlib
import tempfile
import warnings
import zipfile
from collections import OrderedDict
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv, IdentityEnvBox
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv

from gcg_agent import GCG
from tests.agent.common import Crashes

#: GCG on SB3's small envs: K, H and the gradient steps small, and learning from step 100 as
#: SB3's DQN does by default, so that the tests train and take seconds.
FAST: dict[str, Any] = {
    "num_samples": 64,
    "horizon": 4,
    "gradient_steps": 1,
    "learning_starts": 100,
}


def gcg(policy: str, env: Any, **kwargs: Any) -> GCG:
    """A GCG with the FAST settings, overridden by ``kwargs``."""
    return GCG(policy, env, **{**FAST, **kwargs})


def select_env(discrete: bool) -> gym.Env:
    """SB3's choice: Discrete(10) observations and actions, or a Box of both in [-10, 10]."""
    return Crashes(IdentityEnv(10) if discrete else IdentityEnvBox(-10, 10))


def image_env(discrete: bool) -> gym.Env:
    return Crashes(FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=discrete))


class Collides(gym.Wrapper):
    """A Gymnasium env's termination reported as ``info["collision"]`` (CartPole falls,
    Pendulum never ends)."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward), terminated, truncated, {**info, "collision": terminated}


def make(env_id: str) -> gym.Env:
    return Collides(gym.make(env_id))


DISCRETE = pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "box"])


# ---- test_save_load.py -----------------------------------------------------------------------
@DISCRETE
def test_save_load(tmp_path, discrete):
    """get_parameters/set_parameters and their errors, save, load on every device, learn."""
    env = DummyVecEnv([lambda: select_env(discrete)])
    model = gcg("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), verbose=1)
    model.learn(total_timesteps=500)
    env.reset()
    observations = np.concatenate(
        [env.step([env.action_space.sample()])[0] for _ in range(10)], axis=0
    )
    original_params = deepcopy(model.get_parameters())

    invalid_object_params = deepcopy(original_params)
    invalid_object_params["I_should_not_be_a_valid_object"] = "and_I_am_an_invalid_tensor"
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=True)
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=False)
    missing_object_params = dict(list(original_params.items())[:-1])
    with pytest.raises(ValueError):
        model.set_parameters(missing_object_params, exact_match=True)
    missing_tensors = {
        name: OrderedDict(list(params.items())[:-1]) for name, params in original_params.items()
    }
    with pytest.raises(RuntimeError):
        model.set_parameters(missing_tensors, exact_match=True)

    random_params = {}
    for name, params in original_params.items():
        if "optim" in name:
            random_params[name] = params
        else:
            random_params[name] = OrderedDict(
                (key, th.rand_like(value)) for key, value in list(params.items())[:-1]
            )
    model.set_parameters(random_params, exact_match=False)
    new_params = model.get_parameters()
    for name in original_params:
        if "optim" in name:
            continue
        last_key = list(original_params[name])[-1]
        for key in original_params[name]:
            same = th.allclose(original_params[name][key], new_params[name][key])
            assert same == (key == last_key), key
    params = new_params
    selected_actions, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "test_save.zip")
    del model

    for device in ["auto", "cpu", "cuda"]:
        model = GCG.load(str(tmp_path / "test_save.zip"), env=env, device=device)
        assert model.device.type == get_device(device).type
        assert model.policy.device.type == get_device(device).type
        loaded = model.get_parameters()
        for name in loaded:
            if "optim" in name:
                continue
            for key in params[name]:
                assert loaded[name][key].device.type == get_device(device).type
                assert th.allclose(params[name][key].to("cpu"), loaded[name][key].to("cpu"))
        new_selected_actions, _ = model.predict(observations, deterministic=True)
        assert np.allclose(selected_actions, new_selected_actions, 1e-4)
        model.learn(total_timesteps=500)
        del model
    os.remove(tmp_path / "test_save.zip")


@DISCRETE
def test_set_env(tmp_path, discrete):
    env = DummyVecEnv([lambda: select_env(discrete)])
    env2 = DummyVecEnv([lambda: select_env(discrete)])
    env3 = select_env(discrete)
    env4 = DummyVecEnv([lambda: select_env(discrete) for _ in range(2)])
    kwargs = dict(learning_starts=50, train_freq=4)
    model = gcg("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), **kwargs)
    model.learn(total_timesteps=64)

    model.set_env(env2, force_reset=True)
    assert model._last_obs is None
    model.learn(total_timesteps=64, reset_num_timesteps=True)
    assert model.num_timesteps == 64
    model.set_env(env3)
    model.learn(total_timesteps=64)
    with pytest.raises(AssertionError):  # the number of envs must stay the same
        model.set_env(env4)
    model.set_env(model.get_env(), force_reset=False)
    assert model._last_obs is not None
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * 64

    current_env = model.get_env()
    model.save(tmp_path / "test_save.zip")
    del model
    model = GCG.load(tmp_path / "test_save.zip", env=current_env, force_reset=False)
    assert model._last_obs is not None
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 64
    del model
    model = GCG.load(tmp_path / "test_save.zip", env=env3, force_reset=True)
    assert model._last_obs is None
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 64
    del model
    model = GCG.load(tmp_path / "test_save.zip", env=env4)  # another number of envs
    model.learn(total_timesteps=64)
    os.remove(tmp_path / "test_save.zip")


@DISCRETE
def test_exclude_include_saved_params(tmp_path, discrete):
    env = DummyVecEnv([lambda: select_env(discrete)])
    model = gcg("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), verbose=2)
    model.save(tmp_path / "test_save", exclude=["verbose"])
    del model
    model = GCG.load(str(tmp_path / "test_save.zip"))
    assert model.verbose != 2
    model.verbose = 2
    model.save(tmp_path / "test_save", exclude=["verbose"], include=["verbose"])
    del model
    custom_objects = dict(learning_rate=2e-5, dummy=1.0)
    model = GCG.load(
        str(tmp_path / "test_save.zip"), custom_objects=custom_objects, print_system_info=True
    )
    assert model.verbose == 2
    assert model.learning_rate == custom_objects["learning_rate"]
    assert not hasattr(model, "dummy")
    os.remove(tmp_path / "test_save.zip")


@DISCRETE
def test_save_load_env_cnn(tmp_path, discrete):
    """Loading with an env that needs a CnnPolicy (wrapping, observation-space check), with
    the policy_kwargs the model was trained with (SB3 runs it for A2C and TD3)."""
    env = image_env(discrete)
    kwargs = dict(
        policy_kwargs=dict(net_arch=[32]), buffer_size=100, learning_starts=50, train_freq=4
    )
    model = gcg("CnnPolicy", env, **kwargs).learn(100)
    assert model.policy_kwargs == kwargs["policy_kwargs"]  # as given: SB3 stores them so
    model.save(tmp_path / "test_save")
    model = GCG.load(str(tmp_path / "test_save.zip"), env=env, **kwargs).learn(100)
    assert model.policy.net_arch == [32]
    os.remove(tmp_path / "test_save.zip")


@DISCRETE
def test_save_load_replay_buffer(tmp_path, discrete):
    """As SB3's, except that ``extend`` gets infos with the collision label GCG stores."""
    path = pathlib.Path(tmp_path / "logs/replay_buffer.pkl")
    path.parent.mkdir(exist_ok=True, parents=True)
    model = gcg(
        "MlpPolicy",
        select_env(discrete),
        buffer_size=1000,
        policy_kwargs=dict(net_arch=[64]),
        learning_starts=200,
    )
    model.learn(300)
    old_replay_buffer = deepcopy(model.replay_buffer)
    model.save_replay_buffer(path)
    model.replay_buffer = None  # type: ignore[assignment]
    for device in ["cpu", "cuda"]:
        model.device = th.device(device)
        model.load_replay_buffer(path)
        assert model.replay_buffer.device.type == model.device.type
    for name in ("observations", "actions", "rewards", "dones", "timeouts", "collisions"):
        assert np.allclose(getattr(old_replay_buffer, name), getattr(model.replay_buffer, name))
    infos = [
        [{"TimeLimit.truncated": bool(end and not term), "collision": bool(collision)}]
        for end, term, collision in zip(
            old_replay_buffer.ends[:, 0],
            old_replay_buffer.terminated[:, 0],
            old_replay_buffer.collisions[:, 0],
            strict=True,
        )
    ]
    model.replay_buffer.extend(
        old_replay_buffer.observations,
        old_replay_buffer.observations,
        old_replay_buffer.actions,
        old_replay_buffer.rewards,
        old_replay_buffer.dones,
        infos,
    )
    assert model.replay_buffer.full  # 300 + 1000 steps in a buffer of 1000


def test_warn_buffer(recwarn):
    """No warning when learn() is called again. (SB3's optimize_memory_usage=True case does
    not apply: GCG has no such argument, as its buffer stores each image frame once anyway.)"""
    warnings.filterwarnings(action="ignore", category=DeprecationWarning)
    model = gcg(
        "MlpPolicy",
        select_env(True),
        buffer_size=100,
        replay_buffer_kwargs={"handle_timeout_termination": True},
        policy_kwargs=dict(net_arch=[64]),
        learning_starts=10,
    )
    model.learn(150)
    model.learn(150, reset_num_timesteps=False)
    assert len(recwarn) == 0
    model.learn(150)
    assert len(recwarn) == 0


@DISCRETE
@pytest.mark.parametrize("policy_str", ["MlpPolicy", "CnnPolicy"])
def test_save_load_policy(tmp_path, policy_str, discrete):
    kwargs: dict[str, Any] = dict(policy_kwargs=dict(net_arch=[16]))
    if policy_str == "MlpPolicy":
        env = select_env(discrete)
    else:
        kwargs = dict(
            buffer_size=250,
            learning_starts=100,
            policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=32)),
        )
        env = image_env(discrete)
    venv = DummyVecEnv([lambda: env])
    model = gcg(policy_str, venv, verbose=1, **kwargs)
    model.learn(total_timesteps=300)
    venv.reset()
    observations = np.concatenate(
        [venv.step([venv.action_space.sample()])[0] for _ in range(10)], axis=0
    )
    policy = model.policy
    policy_class = policy.__class__
    params = deepcopy(policy.state_dict())
    policy.load_state_dict({name: th.rand_like(value) for name, value in params.items()})
    new_params = policy.state_dict()
    for key in params:
        assert not th.allclose(params[key], new_params[key])
    params = new_params
    selected_actions, _ = policy.predict(observations, deterministic=True)
    policy.save(tmp_path / "policy.pkl")
    del policy
    policy = policy_class.load(tmp_path / "policy.pkl")
    new_params = policy.state_dict()
    for key in params:
        assert th.allclose(params[key], new_params[key])
    new_selected_actions, _ = policy.predict(observations, deterministic=True)
    assert np.allclose(selected_actions, new_selected_actions, 1e-4)
    os.remove(tmp_path / "policy.pkl")


def test_load_invalid_object(tmp_path):
    """A learning-rate schedule that cannot be unpickled warns and names custom_objects.
    (SB3 rewrites the zip with the ``zip`` program; here with ``zipfile``.)"""
    path = tmp_path / "gcg_pendulum.zip"
    gcg("MlpPolicy", make("Pendulum-v1"), learning_rate=lambda _: 1.0).save(path)
    with zipfile.ZipFile(path) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"].decode())
    serialized = data["learning_rate"][":serialized:"]
    corrupted = base64.b64decode(serialized.encode()).replace(b"CodeType", b"CodeTyps")
    data["learning_rate"][":serialized:"] = base64.b64encode(corrupted).decode()
    files["data"] = json.dumps(data, indent=4).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    with pytest.warns(UserWarning, match=r"custom_objects"):
        GCG.load(path)
    with warnings.catch_warnings(record=True) as record:
        GCG.load(path, custom_objects=dict(learning_rate=lambda _: 1.0))
    assert len(record) == 0


def test_target_update_interval(tmp_path):
    """SB3's test_dqn_target_update_interval: kept on reload (a bootstrapped preset)."""
    env = DummyVecEnv([lambda: make("CartPole-v1")] * 2)
    model = gcg("MlpPolicy", env, preset="double_q", target_update_interval=100)
    model.save(tmp_path / "gcg_cartpole")
    del model
    model = GCG.load(tmp_path / "gcg_cartpole")
    os.remove(tmp_path / "gcg_cartpole.zip")
    assert model.target_update_interval == 100


@pytest.mark.filterwarnings("error")
def test_no_resource_warning(tmp_path):
    gcg("MlpPolicy", make("CartPole-v1")).save(tmp_path / "gcg_cartpole")
    GCG.load(tmp_path / "gcg_cartpole")
    gcg("MlpPolicy", make("CartPole-v1")).save(str(tmp_path / "gcg_cartpole"))
    GCG.load(str(tmp_path / "gcg_cartpole"))
    with tempfile.TemporaryFile() as fp:
        gcg("MlpPolicy", make("CartPole-v1")).save(fp)
        GCG.load(fp)
        assert not fp.closed
    model = gcg("MlpPolicy", make("Pendulum-v1"), buffer_size=200)
    model.save_replay_buffer(tmp_path / "replay")
    model.load_replay_buffer(tmp_path / "replay")
    model.save_replay_buffer(str(tmp_path / "replay"))
    model.load_replay_buffer(str(tmp_path / "replay"))
    with tempfile.TemporaryFile() as fp:
        model.save_replay_buffer(fp)
        fp.seek(0)
        model.load_replay_buffer(fp)
        assert not fp.closed


def test_cast_lr_schedule(tmp_path):
    model = gcg("MlpPolicy", make("Pendulum-v1"), learning_rate=lambda t: t * np.sin(1.0))
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))
    model.save(tmp_path / "gcg.zip")
    model = GCG.load(tmp_path / "gcg.zip")
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))


def test_save_load_net_arch_none(tmp_path):
    gcg("MlpPolicy", make("CartPole-v1"), policy_kwargs=dict(net_arch=None)).save(
        tmp_path / "gcg.zip"
    )
    model = GCG.load(tmp_path / "gcg.zip")
    assert model.policy.net_arch is not None  # None became the default
    os.remove(tmp_path / "gcg.zip")


# ---- test_predict.py -------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_auto_wrap(env_id):
    """A Gymnasium env is wrapped into a VecEnv."""
    model = gcg("MlpPolicy", make(env_id))
    model.learn(100)


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
@pytest.mark.parametrize("device", ["cpu", "cuda", "auto"])
def test_predict(env_id, device):
    if device == "cuda" and not th.cuda.is_available():
        pytest.skip("CUDA not available")
    model = gcg("MlpPolicy", make(env_id), device=device)
    env = make(env_id)
    vec_env = DummyVecEnv([lambda: make(env_id), lambda: make(env_id)])
    obs, _ = env.reset()
    action, _ = model.predict(obs)
    assert isinstance(action, np.ndarray)
    assert action.shape == env.action_space.shape
    assert env.action_space.contains(action)
    vec_env_obs = vec_env.reset()
    action, _ = model.predict(vec_env_obs)
    assert isinstance(action, np.ndarray)
    assert action.shape[0] == vec_env_obs.shape[0]
    # Exploration (SB3 checks DQN's epsilon-greedy here): the stochastic planner.
    model.exploration_rate = 1.0
    action, _ = model.predict(obs, deterministic=False)
    assert action.shape == env.action_space.shape
    assert env.action_space.contains(action)
    action, _ = model.predict(vec_env_obs, deterministic=False)
    assert action.shape[0] == vec_env_obs.shape[0]


def test_discrete_observation_space(tmp_path):
    """SB3's test_dqn_epsilon_greedy: predict on one Discrete observation (is_vectorized must
    not crash); then learn, save and load on it, SB3 one-hot encoding the observations."""
    env = select_env(True)
    model = gcg("MlpPolicy", env)
    model.exploration_rate = 1.0
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=False)
    assert env.action_space.contains(action)
    model.learn(300)
    assert model._n_updates > 0
    assert model.policy.model.members[0].features_extractor.features_dim == 10  # one-hot
    batch = np.arange(10)
    actions, _ = model.predict(batch, deterministic=True)
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env)
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], actions)


class SubClassedBox(spaces.Box):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)


class CustomSubClassedSpaceEnv(gym.Env):
    def __init__(self) -> None:
        super().__init__()
        self.observation_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)
        self.action_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        return (
            self.observation_space.sample(),
            0.0,
            np.random.rand() > 0.5,
            False,
            {"collision": False},
        )


def test_subclassed_space_env():
    env = CustomSubClassedSpaceEnv()
    model = gcg("MlpPolicy", env, policy_kwargs=dict(net_arch=[32]))
    model.learn(300)
    obs, _ = env.reset()
    env.step(model.predict(obs)[0])
