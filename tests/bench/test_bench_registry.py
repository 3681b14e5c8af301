"""gcg-bench's registry and hyperparameter files: every pair it promises can be built."""

from __future__ import annotations

import numpy as np
import pytest

from gcg_bench import hyperparams as hp
from gcg_bench.registry import ALGOS, ENVS, DistanceInfo, check_supported, make_env


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_hyperparameter_file_loads_for_every_supported_env(algo):
    for env_id, spec in ENVS.items():
        if spec.actions in ALGOS[algo].actions:
            params = hp.load_hyperparams(algo, env_id)
            assert params["policy"] in ALGOS[algo].load_class().policy_aliases
            assert params["n_envs"] >= 1


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_algorithm_builds_from_its_hyperparameters_on_the_hallways(algo):
    """The constructor accepts each hallway section as written (a setting that a preset rejects,
    such as a planner hold longer than its horizon, fails here rather than in a sweep)."""
    for env_id in ("GCGHallwayDiscrete-v0", "GCGHallway-v0"):
        if ENVS[env_id].actions not in ALGOS[algo].actions:
            continue
        env = make_env(env_id)
        small = {"buffer_size": 100} if "buffer_size" in hp.sections(algo)[env_id] else None
        kwargs = hp.algo_kwargs(algo, env_id, small)
        ALGOS[algo].load_class()(env=env, device="cpu", **kwargs)
        env.close()


def test_env_sections_merge_the_anchors_and_set_overrides_them(tmp_path, monkeypatch):
    (tmp_path / "gcg.yml").write_text(
        ".defaults: &defaults {policy: CnnPolicy, num_samples: 64, batch_size: 8}\n"
        "X-v0: {<<: *defaults, n_timesteps: 100, batch_size: 4}\n"
        "Y-v0: {<<: *defaults, n_timesteps: 200}\n"
    )
    monkeypatch.setattr(hp, "HYPERPARAMS_DIR", tmp_path)
    base = {"policy": "CnnPolicy", "num_samples": 64}
    assert hp.load_hyperparams("gcg", "Y-v0") == {**base, "batch_size": 8}
    assert hp.load_hyperparams("gcg", "X-v0") == {**base, "batch_size": 4}
    assert hp.load_hyperparams("gcg", "X-v0", {"batch_size": 2})["batch_size"] == 2
    assert list(hp.sections("gcg")) == ["X-v0", "Y-v0"]  # .defaults is no env
    assert (hp.n_timesteps("gcg", "X-v0"), hp.n_timesteps("gcg", "Y-v0")) == (100, 200)


def test_overrides_parse_yaml_values_per_algo_or_for_all():
    out = hp.parse_overrides(
        ["gcg.num_samples=128", "learning_rate=3e-4", "x=[1, 2]", "gcg.y=-1E5"], ["gcg", "ppo"]
    )
    assert out["gcg"] == {"num_samples": 128, "learning_rate": 3e-4, "x": [1, 2], "y": -1e5}
    assert out["ppo"] == {"learning_rate": 3e-4, "x": [1, 2]}
    with pytest.raises(ValueError, match="expected key=value"):
        hp.parse_overrides(["num_samples"], ["gcg"])


def test_the_benchmark_sets_the_collision_key_and_seed_itself():
    with pytest.raises(ValueError, match="collision_key"):
        hp.load_hyperparams("gcg", "GCGHallway-v0", {"collision_key": "crashed"})
    with pytest.raises(ValueError, match="seed"):
        hp.load_hyperparams("ppo", "GCGHallway-v0", {"seed": 3})
    with pytest.raises(ValueError, match="n_envs = 0"):
        hp.load_hyperparams("ppo", "GCGHallway-v0", {"n_envs": 0})


def test_check_supported_names_the_envs_an_algo_can_run():
    check_supported(["gcg", "ppo"], ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
    with pytest.raises(ValueError, match=r"dqn-nstep cannot run on GCGHallway-v0.*highway-fast"):
        check_supported(["dqn-nstep"], ["GCGHallway-v0"])
    with pytest.raises(ValueError, match="env 'Nope-v0' is not known"):
        check_supported(["gcg"], ["Nope-v0"])


def test_highway_gets_grayscale_images_and_a_distance_in_metres():
    env = make_env("highway-fast-v0", max_episode_steps=5)
    assert isinstance(env, DistanceInfo)
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 64, 36) and obs.dtype == np.uint8 and info["distance"] == 0.0
    total, done = 0.0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(1)  # IDLE
        total += info["speed"] / env.unwrapped.config["policy_frequency"]
        done = terminated or truncated
        assert info["distance"] == pytest.approx(total)
    assert total > 0
    env.close()


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_every_env_builds_with_the_declared_actions_and_four_frames(env_id):
    """Each benchmark env makes, reports distances and collisions, and has the action kind the
    registry promises ("speed": a Box whose second entry is the speed command)."""
    env = make_env(env_id, max_episode_steps=3)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.uint8 and 4 in obs.shape and info.get("distance", 0.0) == 0.0
    kind = ENVS[env_id].actions
    space = env.action_space
    if kind == "discrete":
        assert space.__class__.__name__ == "Discrete"
    else:
        assert space.shape == ((2,) if kind == "speed" else (1,))
    _, _, _, _, info = env.step(space.sample())
    assert ENVS[env_id].collision_key in info and "distance" in info
    env.close()


def test_algo_kwargs_give_the_settings_of_record_for_gcg_on_the_hallway():
    """The GCGHallway-v0 section of gcg.yml is the learning figure's settings of record."""
    kwargs = hp.algo_kwargs("gcg", "GCGHallway-v0")
    assert kwargs == {
        "policy": "CnnPolicy",
        "preset": "collision",
        "collision_key": "collision",
        "num_samples": 256,
        "planner_kwargs": {"hold": 2},
        "learning_rate": 3.0e-4,
        "learning_starts": 20000,
        "average_tau": 0.001,
        "gradient_steps": 1,
        "batch_size": 32,
        "buffer_size": 100000,
    }
    assert hp.algo_kwargs("gcg", "GCGHallway-v0", {"num_samples": 8})["num_samples"] == 8
    assert hp.algo_kwargs("dqn-nstep", "GCGHallwayDiscrete-v0")["n_steps"] == 5
    assert "n_envs" not in hp.algo_kwargs("ppo", "GCGHallway-v0")  # a runner key
    with pytest.raises(ValueError, match="dqn cannot run on GCGHallway-v0"):
        hp.algo_kwargs("dqn", "GCGHallway-v0")
    with pytest.raises(ValueError, match="algorithm 'td3' is not known"):
        hp.algo_kwargs("td3", "GCGHallway-v0")


@pytest.mark.parametrize("env_id", ["GCGHallwayDiscrete-v0", "highway-fast-v0"])
def test_the_gcg_presets_share_their_settings_on_the_comparison_envs(env_id):
    """gcg, gcg-double-q and gcg-nstep differ only in the graph (the preset) where they are
    compared; on GCGHallwayDiscrete-v0 those are the settings of record of GCGHallway-v0."""
    settings = [hp.load_hyperparams(a, env_id) for a in ("gcg", "gcg-double-q", "gcg-nstep")]
    assert settings[0] == settings[2]
    # A plan of H = 1 step has nothing to hold: double Q keeps hold 1 and shares the rest.
    held = {k: v for k, v in settings[0].items() if k != "planner_kwargs"}
    assert settings[1] == held
    if env_id == "GCGHallwayDiscrete-v0":
        record = hp.load_hyperparams("gcg", "GCGHallway-v0")
        assert {k: settings[0][k] for k in record} == record


def test_algo_kwargs_build_the_algorithm_as_the_readme_does():
    from gcg_agent import GCG

    env = make_env("GCGHallway-v0")
    model = GCG(env=env, **hp.algo_kwargs("gcg", "GCGHallway-v0", {"buffer_size": 100}))
    assert (model.num_samples, model.learning_starts, model.average_tau) == (256, 20000, 0.001)
    assert model.planner_kwargs == {"hold": 2} and model.gradient_steps == 1
    env.close()


@pytest.mark.parametrize("algo", ["gcg", "ppo", "sac"])
def test_the_settings_of_gcghallway_transfer_untuned_to_the_other_envs(algo):
    """GCG-Nav 50k: GCG, PPO and SAC run with their GCGHallway-v0 choice on the other hallways
    and the forest (docs/protocol.md)."""
    chosen = hp.load_hyperparams(algo, "GCGHallway-v0")
    for env_id in ("GCGHallwayEmpty-v0", "GCGHallway3D-v0", "GCGForest3D-v0"):
        assert hp.load_hyperparams(algo, env_id) == chosen, env_id
