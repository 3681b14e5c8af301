"""GCG as an SB3 algorithm: presets learn, save/load, resume exactly, determinism, target updates,
vec envs, callbacks, ensembles, errors."""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecTransposeImage

import gcg_agent.gcg
from gcg_agent import GCG, PRESETS, GCGPolicy, MlpPolicy
from tests.agent.common import DEPTH_ENV, sequences, speed_env, tiny

#: The settings of record's shape (random shooting holding each action 2 steps, averaged
#: weights) at a tiny K and buffer.
RECORD_LIKE: dict[str, Any] = {"planner_kwargs": {"hold": 2}, "average_tau": 0.01}


@pytest.mark.parametrize("preset", list(PRESETS))
@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_every_preset_learns_a_little(preset, env_id):
    env = gym.make(env_id)
    model = tiny(env, preset).learn(100)
    assert model.num_timesteps == 100 and model._n_updates > 0
    assert np.isfinite(model.logger.name_to_value["train/loss"])
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(
        action if env_id.endswith("Discrete-v0") else action.astype(np.float32)
    )


def test_presets_instantiate_the_paper_graph():
    env = gym.make("GCGHallway-v0")
    for preset, horizon, objective, target in (
        ("collision", 16, "collision", False),
        ("double_q", 1, "value", True),
        ("nstep_double_q", 5, "value", True),
        ("hybrid", 16, "hybrid", True),
    ):
        model = tiny(env, preset)
        assert model.horizon == horizon == model.policy.horizon == model.replay_buffer.horizon
        assert model.policy.objective.kind == objective
        assert (model.policy.model_target is not None) == target == model.bootstrap
        assert model.replay_buffer.bootstrap_steps == (horizon if target else 0)
    model = tiny(env, "hybrid", horizon=8)
    assert model.horizon == 8 and model.replay_buffer.bootstrap_steps == 8
    assert model.learning_rate == 1e-4 and model.batch_size == 8 and model.gamma == 0.99
    assert GCG.policy_aliases["CnnPolicy"] is GCGPolicy
    assert GCG.policy_aliases["MlpPolicy"] is MlpPolicy


def test_save_load_gives_identical_deterministic_predictions(tmp_path):
    env = gym.make("GCGHallway-v0")
    model = tiny(env, num_samples=64).learn(80)
    obs, _ = env.reset(seed=3)
    first, _ = model.predict(obs, deterministic=True)
    again, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(first, again)  # a pure function of obs and weights
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env, device="cpu")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], first)
    for key, value in model.get_parameters()["policy"].items():
        th.testing.assert_close(loaded.get_parameters()["policy"][key], value)
    loaded.set_parameters(model.get_parameters())


def assert_same_run(a: GCG, b: GCG) -> None:
    """Two runs are the same bit for bit: weights (online, average), optimizer state, counters,
    the exploration rate and the stored data."""
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert th.equal(sa[key], sb[key]), key
    oa, ob = a.policy.optimizer.state_dict()["state"], b.policy.optimizer.state_dict()["state"]
    assert oa.keys() == ob.keys() and len(oa) > 0
    for key in oa:
        for name, value in oa[key].items():
            assert th.equal(value, ob[key][name]), (key, name)
    for name in ("num_timesteps", "_n_updates", "_n_calls", "_episode_num", "exploration_rate"):
        assert getattr(a, name) == getattr(b, name), name
    ra, rb = a.replay_buffer, b.replay_buffer
    assert (ra.pos, ra.full) == (rb.pos, rb.full)
    for name in ("observations", "actions", "rewards", "collisions", "ends", "terminated"):
        np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)


def hallway(steps: int = 30) -> gym.Env:
    """GCGHallway-v0 with short episodes, so that runs of 200 steps hold several."""
    return gym.make("GCGHallway-v0", max_episode_steps=steps)


def test_learning_in_two_calls_is_learning_straight_through():
    """learn(100) then learn(100, reset_num_timesteps=False) is learn(200), bit for bit."""
    straight = tiny(hallway(), **RECORD_LIKE).learn(200)
    split = tiny(hallway(), **RECORD_LIKE).learn(100)
    split.learn(100, reset_num_timesteps=False)
    assert split.num_timesteps == 200 and split._episode_num >= 6
    assert_same_run(straight, split)
    # ... and the buffer keeps each 36 x 64 frame once (10^6 transitions fit in 3 GB)
    buffer = straight.replay_buffer
    assert buffer.dedup and buffer.observations.shape == (2000, 1, 1, 36, 64)


def test_save_load_and_learning_more_continues_exactly(tmp_path):
    """learn, save the model and its buffer, load them (the same env, not reset), learn more:
    the same as learning more without saving, given the same random streams from there on
    (SB3 saves no random state: both restart them with the same seed)."""

    def first_half() -> GCG:
        return tiny(hallway(), **RECORD_LIKE).learn(100)

    kept, saved = first_half(), first_half()
    saved.save(tmp_path / "m")
    saved.save_replay_buffer(tmp_path / "buffer")
    loaded = GCG.load(tmp_path / "m", env=saved.get_env(), device="cpu", force_reset=False)
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert_same_run(kept, loaded)
    for model in (kept, loaded):
        model.set_random_seed(1)  # numpy, torch, the action space, the env's next reset
        model.policy.reseed(1)  # the planner's stream
        model.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 200
    assert_same_run(kept, loaded)


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("GCGHallway-v0", RECORD_LIKE),
        ("GCGHallwayDiscrete-v0", {"planner": "cem", "planner_kwargs": {"elites": 4}}),
    ],
    ids=["random-shooting", "cem"],
)
def test_the_same_seed_gives_the_same_run(env_id, kwargs):
    """Two runs with one seed: the same weights, data and actions; another seed differs."""
    runs = [tiny(gym.make(env_id), **kwargs).learn(100) for _ in range(2)]
    assert_same_run(*runs)
    obs, _ = gym.make(env_id).reset(seed=5)
    for deterministic in (True, False):
        actions = [model.predict(obs, deterministic=deterministic)[0] for model in runs]
        np.testing.assert_array_equal(*actions)
    other = tiny(gym.make(env_id), **{**kwargs, "seed": 1}).learn(100)
    weights = [
        m.policy.state_dict()["model.members.0.initial_state.weight"] for m in (runs[0], other)
    ]
    assert not th.equal(*weights)
    assert not np.array_equal(runs[0].replay_buffer.actions, other.replay_buffer.actions)


def test_target_network_copies_the_online_weights_every_interval(monkeypatch):
    """As SB3's DQN: after every target_update_interval // n_envs env-step calls."""
    venv = make_vec_env("GCGHallwayDiscrete-v0", n_envs=2, seed=0)
    model = tiny(venv, "double_q", target_update_interval=10, learning_starts=20)
    policy, updates, copied = model.policy, [], []
    real = gcg_agent.gcg.polyak_update

    def recording(params, target_params, tau):
        updates.append((model._n_calls, tau))
        real(params, target_params, tau)
        copied.append([p.detach().clone() for p in policy.model.parameters()])

    monkeypatch.setattr(gcg_agent.gcg, "polyak_update", recording)
    model.learn(60)  # 30 calls of 2 envs
    assert updates == [(calls, 1.0) for calls in (5, 10, 15, 20, 25, 30)]
    target = list(policy.model_target.parameters())
    assert all(th.equal(t, c) for t, c in zip(target, copied[-1], strict=True))
    online = list(policy.model.parameters())
    assert not all(th.equal(t, o) for t, o in zip(target, online, strict=True))  # trained on
    updates.clear()
    tiny(venv, learning_starts=20).learn(60)  # the collision preset has no target network
    assert updates == []


@pytest.mark.parametrize("n_envs", [1, 4])
def test_predict_shapes_on_vec_envs(n_envs):
    venv = make_vec_env("GCGHallway-v0", n_envs=n_envs, seed=0)
    model = tiny(venv).learn(80)
    obs = venv.reset()
    actions, state = model.predict(obs, deterministic=True)
    assert actions.shape == (n_envs, 1) and state is None
    discrete = make_vec_env("GCGHallwayDiscrete-v0", n_envs=n_envs, seed=0)
    model = tiny(discrete).learn(80)
    actions, _ = model.predict(discrete.reset(), deterministic=True)
    assert actions.shape == (n_envs,) and actions.dtype.kind == "i"


def test_channel_first_observations_work():
    venv = VecTransposeImage(make_vec_env("GCGHallway-v0", n_envs=1, seed=0))
    assert venv.observation_space.shape == (4, 36, 64)
    model = tiny(venv).learn(60)
    actions, _ = model.predict(venv.reset(), deterministic=True)
    assert actions.shape == (1, 1)


def test_mlp_policy_on_depth_observations():
    env = gym.make("GCGHallway-v0", config=DEPTH_ENV)
    model = tiny(env, policy="MlpPolicy").learn(60)
    assert isinstance(model.policy, MlpPolicy)
    net = model.policy.model.members[0]
    assert net.obs_net[0].in_features == 4 * 64
    assert [m.out_features for m in net.obs_net if isinstance(m, th.nn.Linear)] == [256, 128]
    model = tiny(env, policy="MlpPolicy", policy_kwargs={"net_arch": [32], "rnn_units": 16})
    assert model.policy.model.members[0].rnn.hidden_size == 16


def test_highway_env_with_its_collision_key():
    import highway_env  # noqa: F401

    env = gym.make("highway-fast-v0")
    model = tiny(env, policy="MlpPolicy", collision_key="crashed", learning_starts=20)
    model.learn(40)
    assert model.replay_buffer.collision_key == "crashed" and model._n_updates > 0


def test_missing_collision_key_fails_on_the_first_step():
    env = gym.make("GCGHallway-v0")
    model = tiny(env, collision_key="bump")
    with pytest.raises(KeyError, match=r"info\['bump'\]"):
        model.learn(5)


def test_callbacks_logger_and_evaluate_policy(tmp_path):
    env = gym.make("GCGHallway-v0")
    model = tiny(env)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    eval_cb = EvalCallback(
        gym.make("GCGHallway-v0"), eval_freq=50, n_eval_episodes=1, log_path=str(tmp_path / "eval")
    )
    checkpoint = CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"))
    model.learn(100, callback=[eval_cb, checkpoint], log_interval=1)
    assert (tmp_path / "eval" / "evaluations.npz").exists()
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == [
        "rl_model_100_steps.zip",
        "rl_model_50_steps.zip",
    ]
    log = (tmp_path / "log" / "progress.csv").read_text()
    for key in ("train/collision_loss", "train/collision_accuracy", "rollout/exploration_rate"):
        assert key in log
    mean, _ = evaluate_policy(model, env, n_eval_episodes=2)
    assert mean > 0


def test_exploration_schedules_and_resume_exactly(tmp_path):
    env = gym.make("GCGHallwayDiscrete-v0")
    model = tiny(env, exploration_schedule=[(0, 1.0), (100, 0.1), (200, 0.01)])
    model.learn(150)
    assert model.exploration_rate == pytest.approx(0.1 - 0.09 * 0.5)
    model.save(tmp_path / "m")
    model.save_replay_buffer(tmp_path / "buffer")
    resumed = GCG.load(tmp_path / "m", env=env, device="cpu")
    resumed.load_replay_buffer(tmp_path / "buffer")
    assert resumed.replay_buffer.size() == model.replay_buffer.size()
    assert resumed.replay_buffer.pos == model.replay_buffer.pos
    resumed.learn(100, reset_num_timesteps=False)
    assert resumed.num_timesteps == 250
    assert resumed.exploration_rate == pytest.approx(0.01)  # the schedule continued at 250


def test_nan_loss_stops_with_a_clear_error_and_keeps_the_weights(tmp_path, monkeypatch):
    env = gym.make("GCGHallway-v0")
    model = tiny(env).learn(60)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    real_sample = model.replay_buffer.sample

    def poisoned(batch_size, env=None):
        data = real_sample(batch_size)
        return data._replace(labels=data.labels * float("nan"))

    monkeypatch.setattr(model.replay_buffer, "sample", poisoned)
    with pytest.raises(FloatingPointError, match=r"loss is nan at gradient step \d+ \(env step"):
        model.learn(10, reset_num_timesteps=False)
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, before[key]), key
    model.save(tmp_path / "after_nan")  # still a valid model
    GCG.load(tmp_path / "after_nan", device="cpu")


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"preset": "sarsa"}, "preset = 'sarsa' is not known"),
        ({"horizon": 0}, "horizon = 0 is not allowed"),
        ({"horizon": True}, "horizon = True is not allowed"),
        ({"horizon": 2.5}, "horizon = 2.5 is not allowed: must be an integer >= 1"),
        ({"num_samples": -1}, "num_samples = -1"),
        ({"num_samples": True}, "num_samples = True is not allowed: must be an integer >= 1"),
        ({"learning_starts": -1}, "learning_starts = -1 is not allowed: must be an integer >= 0"),
        ({"batch_size": False}, "batch_size = False is not allowed"),
        ({"target_update_interval": 0}, "target_update_interval = 0 is not allowed"),
        ({"target_num_samples": 0}, "target_num_samples = 0 is not allowed"),
        ({"planner": "mppi"}, "planner = 'mppi'"),
        ({"planner_kwargs": {"hold": 17}}, "hold = 17 is not allowed: must be an integer in [1, H"),
        ({"planner_kwargs": {"hold": 2.0}}, "hold = 2.0 is not allowed"),
        ({"planner_kwargs": {"hold": True}}, "hold = True is not allowed"),
        (
            {"planner_kwargs": {"iterations": 2}},
            "planner_kwargs ['iterations'] are not known for planner = 'random_shooting': "
            "allowed ['hold']",
        ),
        (
            {"planner": "cem", "planner_kwargs": {"elites": 100}},
            "1 <= elites <= num_samples, got iterations = 3, elites = 100",
        ),
        ({"exploration_schedule": [(10, 1.0), (5, 0.1)]}, "strictly increasing"),
        (
            {"exploration_schedule": [(-5, 0.25), (100, 0.1)]},
            "schedule point (-5, 0.25) is not allowed: env steps must be >= 0",
        ),
        (
            {"exploration_schedule": [(0, 0.25), (100.5, 0.1)]},
            "schedule point (100.5, 0.1) is not allowed: env steps must be whole numbers",
        ),
        ({"exploration_schedule": [(False, 0.25), (10, 0.1)]}, "schedule point (False, 0.25)"),
        (
            {"exploration_schedule": [(0, 0.25), (100, -0.1)]},
            "exploration_schedule value -0.1 at env step 100 is not allowed: each value must be "
            "a std >= 0",
        ),
        ({"exploration_schedule": [(0, float("nan"))]}, "exploration_schedule value nan at env"),
        ({"average_tau": 1.5}, "average_tau = 1.5 is not allowed: must be a number in [0, 1]"),
        ({"average_tau": "0.1"}, "average_tau = '0.1' is not allowed"),
        ({"average_tau": True}, "average_tau = True is not allowed"),
        ({"ensemble_size": 0}, "ensemble_size = 0 is not allowed"),
        ({"ensemble_size": True}, "ensemble_size = True is not allowed"),
        ({"dropout": 1.0}, "dropout = 1.0 is not allowed: must be a number in [0, 1)"),
        ({"dropout": False}, "dropout = False is not allowed: must be a number in [0, 1)"),
        ({"mc_samples": 0}, "mc_samples = 0 is not allowed: must be an integer >= 1"),
        ({"mc_samples": 4}, "mc_samples = 4 needs dropout > 0"),
        ({"risk_lambda": -1.0, "ensemble_size": 2}, "risk_lambda = -1.0"),
        ({"risk_lambda": True}, "risk_lambda = True is not allowed: must be a finite number >= 0"),
        ({"risk_lambda": 1.0}, "risk_lambda = 1.0 weights the spread of an ensemble or of"),
        ({"risk_const": float("nan")}, "risk_const = nan"),
        (
            {"ensemble_size": 3, "preset": "double_q"},
            "ensemble_size, dropout, risk_lambda, risk_const and speed_cost are settings of the "
            "collision preset, got preset = 'double_q'",
        ),
        ({"speed_cost": {"speed": 3}}, "speed_cost keys ['speed'] are not known"),
        ({"speed_cost": {"speed_range": [4, 1]}}, "speed_cost['speed_range'] = [4, 1]"),
        ({"speed_cost": {"target_speed": 9.0}}, "speed_cost['target_speed'] = 9.0"),
        ({"speed_cost": {"collision_weight": -1}}, "speed_cost['collision_weight'] = -1.0"),
        (
            {"policy_kwargs": {"planning_dtype": "float16"}},
            "planning_dtype = 'float16' is not known: must be one of ['float32', 'bfloat16']",
        ),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        tiny(speed_env(), **kwargs)


def test_an_epsilon_above_one_is_a_clear_error():
    with pytest.raises(ValueError, match=re.escape("value 1.5 at env step 0 is not allowed: each")):
        tiny("GCGHallwayDiscrete-v0", exploration_schedule=[(0, 1.5)])


def test_speed_cost_needs_a_speed_action_or_range():
    with pytest.raises(ValueError, match="Box action space whose second entry is the speed"):
        tiny(gym.make("GCGHallwayDiscrete-v0"), speed_cost={"speed_range": [1, 2]})
    with pytest.raises(ValueError, match="has no 'speed_range'"):
        tiny(gym.make("GCGHallway-v0"), speed_cost={})


class StartsAtOne(gym.ActionWrapper):
    """GCGHallwayDiscrete-v0 with its actions numbered 1..3."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = gym.spaces.Discrete(3, start=1)

    def action(self, action: int) -> int:
        return int(action) - 1


def test_discrete_actions_must_start_at_zero():
    env = StartsAtOne(gym.make("GCGHallwayDiscrete-v0"))
    with pytest.raises(ValueError, match=r"numbered from 0, got Discrete\(3, start=1\)"):
        tiny(env)


def test_batched_evaluation_equals_one_episode_at_a_time():
    """The learning benchmark's side-by-side evaluation gives the sequential distances."""
    from gcg_envs.evaluation import evaluate_distance, evaluate_distance_batched

    model = tiny(gym.make("GCGHallway-v0"), num_samples=32, seed=1)  # drives 8-15 m
    envs = [gym.make("GCGHallway-v0", max_episode_steps=400) for _ in range(3)]
    batched = evaluate_distance_batched(
        envs, lambda obs: model.predict(obs, deterministic=True)[0], seed=7
    )
    single = evaluate_distance(
        envs[0], lambda obs: model.predict(obs, deterministic=True)[0], episodes=3, seed=7
    )
    assert batched == single
    assert len(set(batched)) > 1  # the episodes differ: the test compares something


def test_three_members_with_dropout_learn_and_save_load(tmp_path):
    env = speed_env()
    model = tiny(
        env,
        horizon=4,
        ensemble_size=3,
        dropout=0.1,
        mc_samples=4,
        risk_lambda=1.0,
        speed_cost={"collision_weight": 5.0},
    )
    before = [p.detach().clone() for p in model.policy.model.parameters()]
    model.learn(120)
    assert model._n_updates > 0 and np.isfinite(model.logger.name_to_value["train/loss"])
    after = list(model.policy.model.parameters())
    for member in range(3):  # every member trains
        params = list(model.policy.model.members[member].parameters())
        olds = before[member * len(params) : (member + 1) * len(params)]
        assert any(not th.equal(p, o) for p, o in zip(params, olds, strict=True))
    assert len(after) == len(before)
    assert model.replay_buffer.member_counts.shape == (2000, 1, 3)  # a resample per member
    obs, _ = env.reset(seed=4)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, model.predict(obs, deterministic=True)[0])
    model.save(tmp_path / "ens")
    loaded = GCG.load(tmp_path / "ens", device="cpu")
    assert len(loaded.policy.model) == 3 and loaded.policy.mc_samples == 4
    assert loaded.policy.objective == model.policy.objective
    saved, restored = model.policy.state_dict(), loaded.policy.state_dict()
    assert saved.keys() == restored.keys()
    assert all(th.equal(saved[key], restored[key]) for key in saved)
    np.testing.assert_array_equal(action, loaded.predict(obs, deterministic=True)[0])
    np.testing.assert_allclose(
        model.collision_estimates(obs, sequences())["risk"],
        loaded.collision_estimates(obs, sequences())["risk"],
    )


def test_ensemble_learns_on_the_discrete_env():
    env = gym.make("GCGHallwayDiscrete-v0")
    model = tiny(env, horizon=4, ensemble_size=2, risk_const=0.5).learn(80)
    obs, _ = env.reset(seed=0)
    found = model.collision_estimates(obs, np.zeros((3, 4), dtype=np.int64))
    assert found["risk"].shape == (3, 4) and np.all(found["risk"] > found["mean"])


def test_collision_estimates_checks_its_inputs():
    env = speed_env()
    model = tiny(env, horizon=4)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6, 4, 1\)"):
        model.collision_estimates(obs, sequences(dim=1))
    with pytest.raises(ValueError, match="not allowed"):
        model.collision_estimates(obs, 2 * sequences())  # outside [-1, 1]
    with pytest.raises(ValueError, match="not allowed: must be a non-empty array"):
        model.collision_estimates(obs, sequences(n=0))
    with pytest.raises(ValueError, match="takes one observation"):
        model.collision_estimates(np.stack([obs, obs]), sequences())
    discrete = tiny(gym.make("GCGHallwayDiscrete-v0"), horizon=4)
    with pytest.raises(ValueError, match=re.escape("integers in [0, 2] of shape (n, 4[, 1])")):
        discrete.collision_estimates(obs, np.full((2, 4), 3))
    found = model.collision_estimates(obs, sequences())
    np.testing.assert_allclose(found["std"], 0.0)
    assert np.all((found["mean"] > 0) & (found["mean"] < 1))
