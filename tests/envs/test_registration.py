"""Registration, Gymnasium's and SB3's env checkers, and use from other processes."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import gcg_envs

CARDS = Path(__file__).resolve().parents[2] / "docs" / "envs"
CARD_OF = {
    "GCGHallway-v0": "hallway.md",
    "GCGHallwayDiscrete-v0": "hallway.md",
    "GCGHallwayEmpty-v0": "hallway.md",
    "GCGHallway3D-v0": "hallway3d.md",
    "GCGForest3D-v0": "forest3d.md",
}

CHECKED = [
    ("GCGHallway-v0", None),
    ("GCGHallwayDiscrete-v0", None),
    ("GCGHallwayEmpty-v0", None),
    ("GCGHallway-v0", {"observation": {"type": "depth"}}),
    ("GCGHallway-v0", {"action": {"speed_range": [0.5, 4.0]}, "mode": "lifelong"}),
]


def test_every_id_is_registered():
    assert set(gcg_envs.ENV_IDS) <= set(gym.registry)
    assert set(gcg_envs.ENV_IDS) == {"GCGHallway-v0", "GCGHallwayDiscrete-v0", "GCGHallwayEmpty-v0"}


@pytest.mark.parametrize("env_id", sorted({**gcg_envs.ENV_IDS, **gcg_envs.ENV_IDS_3D}))
def test_every_id_has_a_version_history_in_its_docstring_and_card(env_id):
    """Gymnasium's convention: the env card names what each version of the id is."""
    version = env_id.rsplit("-v", 1)[1]
    if env_id in gcg_envs.ENV_IDS_3D:
        pytest.importorskip("pybullet")
    doc = load_env_creator(gym.spec(env_id).entry_point).__doc__
    history = doc.split("## Version History", 1)[1]
    assert re.search(rf"^\s*\* v{version}: \S", history, re.MULTILINE), env_id
    card = (CARDS / CARD_OF[env_id]).read_text().split("## Version History", 1)[1]
    assert f"- v{version} (`{env_id}`): " in card


def test_register_is_idempotent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is overridden
        gcg_envs.register_envs()
        gcg_envs.register_envs()


@pytest.mark.parametrize(("env_id", "config"), CHECKED)
def test_gymnasium_check_env_without_warnings(env_id, config):
    env = gym.make(env_id, config=config, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize(("env_id", "config"), CHECKED)
def test_sb3_check_env_without_warnings(env_id, config):
    env = gym.make(env_id, config=config)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    env.close()


def _run(code: str) -> str:
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    return result.stdout


def test_import_does_not_import_torch_or_sb3():
    out = _run(
        "import sys, gcg_envs, gymnasium as gym\n"
        "env = gym.make('GCGHallway-v0'); env.reset(seed=0)\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    )
    assert out.strip() == "[]"


def test_same_seed_same_observations_across_processes():
    code = (
        "import hashlib, numpy as np, gymnasium as gym, gcg_envs\n"
        "env = gym.make('GCGHallway-v0'); obs, _ = env.reset(seed=11)\n"
        "h = hashlib.sha256(obs.tobytes()); rng = np.random.default_rng(0)\n"
        "for _ in range(1000):\n"
        "    obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))\n"
        "    h.update(obs.tobytes())\n"
        "    if term or trunc: h.update(env.reset()[0].tobytes())\n"
        "print(h.hexdigest())"
    )
    assert _run(code) == _run(code)


def test_make_by_module_path_in_fresh_subprocesses():
    """SubprocVecEnv with spawn: the workers never imported gcg_envs themselves."""
    venv = make_vec_env(
        "gcg_envs:GCGHallway-v0",
        n_envs=2,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "spawn"},
        seed=0,
    )
    try:
        obs = venv.reset()
        assert obs.shape == (2, 36, 64, 4)
        obs, rewards, _dones, infos = venv.step(np.zeros((2, 1), np.float32))
        assert rewards.shape == (2,) and "collision" in infos[0]
    finally:
        venv.close()
