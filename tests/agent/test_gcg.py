"""GCG as an SB3 algorithm: presets learn, save/load, predict, callbacks, resume, errors."""

from __future__ import annotations

import re
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.vec_env import VecTransposeImage

import gcg_envs  # noqa: F401
from gcg_agent import GCG, PRESETS, GCGPolicy, MlpPolicy
from gcg_agent.policies import GCGModel

TINY = {
    "num_samples": 16,
    "target_num_samples": 8,
    "learning_starts": 40,
    "gradient_steps": 1,
    "batch_size": 8,
    "buffer_size": 5000,
    "seed": 0,
    "device": "cpu",
}


def tiny(env, preset: str = "collision", **kwargs) -> GCG:
    return GCG("CnnPolicy", env, preset=preset, **{**TINY, **kwargs})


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
    for preset, horizon, target in (
        ("collision", 16, False),
        ("double_q", 1, True),
        ("nstep_double_q", 5, True),
        ("hybrid", 16, True),
    ):
        model = tiny(env, preset)
        assert model.horizon == horizon == model.policy.horizon
        assert (model.policy.model_target is not None) == target
    model = tiny(env, "collision", horizon=8, num_samples=32)
    assert model.policy.horizon == 8 and model.policy.planner.num_samples == 32
    net = model.policy.model
    convs = [m for m in net.features_extractor.cnn if isinstance(m, th.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [
        (32, 8, 4),
        (64, 4, 2),
        (64, 3, 1),
    ]
    assert net.features_extractor.features_dim == 256  # FC 256 ...
    assert net.obs_net[0].out_features == 128  # ... then FC 128
    assert net.rnn.hidden_size == 64 and isinstance(net.rnn, th.nn.LSTM)
    assert model.learning_rate == 1e-4 and model.batch_size == 8


def test_model_output_shapes():
    env = gym.make("GCGHallway-v0")
    policy = tiny(env).policy
    obs = th.zeros((3, 4, 36, 64), dtype=th.uint8)
    y_hat, b_hat = policy.evaluate(obs, th.zeros((3, 16, 1)))
    assert y_hat.shape == b_hat.shape == (3, 16)
    assert isinstance(policy.model, GCGModel)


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


def test_cem_state_is_passed_like_a_recurrent_state():
    venv = make_vec_env("GCGHallway-v0", n_envs=2, seed=0)
    model = tiny(venv, planner="cem", planner_kwargs={"iterations": 2, "elites": 4})
    obs = venv.reset()
    actions, state = model.predict(obs, deterministic=True)
    assert state[0].shape == (2, 16, 1)
    again, _ = model.predict(
        obs, state=state, episode_start=np.array([True, True]), deterministic=True
    )
    np.testing.assert_array_equal(actions, again)  # a reset state plans from scratch
    evaluate_policy(model, venv, n_eval_episodes=2)


def test_channel_first_observations_work():
    venv = VecTransposeImage(make_vec_env("GCGHallway-v0", n_envs=1, seed=0))
    assert venv.observation_space.shape == (4, 36, 64)
    model = tiny(venv).learn(60)
    actions, _ = model.predict(venv.reset(), deterministic=True)
    assert actions.shape == (1, 1)


def test_mlp_policy_on_depth_observations():
    env = gym.make("GCGHallway-v0", config={"observation": {"type": "depth"}})
    model = GCG("MlpPolicy", env, **TINY).learn(60)
    assert isinstance(model.policy, MlpPolicy)
    assert model.policy.model.obs_net[0].in_features == 4 * 64
    model = GCG("MlpPolicy", env, policy_kwargs={"net_arch": [32], "rnn_units": 16}, **TINY)
    assert model.policy.model.rnn.hidden_size == 16


def test_highway_env_with_its_collision_key():
    import highway_env  # noqa: F401

    env = gym.make("highway-fast-v0")
    model = GCG("MlpPolicy", env, collision_key="crashed", **{**TINY, "learning_starts": 20})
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
    assert "train/collision_loss" in (tmp_path / "log" / "progress.csv").read_text()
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
    continuous = tiny(gym.make("GCGHallway-v0"))
    assert continuous.exploration_schedule(0) == 0.25
    assert continuous.exploration_schedule(25_000) == 0.05
    assert continuous.exploration_schedule(60_000) == 0.005
    floats = tiny(gym.make("GCGHallway-v0"), exploration_schedule=[(0.0, 0.2), (1e4, 0.1)])
    assert floats.exploration_schedule.points == [(0, 0.2), (10_000, 0.1)]  # whole-number floats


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
        ({"num_samples": -1}, "num_samples = -1"),
        ({"objective": "value"}, "only trained with bootstrap=True"),
        ({"planner": "mppi"}, "planner = 'mppi'"),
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
        ({"horizon": True}, "horizon = True is not allowed"),
        ({"horizon": 2.5}, "horizon = 2.5 is not allowed: must be an integer >= 1"),
        ({"num_samples": True}, "num_samples = True is not allowed: must be an integer >= 1"),
        ({"batch_size": False}, "batch_size = False is not allowed"),
        ({"ensemble_size": True}, "ensemble_size = True is not allowed"),
        ({"augment_shift": True}, "augment_shift = True is not allowed"),
        ({"dropout": False}, "dropout = False is not allowed: must be a number in [0, 1)"),
        ({"risk_lambda": True}, "risk_lambda = True is not allowed: must be a finite number >= 0"),
        ({"augment_shift": -2}, "augment_shift = -2 is not allowed: must be an integer >= 0"),
        ({"augment_shift": 1.5}, "augment_shift = 1.5 is not allowed"),
        ({"augment_mirror": [1]}, "augment_mirror = [1] is not allowed for Box(-1.0, 1.0, (1,)"),
        ({"augment_mirror": 0}, "augment_mirror = 0 is not allowed: must be a non-empty list"),
        ({"replan_interval": 0}, "replan_interval = 0 is not allowed: must be an integer in"),
        ({"replan_interval": 17}, "[1, horizon = 16]"),
        ({"replan_interval": True}, "replan_interval = True is not allowed"),
        ({"replan_interval": 2.0}, "replan_interval = 2.0 is not allowed"),
        ({"random_hold": 0}, "random_hold = 0 is not allowed: must be an integer >= 1"),
        ({"random_hold": 2.0}, "random_hold = 2.0 is not allowed"),
        ({"random_hold": True}, "random_hold = True is not allowed"),
        ({"random_steps": -1}, "random_steps = -1 is not allowed: must be an integer >= 0"),
        ({"random_steps": 2.5}, "random_steps = 2.5 is not allowed: must be an integer >= 0"),
        ({"random_steps": True}, "random_steps = True is not allowed: must be an integer >= 0"),
        (
            {"explore_with_average": True},
            "explore_with_average = True is not allowed with average_tau = 0.0: must be a bool, "
            "and True needs average_tau > 0",
        ),
        ({"explore_with_average": 1, "average_tau": 0.01}, "explore_with_average = 1 is not"),
        (
            {"policy_kwargs": {"planning_dtype": "float16"}},
            "planning_dtype = 'float16' is not known: must be one of ['float32', 'bfloat16']",
        ),
        (
            {"ensemble_size": 2, "policy_kwargs": {"planning_dtype": "bfloat16"}},
            "ensemble_size = 2 and dropout = 0.0 make an ensemble",
        ),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        GCG("CnnPolicy", gym.make("GCGHallway-v0"), **{**TINY, **kwargs})


def test_an_epsilon_above_one_is_a_clear_error():
    with pytest.raises(ValueError, match=re.escape("value 1.5 at env step 0 is not allowed: each")):
        GCG("CnnPolicy", "GCGHallwayDiscrete-v0", exploration_schedule=[(0, 1.5)], **TINY)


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
        GCG("CnnPolicy", env, **TINY)


def test_policy_class_is_exposed():
    assert GCG.policy_aliases["CnnPolicy"] is GCGPolicy


def net_and_actions(env_id: str) -> tuple[GCGModel, th.Tensor]:
    """A tiny model of ``env_id`` and 300 random action sequences of 16 steps in its format."""
    net = tiny(gym.make(env_id)).policy.model
    th.manual_seed(0)
    if env_id.endswith("Discrete-v0"):
        return net, th.randint(0, 3, (300, 16, 1)).float()
    return net, th.rand(300, 16, 1) * 2 - 1


@pytest.mark.parametrize("fused_rows", [0, 512], ids=["chunked-cells", "fused-lstm"])
@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_planning_rollout_equals_the_training_unroll(env_id, fused_rows):
    """Both inference paths (the chunked cell loop, and nn.LSTM's kernel for up to
    ``fused_rows`` sequences) give the same outputs as nn.LSTM's unroll."""
    net, actions = net_and_actions(env_id)
    h0, c0 = th.randn(1, 64), th.randn(1, 64)
    with th.no_grad():
        y_ref, b_ref = net.unroll(h0.expand(300, 64), c0.expand(300, 64), actions)
    for chunk in (1024, 128, 7):
        y, b = net.rollout(h0, c0, actions, chunk=chunk, fused_rows=fused_rows)
        th.testing.assert_close(y, y_ref, atol=1e-5, rtol=1e-5)
        th.testing.assert_close(b, b_ref, atol=1e-5, rtol=1e-5)
    hs, cs = th.randn(300, 64), th.randn(300, 64)
    with th.no_grad():
        y_ref, _ = net.unroll(hs, cs, actions)
    y, b = net.rollout(hs, cs, actions, values=False, chunk=64, fused_rows=fused_rows)
    th.testing.assert_close(y, y_ref, atol=1e-5, rtol=1e-5)
    assert b is None


@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_time_major_rollout_equals_the_training_unroll(env_id):
    """The bfloat16 planner's path, run in float32, gives nn.LSTM's batch-first outputs."""
    net, actions = net_and_actions(env_id)
    for h0, c0 in ((th.randn(1, 64), th.randn(1, 64)), (th.randn(300, 64), th.randn(300, 64))):
        with th.no_grad():
            y_ref, b_ref = net.unroll(h0.expand(300, 64), c0.expand(300, 64), actions)
        y, b = net.rollout_time_major(h0, c0, actions)
        th.testing.assert_close(y, y_ref, atol=1e-5, rtol=1e-5)
        th.testing.assert_close(b, b_ref, atol=1e-5, rtol=1e-5)
        assert net.rollout_time_major(h0, c0, actions, values=False)[1] is None


@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_bfloat16_planning_scores_close_to_float32_and_is_saved(env_id, tmp_path):
    """``planning_dtype="bfloat16"`` really scores in bfloat16 (not bit-equal to float32, but
    within its rounding), returns float32 scores, stays deterministic and survives save/load;
    the setter switches a loaded model and checks its value."""
    env = gym.make(env_id)
    model = tiny(env, num_samples=600, policy_kwargs={"planning_dtype": "bfloat16"}).learn(60)
    policy = model.policy
    obs, _ = env.reset(seed=1)
    obs_tensor = policy.obs_to_tensor(obs)[0]
    state = policy.encode(obs_tensor)
    candidates = policy.planner.uniform((1, 600), policy.generator(True), policy.device)
    y_bf16 = policy.rollout_candidates(state, candidates, policy.model, values=True)
    policy.planning_dtype = "float32"
    y_fp32 = policy.rollout_candidates(state, candidates, policy.model, values=True)
    policy.planning_dtype = "bfloat16"
    for low, full in zip(y_bf16, y_fp32, strict=True):
        assert low.dtype == th.float32 and low.shape == full.shape == (600, 16)
        assert not th.equal(low, full)
        th.testing.assert_close(low, full, atol=5e-3, rtol=0.0)
    first, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], first)
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env, device="cpu")
    assert loaded.policy.planning_dtype == "bfloat16"
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], first)
    loaded.policy.planning_dtype = "float32"
    with pytest.raises(ValueError, match=re.escape("planning_dtype = 'half' is not known")):
        loaded.policy.planning_dtype = "half"
    assert loaded.policy.planning_dtype == "float32"


@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
@pytest.mark.parametrize("planner", ["random_shooting", "cem"])
def test_deterministic_plan_is_per_observation(env_id, planner):
    """Batched deterministic predictions equal one-by-one ones, whatever the row."""
    venv = make_vec_env(env_id, n_envs=3, seed=0)
    kwargs = {"iterations": 2, "elites": 4} if planner == "cem" else {}
    model = tiny(venv, num_samples=32, planner=planner, planner_kwargs=kwargs)
    model.learn(60)  # trained weights: the rows' plans differ
    obs = venv.reset()
    batched, _ = model.predict(obs, deterministic=True)
    single = np.stack([model.predict(o[None], deterministic=True)[0][0] for o in obs])
    np.testing.assert_array_equal(batched, single)
    repeated, _ = model.predict(np.stack([obs[1]] * 3), deterministic=True)
    np.testing.assert_array_equal(repeated, np.stack([single[1]] * 3))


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


@pytest.mark.parametrize("optimizer_class", [th.optim.Adam, th.optim.AdamW])
@pytest.mark.parametrize(
    "optimizer_kwargs, fused", [({}, True), ({"foreach": True}, None), ({"fused": False}, False)]
)
def test_adam_is_fused_unless_the_user_chooses(optimizer_class, optimizer_kwargs, fused):
    policy_kwargs = {"optimizer_class": optimizer_class, "optimizer_kwargs": optimizer_kwargs}
    model = tiny(gym.make("GCGHallway-v0"), policy_kwargs=policy_kwargs).learn(50)
    assert type(model.policy.optimizer) is optimizer_class
    assert model.policy.optimizer.defaults["fused"] is fused and model._n_updates > 0


def test_training_mode_switches_the_online_model_and_keeps_target_and_average_in_eval():
    policy = tiny(gym.make("GCGHallway-v0"), "hybrid", average_tau=0.01).policy
    policy.train(True)  # nn.Module.train: every submodule, the frozen copies too
    for mode in (True, False, True):
        policy.set_training_mode(mode)
        assert policy.training is mode
        assert all(m.training is mode for m in policy.model.modules())
        for frozen in (policy.model_target, policy.model_average):
            assert not any(m.training for m in frozen.modules())


class _CountingCNN(NatureCNN):
    """A features extractor whose ``train`` override must still run."""

    calls: ClassVar[list[bool]] = []

    def train(self, mode: bool = True) -> _CountingCNN:
        _CountingCNN.calls.append(mode)
        return super().train(mode)


def test_training_mode_calls_train_overrides_of_custom_modules():
    _CountingCNN.calls.clear()
    policy_kwargs = {"features_extractor_class": _CountingCNN}
    policy = tiny(gym.make("GCGHallway-v0"), policy_kwargs=policy_kwargs).policy
    _CountingCNN.calls.clear()
    policy.set_training_mode(True)
    policy.set_training_mode(False)
    assert _CountingCNN.calls == [True, False]
    assert not any(m.training for m in policy.model.modules())


def test_listed_parameters_stay_the_model_tensors_after_load(tmp_path):
    env = gym.make("GCGHallway-v0")
    tiny(env, average_tau=0.25, learning_starts=20).learn(40).save(tmp_path / "m")
    model = GCG.load(tmp_path / "m", env=env)
    policy = model.policy
    assert [id(p) for p in policy.online_parameters] == [id(p) for p in policy.model.parameters()]
    average = [id(p) for p in policy.model_average.parameters()]
    assert [id(p) for p in policy.average_parameters] == average
    assert policy.device == th.device("cpu")
    before = [p.detach().clone() for p in policy.model_average.parameters()]
    model.learn(20, reset_num_timesteps=False)  # the average moves towards the trained weights
    after = list(policy.model_average.parameters())
    assert any(not th.equal(b, a) for b, a in zip(before, after, strict=True))


def test_averaged_weights_follow_the_running_mean_and_plan_deterministic_predictions(tmp_path):
    env = gym.make("GCGHallway-v0")
    model = tiny(env, average_tau=0.25, learning_starts=20)
    policy = model.policy
    assert tiny(env).policy.model_average is None  # off by default, as the paper
    online_history = []
    real_step = policy.optimizer.step

    def recording_step(*args, **kwargs):
        out = real_step(*args, **kwargs)
        online_history.append([p.detach().clone() for p in policy.model.parameters()])
        return out

    policy.optimizer.step = recording_step
    model.learn(40)
    policy.optimizer.step = real_step
    assert len(online_history) == model._n_updates > 4
    # max(tau, 1/n): the plain mean of the first 1 / tau = 4 steps, then tau = 0.25 of the way
    expected = [th.stack([h[i] for h in online_history[:4]]).mean(0) for i in range(2)]
    for weights in online_history[4:]:
        expected = [0.75 * e + 0.25 * weights[i] for i, e in enumerate(expected)]
    for got, want in zip(list(policy.model_average.parameters())[:2], expected, strict=True):
        th.testing.assert_close(got, want)
    obs, _ = env.reset(seed=3)
    obs_tensor, _ = policy.obs_to_tensor(obs)
    scored_with = []
    real_score = policy.score_sequences

    def recording_score(state, candidates, model=None, scales=None):
        scored_with.append(model)
        return real_score(state, candidates, model, scales)

    policy.score_sequences = recording_score
    model.predict(obs, deterministic=True)
    model.predict(obs, deterministic=False)
    policy.score_sequences = real_score
    assert scored_with == [policy.model_average, policy.model]  # exploration: online weights
    # saving keeps the average; the two networks score differently, and once the average holds
    # the online weights it scores as the online model
    averaged, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "averaged")
    loaded = GCG.load(tmp_path / "averaged", env=env, device="cpu")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], averaged)
    scores = {}
    for name, network in (("average", policy.model_average), ("online", policy.model)):
        with th.no_grad():
            state = policy.encode(obs_tensor, network)
            candidates = policy.planner.uniform((1, 64), policy.generator(True), policy.device)
            scores[name] = policy.score_sequences(state, candidates, network)
    assert not th.allclose(scores["average"], scores["online"])
    policy.model_average.load_state_dict(policy.model.state_dict())
    with th.no_grad():
        state = policy.encode(obs_tensor)
        th.testing.assert_close(policy.score_sequences(state, candidates), scores["online"])


def test_augment_shift_trains_on_shifted_windows_and_needs_images():
    env = gym.make("GCGHallway-v0")
    model = tiny(env, augment_shift=2, learning_starts=30)
    sampled, trained = [], []
    real_sample, real_evaluate = model.replay_buffer.sample, model.policy.evaluate

    def recording_sample(*args, **kwargs):
        data = real_sample(*args, **kwargs)
        sampled.append(data.observations.clone())
        return data

    def recording_evaluate(obs, actions, model=None):
        trained.append(obs.clone())
        return real_evaluate(obs, actions, model)

    model.replay_buffer.sample, model.policy.evaluate = recording_sample, recording_evaluate
    model.learn(40)
    assert len(sampled) == len(trained) == model._n_updates > 0
    moved = 0
    for before, after in zip(sampled, trained, strict=True):  # (B, 4, 36, 64) channel-first
        for image, shifted in zip(before, after, strict=True):
            crops = [
                th.nn.functional.pad(image[None].float(), (2, 2, 2, 2), mode="replicate")[
                    0, :, 2 + dy : 2 + dy + 36, 2 + dx : 2 + dx + 64
                ]
                for dy in range(-2, 3)
                for dx in range(-2, 3)
            ]
            assert any(th.equal(shifted.float(), crop) for crop in crops)
            moved += not th.equal(shifted, image)
    assert moved > 0
    depth = gym.make("GCGHallway-v0", config={"observation": {"type": "depth"}})
    with pytest.raises(ValueError, match="augment_shift = 1 shifts images, but the observation"):
        GCG("MlpPolicy", depth, augment_shift=1, **TINY)


@pytest.mark.parametrize(
    ("env_id", "mirror"), [("GCGHallway-v0", [0]), ("GCGHallwayDiscrete-v0", [2, 1, 0])]
)
def test_augment_mirror_trains_on_mirrored_windows(env_id, mirror, tmp_path):
    """Each trained window is the sampled one, or its images flipped left-right together with
    its actions mirrored (negated steering; discrete 0 <-> 2); both occur."""
    env = gym.make(env_id)
    model = tiny(env, augment_mirror=mirror, learning_starts=30, batch_size=16)
    sampled, trained = [], []
    real_sample, real_evaluate = model.replay_buffer.sample, model.policy.evaluate

    def recording_sample(*args, **kwargs):
        data = real_sample(*args, **kwargs)
        sampled.append((data.observations.clone(), data.actions.clone()))
        return data

    def recording_evaluate(obs, actions, model=None):
        trained.append((obs.clone(), actions.clone()))
        return real_evaluate(obs, actions, model)

    model.replay_buffer.sample, model.policy.evaluate = recording_sample, recording_evaluate
    model.learn(40)
    assert len(sampled) == len(trained) == model._n_updates > 0
    kept = flipped = 0
    for (obs, actions), (obs_seen, actions_seen) in zip(sampled, trained, strict=True):
        mirrored = -actions if mirror == [0] else 2 - actions
        for i in range(len(obs)):  # (B, 4, 36, 64) channel-first: the width is dim 2 of each
            if th.equal(obs_seen[i], obs[i]) and th.equal(actions_seen[i], actions[i]):
                kept += 1
            else:
                assert th.equal(obs_seen[i], obs[i].flip(2))
                assert th.equal(actions_seen[i], mirrored[i])
                flipped += 1
    assert kept > 0 and flipped > 0
    model.save(tmp_path / "mirror")
    assert GCG.load(tmp_path / "mirror", device="cpu").augment_mirror == mirror


def test_augment_mirror_needs_images():
    depth = gym.make("GCGHallway-v0", config={"observation": {"type": "depth"}})
    with pytest.raises(ValueError, match=r"augment_mirror = \[0\] flips images, but the obs"):
        GCG("MlpPolicy", depth, augment_mirror=[0], **TINY)


def test_replan_interval_executes_each_plan_for_that_many_steps(tmp_path):
    """With replan_interval=3 and no exploration noise, data collection executes each plan's
    first three actions in order, and replans at once after an episode ends."""
    env = gym.make("GCGHallway-v0", max_episode_steps=25)
    model = tiny(env, replan_interval=3, exploration_schedule=[(0, 0.0)])
    plans: list[np.ndarray] = []
    real_plan = model.policy.plan

    def recording(obs, deterministic=True, warm_start=None, model=None):
        best, state = real_plan(obs, deterministic, warm_start, model)
        plans.append(best.numpy().copy())
        return best, state

    model.policy.plan = recording
    stored: list[tuple[np.ndarray, bool]] = []
    real_store = model._store_transition

    def storing(replay_buffer, buffer_action, new_obs, reward, dones, infos):
        stored.append((np.array(buffer_action[0]), bool(dones[0])))
        real_store(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    model._store_transition = storing
    model.learn(140)
    starts = TINY["learning_starts"]
    index, age, ended, fresh_after_end = -1, 3, stored[starts - 1][1], 0
    for action, done in stored[starts:]:
        if age >= 3 or ended:
            fresh_after_end += ended and age < 3
            index, age = index + 1, 0
        np.testing.assert_array_equal(action, plans[index][0, age])
        age, ended = age + 1, done
    assert len(plans) == index + 1 < 50  # 100 planned steps
    assert fresh_after_end > 0  # an episode ended mid-plan and the next step replanned
    del model._store_transition  # the recording wrapper is not part of the model
    model.save(tmp_path / "m")
    loaded = GCG.load(tmp_path / "m", env=env, device="cpu")
    assert loaded.replan_interval == 3 and loaded._plan is None  # plans are not saved


def test_replan_interval_one_plans_at_every_step():
    model = tiny(gym.make("GCGHallwayDiscrete-v0"))
    calls = []
    real_plan = model.policy.plan
    model.policy.plan = lambda *a, **k: calls.append(1) or real_plan(*a, **k)
    model.learn(60)
    assert model.replan_interval == 1 and len(calls) == 60 - TINY["learning_starts"]


@pytest.mark.parametrize("explore_with_average", [False, True])
def test_explore_with_average_chooses_the_weights_of_exploration_plans(
    explore_with_average, tmp_path
):
    """Exploration plans score with the online weights by default, with the averaged weights
    under explore_with_average (kept by save/load); the two differ once trained."""
    env = gym.make("GCGHallway-v0")
    model = tiny(env, average_tau=0.05, explore_with_average=explore_with_average)
    used = []
    real = model.policy.score_sequences
    model.policy.score_sequences = lambda state, c, m, *a: used.append(m) or real(state, c, m, *a)
    model.learn(60)
    policy = model.policy
    assert len(used) == 60 - TINY["learning_starts"]
    assert all(m is (policy.model_average if explore_with_average else policy.model) for m in used)
    online, average = (
        th.cat([p.flatten() for p in m.parameters()]) for m in (policy.model, policy.model_average)
    )
    assert not th.equal(online, average)
    del model.policy.score_sequences
    model.save(tmp_path / "m")
    assert GCG.load(tmp_path / "m", device="cpu").explore_with_average is explore_with_average


@pytest.mark.parametrize("random_steps", [55, 25])
def test_random_steps_sets_the_random_phase_apart_from_learning_starts(random_steps, tmp_path):
    """random_steps=55 with learning_starts=40: gradient steps from step 41 on while the actions
    stay uniformly random until step 55 (no plan before); random_steps=25: plans from step 26 on
    with untrained weights. Kept by save/load; None (default) is learning_starts."""
    model = tiny(gym.make("GCGHallwayDiscrete-v0"), random_steps=random_steps)
    plans, updates = [], []
    real_plan, real_train = model.policy.plan, model.train
    model.policy.plan = lambda *a, **k: plans.append(model.num_timesteps) or real_plan(*a, **k)
    model.train = lambda *a, **k: updates.append(model.num_timesteps) or real_train(*a, **k)
    model.learn(70)
    assert plans == list(range(random_steps, 70))
    assert updates == list(range(TINY["learning_starts"] + 1, 71))
    assert model._n_updates == 70 - TINY["learning_starts"]
    del model.policy.plan, model.train
    model.save(tmp_path / "m")
    assert GCG.load(tmp_path / "m", device="cpu").random_phase == random_steps
    assert tiny(gym.make("GCGHallwayDiscrete-v0")).random_phase == TINY["learning_starts"]


def random_phase_actions(n_envs: int, random_hold: int) -> tuple[np.ndarray, np.ndarray]:
    """The (steps, n_envs) steering and episode ends stored in 60 steps of the random phase."""
    env = make_vec_env("GCGHallway-v0", n_envs=n_envs, env_kwargs={"max_episode_steps": 7})
    model = tiny(env, learning_starts=10_000, random_hold=random_hold)
    stored: list[tuple[np.ndarray, np.ndarray]] = []
    real_store = model._store_transition

    def storing(replay_buffer, buffer_action, new_obs, reward, dones, infos):
        stored.append((np.array(buffer_action[:, 0]), np.array(dones)))
        real_store(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    model._store_transition = storing
    model.learn(60 * n_envs)
    return np.array([a for a, _ in stored]), np.array([d for _, d in stored])


def test_random_hold_holds_each_random_action_and_redraws_after_an_episode_ends():
    """random_hold=3 on two envs whose episodes end every 7 steps or sooner: each env's random
    action is held 3 steps, or fewer where its episode ended; the held actions are the draws of
    random_hold=1 in the same order (one draw per env that is due, in env order)."""
    actions, dones = random_phase_actions(2, 3)
    every_step, _ = random_phase_actions(2, 1)
    assert (np.diff(every_step, axis=0) != 0).all()  # the paper's: a new draw every step
    draws, ended_mid_hold = [], 0
    age, ended = np.full(2, 3), np.zeros(2, dtype=bool)
    for step in range(len(actions)):
        for i in range(2):
            if age[i] >= 3 or ended[i]:
                ended_mid_hold += ended[i] and age[i] < 3
                draws.append(actions[step, i])
                age[i] = 0
            else:
                assert actions[step, i] == actions[step - 1, i]
            age[i] += 1
        ended = dones[step]
    assert ended_mid_hold > 0  # the 7-step episodes ended some holds early
    np.testing.assert_array_equal(draws, every_step.reshape(-1)[: len(draws)])
    assert 40 <= len(draws) < 80  # 120 steps: one draw per 3, and one per episode end


def test_collision_fraction_trains_on_crash_windows(tmp_path):
    """replay_buffer_kwargs={"collision_fraction": 0.5}: while collisions are stored, and none
    within H steps of the write pointer (their windows are not complete yet), half of every batch
    are windows that contain one; the setting survives save/load."""
    env = gym.make("GCGHallway-v0")
    model = tiny(
        env, learning_starts=60, batch_size=8, replay_buffer_kwargs={"collision_fraction": 0.5}
    )
    batches = []
    real_sample = model.replay_buffer.sample

    def recording_sample(*args, **kwargs):
        data = real_sample(*args, **kwargs)
        buffer = model.replay_buffer
        crashes = buffer.collisions[: buffer.pos, 0]
        batches.append((crashes.any() and not crashes[-16:].any(), data.labels.clone()))
        return data

    model.replay_buffer.sample = recording_sample
    model.learn(150)
    with_crashes = [labels for stored, labels in batches if stored]
    assert with_crashes, "no collision in 150 random-ish steps: make the test's run longer"
    for labels in with_crashes:
        assert (labels[:4].sum(dim=1) > 0).all()
    model.save(tmp_path / "crash")
    loaded = GCG.load(tmp_path / "crash", env=env, device="cpu")
    assert loaded.replay_buffer.collision_fraction == 0.5
