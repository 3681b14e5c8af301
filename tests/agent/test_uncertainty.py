"""Uncertainty-aware GCG: ensembles, MC dropout, risk-averse estimates, the speed cost."""

from __future__ import annotations

import itertools
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import gcg_envs  # noqa: F401
from gcg_agent import GCG
from gcg_agent.buffers import SequenceReplayBuffer
from gcg_agent.policies import GCGModel
from gcg_agent.uncertainty import GCGEnsemble, SpeedCost, bootstrap_counts, risk_estimates

SPEED_ENV = {"action": {"type": "continuous", "speed_range": [0.5, 4.0]}}
TINY = {
    "horizon": 4,
    "num_samples": 16,
    "learning_starts": 40,
    "gradient_steps": 1,
    "batch_size": 8,
    "buffer_size": 2000,
    "seed": 0,
    "device": "cpu",
}


def speed_env() -> gym.Env:
    return gym.make("GCGHallway-v0", config=SPEED_ENV)


def sequences(n: int = 6, horizon: int = 4, dim: int = 2, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, horizon, dim)).astype(np.float32)


def test_default_model_is_the_single_gcg_model():
    model = GCG("CnnPolicy", speed_env(), **TINY)
    assert type(model.policy.model) is GCGModel and not model.policy.uses_estimates
    assert model.replay_buffer.member_counts.size == 0


def test_spread_is_zero_for_identical_members_without_dropout():
    env = speed_env()
    model = GCG("CnnPolicy", env, ensemble_size=3, **TINY)
    members = model.policy.model.members
    for member in members[1:]:
        member.load_state_dict(members[0].state_dict())
    obs, _ = env.reset(seed=1)
    found = model.collision_estimates(obs, sequences())
    assert found["mean"].shape == found["std"].shape == found["risk"].shape == (6, 4)
    np.testing.assert_allclose(found["std"], 0.0, atol=1e-6)
    np.testing.assert_allclose(found["risk"], found["mean"], atol=1e-6)
    # ... and the mean is the single member's collision probability.
    single = GCG("CnnPolicy", env, **TINY)
    single.policy.model.load_state_dict(members[0].state_dict())
    alone = single.collision_estimates(obs, sequences())
    np.testing.assert_allclose(found["mean"], alone["mean"], atol=1e-6)


def test_members_differ_and_dropout_passes_add_spread():
    env = speed_env()
    obs, _ = env.reset(seed=1)
    plain = GCG("CnnPolicy", env, ensemble_size=3, **TINY).collision_estimates(obs, sequences())
    assert plain["std"].min() > 0  # independently initialised members disagree
    one = GCG("CnnPolicy", env, dropout=0.5, mc_samples=8, **TINY)
    assert isinstance(one.policy.model, GCGEnsemble) and len(one.policy.model) == 1
    assert one.collision_estimates(obs, sequences())["std"].min() > 0


def test_risk_grows_monotonically_with_lambda_std():
    env = speed_env()
    obs, _ = env.reset(seed=2)
    model = GCG("CnnPolicy", env, ensemble_size=3, dropout=0.2, mc_samples=4, **TINY)
    risks = []
    for lam in (0.0, 0.5, 1.0, 2.0, 4.0):
        model.policy.risk_lambda = lam
        risks.append(model.collision_estimates(obs, sequences())["risk"])
    assert all(np.all(b > a) for a, b in itertools.pairwise(risks))
    model.policy.risk_lambda = 0.0
    base = model.collision_estimates(obs, sequences())
    np.testing.assert_allclose(base["risk"], base["mean"], atol=1e-7)


def test_risk_estimates_by_hand():
    logits = th.tensor([[0.0, 1.0], [2.0, 1.0]])  # 2 samples of 2 steps
    found = risk_estimates(logits, risk_lambda=2.0, risk_const=0.5)
    np.testing.assert_allclose(found["mean"], [1 / (1 + math.exp(-1)), 1 / (1 + math.exp(-1))])
    np.testing.assert_allclose(found["std"], [1.0, 0.0])
    np.testing.assert_allclose(
        found["risk"], [1 / (1 + math.exp(-3.5)), 1 / (1 + math.exp(-1.5))], rtol=1e-6
    )


def test_bootstrap_counts_are_poisson_one():
    counts = bootstrap_counts(np.random.default_rng(0), (200_000,), 5)
    assert counts.shape == (200_000, 5) and counts.dtype == np.uint8
    assert abs(counts.mean() - 1.0) < 0.01 and abs(counts.var() - 1.0) < 0.02
    assert abs((counts == 0).mean() - math.exp(-1)) < 0.005  # left out of a member's resample
    members = counts.T.astype(float)  # members' resamples are independent
    assert np.abs(np.corrcoef(members)[np.triu_indices(5, 1)]).max() < 0.01


def test_buffer_returns_the_counts_of_each_window_start():
    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    actions = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    np.random.seed(0)
    buffer = SequenceReplayBuffer(100, space, actions, "cpu", horizon=2, ensemble_size=4)
    for step in range(30):
        obs = np.full((1, 3), step, np.float32)
        buffer.add(obs, obs, np.zeros((1, 1)), np.zeros(1), np.zeros(1), [{"collision": False}])
    assert buffer.member_counts.shape == (100, 1, 4)
    stored = buffer.member_counts[:30, 0]
    assert 0.5 < stored.mean() < 1.5 and (stored == 0).any() and (stored > 1).any()
    t = np.array([0, 5, 17])
    samples = buffer._get_samples(t, np.zeros(3, dtype=int))
    np.testing.assert_array_equal(samples.member_weights.numpy(), stored[t])


def encoded_ensemble(
    n: int, seed: int, **kwargs: Any
) -> tuple[GCGEnsemble, th.Tensor, th.Tensor, th.Tensor]:
    """An untrained ensemble in eval mode, the encoding (B, 1, U) of one observation and n
    candidate sequences."""
    env = speed_env()
    policy = GCG("CnnPolicy", env, **kwargs, **TINY).policy
    policy.set_training_mode(False)
    obs, _ = env.reset(seed=seed)
    with th.no_grad():
        h0, c0 = policy.encode(policy.obs_to_tensor(obs)[0])
    return policy.model, h0, c0, th.as_tensor(sequences(n))


def assert_each_member_alone(
    logits: th.Tensor, ensemble: GCGEnsemble, h0: th.Tensor, c0: th.Tensor, actions: th.Tensor
) -> None:
    """Pass 0 of ``logits`` (B, M, n, H) equals each member's own training unroll."""
    n = len(actions)
    for i, member in enumerate(ensemble.members):
        alone, _ = member.unroll(h0[i].expand(n, -1), c0[i].expand(n, -1), actions)
        th.testing.assert_close(logits[i, 0], alone, atol=1e-5, rtol=1e-5)


def test_batched_members_equal_each_member_alone():
    """The stacked planning forward gives each member's own training unroll."""
    ensemble, h0, c0, actions = encoded_ensemble(7, 3, ensemble_size=3, dropout=0.3, mc_samples=5)
    with th.no_grad():
        ones = th.ones(3, ensemble.members[0].y_head[-1].in_features, 1)
        batched = ensemble.rollout_logits(h0, c0, actions, ones, chunk=3)
        assert_each_member_alone(batched, ensemble, h0, c0, actions)
        # A dropout pass = the member with those hidden units of the head's last layer zeroed.
        scales = ensemble.dropout_scales(5, th.Generator().manual_seed(0), th.device("cpu"))
        values = scales.unique()
        assert (
            len(values) == 2 and values[0] == 0 and math.isclose(values[1], 1 / 0.7, rel_tol=1e-6)
        )
        passes = ensemble.rollout_logits(h0, c0, actions, scales)
        member, pass_index = ensemble.members[1], 2
        initial = (h0[1].expand(7, -1)[None], c0[1].expand(7, -1)[None])
        out, _ = member.rnn(member.action_net(actions), initial)
        hidden = member.y_head[:2](out)
        last = member.y_head[-1]
        expected = hidden @ (last.weight[0] * scales[1, :, pass_index]) + last.bias
        th.testing.assert_close(passes[1, pass_index], expected, atol=1e-5, rtol=1e-5)


def test_members_without_dropout_plan_with_their_own_rollouts():
    """Without dropout the ensemble scores with each member's ``rollout`` (one pass)."""
    ensemble, h0, c0, actions = encoded_ensemble(6, 4, ensemble_size=2)
    with th.no_grad():
        scales = ensemble.dropout_scales(3, th.Generator().manual_seed(0), th.device("cpu"))
        logits = ensemble.rollout_logits(h0, c0, actions, scales)
        assert logits.shape == (2, 1, 6, actions.shape[1])
        assert_each_member_alone(logits, ensemble, h0, c0, actions)
        assert not th.allclose(logits[0], logits[1])


def test_tiny_learn_with_three_members_and_save_load(tmp_path):
    env = speed_env()
    model = GCG(
        "CnnPolicy",
        env,
        ensemble_size=3,
        dropout=0.1,
        mc_samples=4,
        risk_lambda=1.0,
        speed_cost={"collision_weight": 5.0},
        **TINY,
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
    assert model.policy.cost == SpeedCost((0.5, 4.0), collision_weight=5.0)  # range from env
    obs, _ = env.reset(seed=4)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, model.predict(obs, deterministic=True)[0])
    model.save(tmp_path / "ens")
    loaded = GCG.load(tmp_path / "ens", device="cpu")
    assert len(loaded.policy.model) == 3 and loaded.policy.mc_samples == 4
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
    model = GCG("CnnPolicy", env, ensemble_size=2, risk_const=0.5, **TINY).learn(80)
    obs, _ = env.reset(seed=0)
    found = model.collision_estimates(obs, np.zeros((3, 4), dtype=np.int64))
    assert found["risk"].shape == (3, 4) and np.all(found["risk"] > found["mean"])


def test_speed_cost_by_hand():
    cost = SpeedCost((0.5, 4.0), target_speed=3.0, task_weight=2.0, collision_weight=10.0)
    speed = th.tensor([[-1.0, 1.0]])  # 0.5 m/s then 4 m/s
    risk = th.tensor([[0.1, 0.5]])
    expected = 2 * (2.5**2 + 1.0**2) + 10 * (0.1 * 0.25 + 0.5 * 16)
    th.testing.assert_close(cost(speed, risk), th.tensor([expected]))


def test_speed_cost_slows_down_where_the_risk_is_high():
    """With the speed cost the planner picks the fast plan when risk is low, slow when high."""
    env = speed_env()
    model = GCG("CnnPolicy", env, speed_cost={}, **TINY)
    policy = model.policy
    fast = th.tensor([[[0.0, 1.0]] * 4])
    slow = th.tensor([[[0.0, -1.0]] * 4])
    candidates = th.cat([fast, slow])[None]  # (1, 2, H, 2)
    for risk, expected in ((0.01, 0), (0.9, 1)):
        policy.estimates = lambda *_, r=risk: {"risk": th.full((1, 2, 4), r)}
        assert policy.score_sequences((None, None), candidates).argmax().item() == expected


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"ensemble_size": 0}, "ensemble_size = 0 is not allowed"),
        ({"dropout": 1.0}, "dropout = 1.0 is not allowed"),
        ({"mc_samples": 4}, "mc_samples = 4 needs dropout > 0"),
        ({"risk_lambda": -1.0, "ensemble_size": 2}, "risk_lambda = -1.0"),
        ({"risk_lambda": 1.0}, "set ensemble_size > 1 or dropout > 0"),
        ({"risk_const": float("nan")}, "risk_const = nan"),
        ({"ensemble_size": 3, "preset": "double_q", "horizon": 1}, "collision objective"),
        ({"speed_cost": {"speed": 3}}, "speed_cost keys ['speed'] are not known"),
        ({"speed_cost": {"speed_range": [4, 1]}}, "speed_cost['speed_range'] = [4, 1]"),
        ({"speed_cost": {"target_speed": 9.0}}, "speed_cost['target_speed'] = 9.0"),
        ({"speed_cost": {"collision_weight": -1}}, "speed_cost['collision_weight'] = -1.0"),
    ],
)
def test_bad_uncertainty_arguments_are_clear_errors(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment.replace("(", r"\(").replace("[", r"\[")):
        GCG("CnnPolicy", speed_env(), **{**TINY, **kwargs})


def test_speed_cost_needs_a_speed_action_or_range():
    with pytest.raises(ValueError, match="Box action space whose second entry is the speed"):
        GCG("CnnPolicy", gym.make("GCGHallwayDiscrete-v0"), speed_cost={"speed_range": [1, 2]})
    with pytest.raises(ValueError, match="has no 'speed_range'"):
        GCG("CnnPolicy", gym.make("GCGHallway-v0"), speed_cost={}, **TINY)


def test_collision_estimates_checks_its_inputs():
    env = speed_env()
    model = GCG("CnnPolicy", env, **TINY)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6, 4, 1\)"):
        model.collision_estimates(obs, sequences(dim=1))
    with pytest.raises(ValueError, match="not allowed"):
        model.collision_estimates(obs, 2 * sequences())  # outside [-1, 1]
    with pytest.raises(ValueError, match="takes one observation"):
        model.collision_estimates(np.stack([obs, obs]), sequences())
    found = model.collision_estimates(obs, sequences())
    np.testing.assert_allclose(found["std"], 0.0)
