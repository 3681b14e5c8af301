"""GCGPolicy (gcg_agent.policies): training modes, the listed tensors, the optimizer, the averaged
weights that deterministic plans score with, planning in bfloat16, deterministic dropout passes."""

from __future__ import annotations

import re
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.torch_layers import NatureCNN

from gcg_agent import GCG
from gcg_agent.policies import PLANNING_DTYPES
from tests.agent.common import tiny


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


@pytest.mark.parametrize("optimizer_class", [th.optim.Adam, th.optim.AdamW])
@pytest.mark.parametrize(
    "optimizer_kwargs, fused", [({}, True), ({"foreach": True}, None), ({"fused": False}, False)]
)
def test_adam_is_fused_unless_the_user_chooses(optimizer_class, optimizer_kwargs, fused):
    policy_kwargs = {"optimizer_class": optimizer_class, "optimizer_kwargs": optimizer_kwargs}
    model = tiny(gym.make("GCGHallway-v0"), policy_kwargs=policy_kwargs).learn(50)
    assert type(model.policy.optimizer) is optimizer_class
    assert model.policy.optimizer.defaults["fused"] is fused and model._n_updates > 0
    assert model.policy.optimizer.defaults["lr"] == 1e-4  # the paper's


def scores(policy, state, candidates, network) -> th.Tensor:
    """The objective's scores (1, K) of candidates (1, K, H, A) under ``network``."""
    with th.no_grad():
        logits, values = policy.rollout(state, candidates, network, None, values=False)
        return policy.objective(logits, values, candidates)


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
    real_rollout = policy.rollout

    def recording_rollout(state, candidates, network, *args):
        scored_with.append(network)
        return real_rollout(state, candidates, network, *args)

    policy.rollout = recording_rollout
    model.predict(obs, deterministic=True)
    model.predict(obs, deterministic=False)
    del policy.rollout
    assert scored_with == [policy.model_average, policy.model]  # exploration: online weights
    # saving keeps the average; the two networks score differently, and once the average holds
    # the online weights it scores as the online model
    averaged, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "averaged")
    loaded = GCG.load(tmp_path / "averaged", env=env, device="cpu")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], averaged)
    candidates = policy.planner.uniform((1, 64), policy.generator(True), policy.device)
    found = {}
    for name, network in (("average", policy.model_average), ("online", policy.model)):
        with th.no_grad():
            found[name] = scores(policy, policy.encode(obs_tensor, network), candidates, network)
    assert not th.allclose(found["average"], found["online"])
    policy.model_average.load_state_dict(policy.model.state_dict())
    with th.no_grad():
        state = policy.encode(obs_tensor, policy.model_average)
    again = scores(policy, state, candidates, policy.model_average)
    th.testing.assert_close(again, found["online"])


def test_exploration_during_learning_plans_with_the_online_weights():
    model = tiny(gym.make("GCGHallway-v0"), average_tau=0.05)
    used = []
    real = model.policy.rollout
    model.policy.rollout = lambda state, c, network, *a: (
        used.append(network) or real(state, c, network, *a)
    )
    model.learn(60)
    policy = model.policy
    assert len(used) == 60 - 40 and all(network is policy.model for network in used)
    online, average = (
        th.cat([p.flatten() for p in m.parameters()]) for m in (policy.model, policy.model_average)
    )
    assert not th.equal(online, average)


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("GCGHallway-v0", {}),
        ("GCGHallwayDiscrete-v0", {}),
        ("GCGHallway-v0", {"ensemble_size": 2, "dropout": 0.2, "mc_samples": 3}),
    ],
    ids=["box", "discrete", "ensemble-dropout"],
)
def test_bfloat16_planning_scores_close_to_float32_and_is_saved(env_id, kwargs, tmp_path):
    """``planning_dtype="bfloat16"`` really scores in bfloat16 (not bit-equal to float32, but
    within its rounding), returns float32 logits, stays deterministic and survives save/load;
    the setter switches a loaded model and checks its value."""
    env = gym.make(env_id)
    model = tiny(env, num_samples=600, policy_kwargs={"planning_dtype": "bfloat16"}, **kwargs)
    model.learn(60)
    policy = model.policy
    obs, _ = env.reset(seed=1)
    state = policy.encode(policy.obs_to_tensor(obs)[0])
    candidates = policy.planner.uniform((1, 600), policy.generator(True), policy.device)
    scales = policy.dropout_scales(True)
    with th.no_grad():
        low = policy.rollout(state, candidates, policy.model, scales, values=True)
        policy.planning_dtype = "float32"
        full = policy.rollout(state, candidates, policy.model, scales, values=True)
    policy.planning_dtype = "bfloat16"
    samples = len(policy.model) * policy.mc_samples
    for bf16, fp32, shape in zip(low, full, [(samples, 1, 600, 16), (1, 600, 16)], strict=True):
        assert bf16.dtype == th.float32 and bf16.shape == fp32.shape == shape
        assert not th.equal(bf16, fp32)
        th.testing.assert_close(bf16, fp32, atol=5e-3, rtol=0.0)
    first, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], first)
    model.save(tmp_path / "gcg")
    loaded = GCG.load(tmp_path / "gcg", env=env, device="cpu")
    assert loaded.policy.planning_dtype == "bfloat16"
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], first)
    loaded.policy.planning_dtype = "float32"
    with pytest.raises(ValueError, match=re.escape("planning_dtype = 'half' is not known")):
        loaded.policy.planning_dtype = "half"
    assert loaded.policy.planning_dtype == "float32" and PLANNING_DTYPES == ("float32", "bfloat16")


def test_deterministic_plans_draw_their_dropout_passes_from_a_fixed_seed():
    """Deterministic plans score every observation with the same M passes; exploration plans
    draw new ones from the running stream."""
    policy = tiny(gym.make("GCGHallway-v0"), ensemble_size=2, dropout=0.3, mc_samples=4).policy
    fixed = policy.dropout_scales(True)
    assert fixed.shape == (2, 32, 4) and th.equal(policy.dropout_scales(True), fixed)
    running = [policy.dropout_scales(False) for _ in range(2)]
    assert not th.equal(running[0], running[1])
    assert tiny(gym.make("GCGHallway-v0")).policy.dropout_scales(True) is None
