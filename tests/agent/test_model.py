"""The computation graph (gcg_agent.model): the paper's layers, one interface for one model and
for an ensemble, the planning rollout against the training forward, MC dropout passes, and the
members' bootstrap resamples."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from gcg_agent import GCGModel, GCGNetwork, GCGPolicy, SequenceReplayBuffer
from gcg_agent.buffers import bootstrap_counts
from gcg_agent.model import State
from tests.agent.common import sequences, speed_env, tiny


def encoded(
    env_id: str, n: int, seed: int = 0, **kwargs
) -> tuple[GCGPolicy, State, th.Tensor, th.Tensor]:
    """An untrained policy in eval mode, the encoding (B, 1, U) of one observation, and n
    random action sequences of 16 steps in the model's format, also as states (B, n, U)."""
    env = gym.make(env_id)
    policy = tiny(env, **kwargs).policy
    policy.set_training_mode(False)
    obs, _ = env.reset(seed=seed)
    with th.no_grad():
        state = policy.encode(policy.obs_to_tensor(obs)[0])
    th.manual_seed(seed)
    if env_id.endswith("Discrete-v0"):
        actions = th.randint(0, 3, (n, 16, 1)).float()
    else:
        actions = th.rand(n, 16, 1) * 2 - 1
    return policy, state, actions, th.randn(2, len(policy.model), n, 64)


def expanded(state: State, n: int) -> State:
    return state[0].expand(-1, n, -1), state[1].expand(-1, n, -1)


def test_the_default_model_is_the_papers_graph():
    model = tiny(gym.make("GCGHallway-v0"), horizon=8, num_samples=32)
    assert model.policy.horizon == 8 and model.policy.planner.num_samples == 32
    assert type(model.policy.model) is GCGModel and len(model.policy.model) == 1
    net = model.policy.model.members[0]
    assert isinstance(net, GCGNetwork)
    convs = [m for m in net.features_extractor.cnn if isinstance(m, th.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [
        (32, 8, 4),
        (64, 4, 2),
        (64, 3, 1),
    ]
    assert net.features_extractor.features_dim == 256  # FC 256 ...
    assert net.obs_net[0].out_features == 128  # ... then FC 128
    assert net.rnn.hidden_size == 64 and isinstance(net.rnn, th.nn.LSTM)
    assert net.initial_state.out_features == 2 * 64  # (h0, c0) from the observation
    assert [m.out_features for m in net.action_net if isinstance(m, th.nn.Linear)] == [16, 16]
    for head in (net.y_head, net.b_head):
        assert [m.out_features for m in head if isinstance(m, th.nn.Linear)] == [32, 1]
    assert not any(isinstance(m, th.nn.Dropout) for m in net.modules())
    assert model.replay_buffer.member_counts.size == 0  # one model: no bootstrap resamples


def test_dropout_sits_before_the_last_layer_of_the_y_head_only():
    net = tiny(speed_env(), ensemble_size=2, dropout=0.3, mc_samples=2).policy.model.members[1]
    assert isinstance(net.y_head[-2], th.nn.Dropout) and net.y_head[-2].p == 0.3
    assert isinstance(net.y_head[-1], th.nn.Linear)
    assert not any(isinstance(m, th.nn.Dropout) for m in net.b_head)


@pytest.mark.parametrize("members", [1, 3])
def test_one_interface_whatever_the_number_of_members(members):
    """encode: (B, N, U); evaluate: y_hat, b_hat (B, N, H); rollout: logits (B M, n, H) and
    the first member's b-hat (n, H) or None."""
    env = gym.make("GCGHallway-v0")
    policy = tiny(env, ensemble_size=members).policy
    obs = th.zeros((3, 4, 36, 64), dtype=th.uint8)
    h0, c0 = policy.encode(obs)
    assert h0.shape == c0.shape == (members, 3, 64)
    assert h0.abs().max() <= 1  # tanh
    y_hat, b_hat = policy.evaluate(obs, th.zeros((3, 16, 1)))
    assert y_hat.shape == b_hat.shape == (members, 3, 16)
    one = (h0[:, :1], c0[:, :1])
    logits, b = policy.model.rollout(one, th.zeros((5, 16, 1)), None, values=True)
    assert logits.shape == (members, 5, 16) and b.shape == (5, 16)
    assert policy.model.rollout(one, th.zeros((5, 16, 1)), None, values=False)[1] is None
    assert len(policy.model.members) == members == len(policy.model)


@pytest.mark.parametrize("members", [1, 3])
@pytest.mark.parametrize("env_id", ["GCGHallway-v0", "GCGHallwayDiscrete-v0"])
def test_planning_rollout_equals_the_training_forward(env_id, members):
    """The planner's rollout (one observation's state shared by n sequences, or a state per
    sequence) gives the training forward's y-hat of every member and the first's b-hat."""
    policy, state, actions, states = encoded(env_id, 300, 1, ensemble_size=members)
    model = policy.model
    for start in (state, (states[0], states[1])):
        with th.no_grad():
            y_ref, b_ref = model(expanded(start, 300), actions)
        logits, b_hat = model.rollout(start, actions, None, values=True)
        th.testing.assert_close(logits, y_ref, atol=1e-5, rtol=1e-5)
        th.testing.assert_close(b_hat, b_ref[0], atol=1e-5, rtol=1e-5)
    if members > 1:  # the members are different networks
        assert not th.allclose(y_ref[0], y_ref[1])


def test_a_rows_planning_outputs_do_not_depend_on_the_block_size():
    """The rollout scores sequences in blocks; every block size gives the same numbers (bitwise
    on the CPUs seen so far; allowed here to differ by float rounding)."""
    policy, state, actions, _ = encoded("GCGHallway-v0", 300, 1, ensemble_size=2)
    whole = policy.model.rollout(state, actions, None, values=True, chunk=300)
    for chunk in (1, 7, 128):
        logits, b_hat = policy.model.rollout(state, actions, None, values=True, chunk=chunk)
        assert b_hat is not None and whole[1] is not None
        th.testing.assert_close(logits, whole[0], rtol=0, atol=1e-6)
        th.testing.assert_close(b_hat, whole[1], rtol=0, atol=1e-6)


def test_discrete_actions_enter_as_one_hot_vectors():
    policy, _, actions, _ = encoded("GCGHallwayDiscrete-v0", 5)
    net = policy.model.members[0]
    inputs = net.action_inputs(actions)
    assert inputs.shape == (5, 16, 3)
    assert th.equal(inputs.argmax(dim=-1), actions[..., 0].long()) and th.all(inputs.sum(-1) == 1)
    box = tiny(gym.make("GCGHallway-v0")).policy.model.members[0]
    steer = th.rand(5, 16, 1)
    assert box.action_inputs(steer) is steer  # Box actions as they are, in [-1, 1]


def test_a_dropout_pass_is_the_member_with_hidden_units_of_the_last_layer_dropped():
    """Scales are 0 or 1 / (1 - p) per hidden unit, one set per member and pass; pass j of
    member i (row i M + j) is that member's head with those units scaled; all-ones scales give
    each member alone."""
    policy, state, actions, _ = encoded(
        "GCGHallway-v0", 7, 3, ensemble_size=3, dropout=0.3, mc_samples=5
    )
    model = policy.model
    with th.no_grad():
        y_ref, _ = model(expanded(state, 7), actions)  # eval mode: no dropout
    ones = th.ones(3, model.members[0].y_head[-1].in_features, 1)
    logits, _ = model.rollout(state, actions, ones, values=False)
    th.testing.assert_close(logits, y_ref, atol=1e-5, rtol=1e-5)
    scales = model.dropout_scales(5, th.Generator().manual_seed(0), th.device("cpu"))
    assert scales.shape == (3, 32, 5)
    values = scales.unique()
    assert len(values) == 2 and values[0] == 0 and math.isclose(values[1], 1 / 0.7, rel_tol=1e-6)
    assert 0.15 < (scales == 0).float().mean() < 0.45  # about p of the units dropped
    passes, _ = model.rollout(state, actions, scales, values=False)
    assert passes.shape == (15, 7, 16)
    member, pass_index = model.members[1], 2
    with th.no_grad():
        out = member.core(state[0][1].expand(7, -1), state[1][1].expand(7, -1), actions)
        hidden = member.y_head[:2](out)
        last = member.y_head[-1]
        expected = hidden @ (last.weight[0] * scales[1, :, pass_index]) + last.bias
    th.testing.assert_close(passes[1 * 5 + pass_index], expected, atol=1e-5, rtol=1e-5)
    assert not th.allclose(passes[5], passes[6])  # the passes differ
    again = model.dropout_scales(5, th.Generator().manual_seed(0), th.device("cpu"))
    assert th.equal(again, scales)  # drawn from the generator only


def test_members_without_dropout_plan_with_one_pass_each():
    policy, state, actions, _ = encoded("GCGHallway-v0", 6, 4, ensemble_size=2)
    model = policy.model
    assert model.dropout_scales(3, th.Generator().manual_seed(0), th.device("cpu")) is None
    logits, _ = model.rollout(state, actions, None, values=False)
    assert logits.shape == (2, 6, 16)
    for i, member in enumerate(model.members):
        with th.no_grad():
            alone, _ = member(state[0][i].expand(6, -1), state[1][i].expand(6, -1), actions)
        th.testing.assert_close(logits[i], alone, atol=1e-5, rtol=1e-5)
    assert not th.allclose(logits[0], logits[1])


def test_spread_is_zero_for_identical_members_without_dropout():
    env = speed_env()
    model = tiny(env, horizon=4, ensemble_size=3)
    members = model.policy.model.members
    for member in members[1:]:
        member.load_state_dict(members[0].state_dict())
    obs, _ = env.reset(seed=1)
    found = model.collision_estimates(obs, sequences())
    assert found["mean"].shape == found["std"].shape == found["risk"].shape == (6, 4)
    np.testing.assert_allclose(found["std"], 0.0, atol=1e-6)
    np.testing.assert_allclose(found["risk"], found["mean"], atol=1e-6)
    # ... and the mean is the single member's collision probability.
    single = tiny(env, horizon=4)
    single.policy.model.members[0].load_state_dict(members[0].state_dict())
    alone = single.collision_estimates(obs, sequences())
    np.testing.assert_allclose(found["mean"], alone["mean"], atol=1e-6)
    np.testing.assert_allclose(alone["std"], 0.0)


def test_members_differ_and_dropout_passes_add_spread():
    env = speed_env()
    obs, _ = env.reset(seed=1)
    plain = tiny(env, horizon=4, ensemble_size=3).collision_estimates(obs, sequences())
    assert plain["std"].min() > 0  # independently initialised members disagree
    one = tiny(env, horizon=4, dropout=0.5, mc_samples=8)
    assert len(one.policy.model) == 1 and one.policy.model.dropout == 0.5
    assert one.collision_estimates(obs, sequences())["std"].min() > 0


def test_members_bootstrap_resamples_are_independent_poisson_one_counts():
    counts = bootstrap_counts(np.random.default_rng(0), (200_000,), 5)
    assert counts.shape == (200_000, 5) and counts.dtype == np.uint8
    assert abs(counts.mean() - 1.0) < 0.01 and abs(counts.var() - 1.0) < 0.02
    assert abs((counts == 0).mean() - math.exp(-1)) < 0.005  # left out of a member's resample
    members = counts.T.astype(float)  # members' resamples are independent
    assert np.abs(np.corrcoef(members)[np.triu_indices(5, 1)]).max() < 0.01


def test_the_buffer_returns_the_counts_of_each_window_start():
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
    assert buffer.sample(4).member_weights.shape == (4, 4)
