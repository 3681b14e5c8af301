"""GCGHallway3D-v0: the 2D hallway's layout in pybullet, checkers, seeding, collisions, errors."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import gcg_envs
from gcg_envs.hallway import INFO_KEYS
from gcg_envs.hallway3d import Hallway3DEnv
from gcg_envs.layout import INNER_HALF, OUTER_HALF, WALLS
from gcg_envs.world3d import MAX_COMPOUND, free_side_normals

ID = "GCGHallway3D-v0"
DEPTH = {"observation": {"type": "depth"}}
CHECKED = [
    None,
    DEPTH,
    {"action": {"type": "discrete"}},
    {"action": {"speed_range": [0.5, 4.0]}, "mode": "lifelong"},
]


def make(config: dict | None = None, **kwargs) -> gym.Env:
    return gym.make(ID, config=config, **kwargs)


def in_corridor(position: tuple[float, float]) -> bool:
    return INNER_HALF < max(abs(position[0]), abs(position[1])) < OUTER_HALF


def rollout(env: gym.Env, seed: int, steps: int) -> np.ndarray:
    """Observations of ``steps`` seeded random steps (a continuous action space), resetting as
    episodes end."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    frames = [obs]
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        frames.append(obs)
        if terminated or truncated:
            frames.append(env.reset()[0])
    return np.stack(frames)


def test_registered_with_the_2d_spaces():
    assert set(gcg_envs.ENV_IDS_3D) <= set(gym.registry)
    for config in (None, DEPTH, {"action": {"type": "discrete"}}):
        flat, deep = gym.make("GCGHallway-v0", config=config), make(config)
        assert flat.observation_space == deep.observation_space
        assert flat.action_space == deep.action_space
    assert make().observation_space == gym.spaces.Box(0, 255, (36, 64, 4), np.uint8)


def check_envs_without_warnings(env_id: str, config: dict | None) -> None:
    """gymnasium's and SB3's env checkers on ``env_id`` with ``config``, warnings as errors."""
    gym_env = gym.make(env_id, config=config, render_mode="rgb_array")
    sb3_env = gym.make(env_id, config=config)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym_env.unwrapped)
        sb3_check_env(sb3_env, warn=True)
    gym_env.close()
    sb3_env.close()


@pytest.mark.parametrize("config", CHECKED)
def test_gymnasium_and_sb3_check_env_without_warnings(config):
    check_envs_without_warnings(ID, config)


def test_same_layout_and_spawn_as_the_2d_env():
    flat, deep = gym.make("GCGHallway-v0"), make()
    for seed in range(5):
        _, info_2d = flat.reset(seed=seed)
        _, info_3d = deep.reset(seed=seed)
        a, b = flat.unwrapped.layout, deep.unwrapped.layout
        for name in ("walls", "circles", "boxes", "spawn"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert info_2d == info_3d


def test_every_obstacle_is_a_collision_shape():
    """pybullet keeps 16 children of a compound shape; the world must split larger sets."""
    env = make({"clutter": {"count": 60}})
    env.reset(seed=0)
    world, layout = env.unwrapped._world, env.unwrapped.layout
    shapes = [
        shape
        for body in world.static_bodies
        for shape in pb.getCollisionShapeData(body, -1, physicsClientId=world.client)
    ]
    assert len(layout.boxes) + len(layout.circles) == 60 > MAX_COMPOUND
    assert len(shapes) == len(layout.walls) + 60
    assert sum(s[2] == pb.GEOM_CYLINDER for s in shapes) == len(layout.circles)


def test_depth_scan_matches_the_2d_ray_caster():
    """rayTestBatch in the 3D world reads what the 2D caster reads in the same hallway."""
    config = {"observation": {"type": "depth", "frame_stack": 1}}
    flat, deep = gym.make("GCGHallway-v0", config=config), make(config)
    diffs = []
    for seed in range(8):
        diffs.append(np.abs(flat.reset(seed=seed)[0] - deep.reset(seed=seed)[0]))
    diffs = np.concatenate(diffs)
    # Bullet rounds box corners by its collision margin, so a ray grazing a corner may miss.
    assert np.median(diffs) < 1e-4 and np.mean(diffs < 0.01) > 0.98


def test_walls_face_the_corridor():
    normals = free_side_normals(WALLS)
    middles = (WALLS[:, :2] + WALLS[:, 2:]) / 2
    for middle, normal in zip(middles, normals, strict=True):
        assert in_corridor(tuple(middle + 0.1 * normal)) and not in_corridor(
            tuple(middle - 0.1 * normal)
        )


def test_reset_step_info_and_image():
    env = make({"clutter": {"count": 0}})
    obs, info = env.reset(seed=0)
    assert set(info) == set(INFO_KEYS) and not info["collision"]
    assert all(np.array_equal(obs[..., 0], obs[..., k]) for k in range(4))
    assert obs[0, 32, 0] == 30 and obs[-1, 32, 0] == 90  # ceiling and floor straight ahead
    assert len(np.unique(obs)) >= 3  # walls are drawn between them
    start = np.array(info["position"])
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
    assert set(info) == set(INFO_KEYS)
    assert reward == pytest.approx(0.5) and info["distance"] == pytest.approx(0.5)
    assert np.hypot(*(np.array(info["position"]) - start)) == pytest.approx(0.5, abs=1e-6)
    assert not (terminated or truncated or info["collision"])
    np.testing.assert_array_equal(obs[..., :3], np.repeat(obs[..., :1], 3, axis=-1))


def test_driving_into_a_wall_sets_the_collision_flag():
    env = make({"clutter": {"count": 0}, "reward": {"collision_penalty": 10.0}})
    env.reset(seed=0)
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(np.array([-1.0], np.float32))
        assert in_corridor(info["position"])
        if info["collision"]:
            break
    assert info["collision"] and terminated and not truncated  # right turn: the outer wall
    assert info["collision_speed"] == 2.0 and reward < 0.5 - 10.0 + 1e-9
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(1, np.float32))


def test_lifelong_mode_backs_up_and_stays_in_the_corridor():
    env = make({"mode": "lifelong", "max_episode_steps": 150})
    env.reset(seed=0)
    collisions = 0
    for _ in range(150):
        _, _, terminated, truncated, info = env.step(np.array([1.0], np.float32))
        assert not terminated and in_corridor(info["position"])
        collisions += info["collision"]
    assert truncated and collisions >= 2


def test_same_seed_same_observations_even_after_a_collision():
    fresh = rollout(make(), 5, 300)
    used = make()
    used.reset(seed=6)
    while not used.step(np.ones(1, np.float32))[2]:  # end the last episode in a collision
        pass
    np.testing.assert_array_equal(fresh, rollout(used, 5, 300))
    assert not np.array_equal(fresh[:30], rollout(make(), 6, 30))


def test_same_seed_same_observations_across_processes():
    code = (
        "import hashlib, numpy as np, gymnasium as gym, gcg_envs\n"
        f"env = gym.make({ID!r}); obs, _ = env.reset(seed=11)\n"
        "h = hashlib.sha256(obs.tobytes()); rng = np.random.default_rng(0)\n"
        "for _ in range(200):\n"
        "    obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))\n"
        "    h.update(obs.tobytes())\n"
        "    if term or trunc: h.update(env.reset()[0].tobytes())\n"
        "print(h.hexdigest())"
    )
    runs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True) for _ in "ab"
    ]
    assert runs[0].returncode == 0, runs[0].stderr
    assert runs[0].stdout == runs[1].stdout


@pytest.mark.parametrize(
    "action", [np.array([np.nan], np.float32), np.array([1.5], np.float32), np.zeros(2), "left"]
)
def test_bad_actions_raise_value_error(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action .*(\[-1, 1\]|shape)"):
        env.step(action)


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"speed": 0.0}, r"config\['speed'\] = 0.0 is not allowed"),
        ({"observation": {"fov": 200}}, r"config\['observation'\]\['fov'\] = 200"),
        ({"colour": 1}, r"unknown key config\['colour'\]"),
    ],
)
def test_bad_config_raises_value_error(config, match):
    with pytest.raises(ValueError, match=match):
        make(config)


def test_render_is_an_outside_view_and_human_is_refused():
    env = make(render_mode="rgb_array")
    with pytest.raises(ResetNeeded):
        env.render()
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (360, 640, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5
    with pytest.raises(ValueError, match="render_mode 'human'"):
        Hallway3DEnv(render_mode="human")  # gym.make would wrap it in HumanRendering


def test_render_does_not_change_the_episode():
    """The outside view adds and removes visual-only bodies; frames and contacts stay equal."""
    plain, rendered = make(), make(render_mode="rgb_array")
    for env in (plain, rendered):
        env.reset(seed=2)
    for _ in range(100):
        rendered.render()
        a = plain.step(np.array([-1.0], np.float32))
        b = rendered.step(np.array([-1.0], np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]
        if a[2]:
            break
    assert a[2] and a[4]["collision"]


def test_import_needs_no_pybullet_and_make_says_what_is_missing():
    code = (
        "import sys; sys.modules['pybullet'] = None\n"
        "import gymnasium as gym, gcg_envs\n"
        "assert {'GCGHallway3D-v0', 'GCGForest3D-v0'} <= set(gym.registry)\n"
        "gym.make('GCGHallway-v0').reset(seed=0)\n"
        "try:\n"
        "    gym.make('GCGHallway3D-v0')\n"
        "except ImportError as error:\n"
        "    print(error)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert 'pip install "gcg-nav[3d]"' in out.stdout  # the extra that installs pybullet
    code = "import sys, gcg_envs; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("env_id", sorted(gcg_envs.ENV_IDS_3D))
def test_3d_envs_without_pybullet_raise_an_import_error_naming_the_extra(env_id, monkeypatch):
    monkeypatch.setitem(sys.modules, "pybullet", None)  # import pybullet raises ImportError
    for name in ("gcg_envs.world3d", "gcg_envs.hallway3d", "gcg_envs.forest3d"):
        monkeypatch.delitem(sys.modules, name, raising=False)  # imported afresh by make()
    with pytest.raises(ImportError, match=r'need pybullet.*pip install "gcg-nav\[3d\]"'):
        gym.make(env_id)


def rss_mb() -> float:
    """Resident memory of this process [MB] (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def soak(env_id: str, config: dict | None, steps: int, seed: int) -> int:
    """Random steps: no exception, NaN or leak; the agent stays on its plane inside the map.

    :return: the number of collisions.
    """
    env = gym.make(env_id, config=config)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(4096)]
    world = env.unwrapped._world
    half = env.unwrapped.map_half
    inner = INNER_HALF if env_id == ID else 0.0
    collisions, episodes, warm = 0, 0, None
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(actions[t % 4096])
        (x, y, z), _ = pb.getBasePositionAndOrientation(world.agent, physicsClientId=world.client)
        ring = max(abs(x), abs(y))
        ok = inner < ring < half and abs(z - world.scene.agent_z) < 1e-6
        if not ok or not math.isfinite(reward) or not np.all(np.isfinite(obs)):
            raise AssertionError(f"step {t}: position {(x, y, z)}, reward {reward}")
        assert (x, y) == info["position"]
        collisions += info["collision"]
        if terminated or truncated:
            episodes += 1
            env.reset()
        if t == steps // 5:
            warm = (rss_mb(), episodes)
    # pybullet keeps what it is given; a leak of the meshes once cost 0.4 MB per episode.
    grown, later = rss_mb() - warm[0], episodes - warm[1]
    assert grown < 2.0 + 0.01 * later, f"{grown:.1f} MB more after {later} more episodes"
    env.close()
    return collisions


@pytest.mark.parametrize(
    "config", [None, {"mode": "lifelong", "action": {"speed_range": [0.5, 4.0]}, **DEPTH}]
)
def test_short_soak(config):
    assert soak(ID, config, 1500, seed=0) > 5


@pytest.mark.timeout(3600)  # about 1 minute at 800 steps/s; far longer on a busy machine
@pytest.mark.parametrize(
    "config",
    [  # seconds: rough time on a busy 2-core machine, only to order the suite
        pytest.param(None, marks=pytest.mark.slow(seconds=115)),
        pytest.param(
            {"mode": "lifelong", "action": {"speed_range": [0.5, 4.0]}, **DEPTH},
            marks=pytest.mark.slow(seconds=50),
        ),
    ],
)
def test_forty_thousand_random_steps(config):
    assert soak(ID, config, 40_000, seed=1) > 40


@pytest.fixture
def one_torch_thread():
    """A tiny model trains faster on one thread (and far faster on a busy machine)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def learn_a_little(env_id: str) -> None:
    """A tiny GCG run trains, and its planner returns an action of the space."""
    from gcg_agent import GCG

    env = gym.make(env_id)
    model = GCG(
        "CnnPolicy",
        env,
        preset="collision",
        horizon=4,
        num_samples=16,
        target_num_samples=8,
        learning_starts=40,
        batch_size=8,
        buffer_size=1000,
        seed=0,
        device="cpu",
    ).learn(100)
    assert model.num_timesteps == 100 and model._n_updates > 0
    assert np.isfinite(model.logger.name_to_value["train/loss"])
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))


@pytest.mark.usefixtures("one_torch_thread")
def test_gcg_learns_a_little():
    learn_a_little(ID)
