"""How plans are scored (gcg_agent.objective): collision, value and hybrid scores, the risk-averse
estimates over ensemble members and dropout passes, the speed-dependent cost."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest
import torch as th

from gcg_agent import Objective, SpeedCost
from gcg_agent.objective import risk_estimates
from tests.agent.common import sequences, speed_env, tiny


def sigmoid(x: float) -> float:
    return 1 / (1 + math.exp(-x))


def test_risk_estimates_by_hand():
    logits = th.tensor([[0.0, 1.0], [2.0, 1.0]])  # 2 samples of 2 steps
    found = risk_estimates(logits, risk_lambda=2.0, risk_const=0.5)
    np.testing.assert_allclose(found["mean"], [sigmoid(1), sigmoid(1)])
    np.testing.assert_allclose(found["std"], [1.0, 0.0])  # population std over the samples
    np.testing.assert_allclose(found["risk"], [sigmoid(3.5), sigmoid(1.5)], rtol=1e-6)
    plain = risk_estimates(logits)
    th.testing.assert_close(plain["risk"], plain["mean"])


def test_one_sample_has_no_spread():
    logits = th.tensor([[[-1.0, 0.5, 3.0]]])  # one model, one pass
    found = risk_estimates(logits, risk_lambda=5.0, risk_const=0.25)
    assert th.equal(found["std"], th.zeros(1, 3))
    th.testing.assert_close(found["mean"], th.sigmoid(logits[0]))
    th.testing.assert_close(found["risk"], th.sigmoid(logits[0] + 0.25))  # the margin stays


def test_risk_grows_monotonically_with_lambda_std():
    env = speed_env()
    obs, _ = env.reset(seed=2)
    model = tiny(env, horizon=4, ensemble_size=3, dropout=0.2, mc_samples=4)
    policy = model.policy
    risks = []
    for lam in (0.0, 0.5, 1.0, 2.0, 4.0):
        policy.objective = dataclasses.replace(policy.objective, risk_lambda=lam)
        risks.append(model.collision_estimates(obs, sequences())["risk"])
    assert all(np.all(b > a) for a, b in itertools.pairwise(risks))
    policy.objective = dataclasses.replace(policy.objective, risk_lambda=0.0)
    base = model.collision_estimates(obs, sequences())
    np.testing.assert_allclose(base["risk"], base["mean"], atol=1e-7)


def test_gcg_passes_its_risk_settings_to_the_objective():
    policy = tiny(speed_env(), horizon=4, ensemble_size=2, risk_lambda=1.5, risk_const=0.25).policy
    assert policy.objective == Objective("collision", 1.0, 1.5, 0.25, None)
    hybrid = tiny(speed_env(), "hybrid", value_weight=0.5).policy.objective
    assert (hybrid.kind, hybrid.value_weight, hybrid.needs_values) == ("hybrid", 0.5, True)
    assert tiny(speed_env(), "double_q").policy.objective.kind == "value"


def test_collision_value_and_hybrid_scores_by_hand():
    """collision: minus the summed risk; value: b-hat after H actions; hybrid: both."""
    logits = th.tensor([[[[0.0, 2.0], [-1.0, -3.0]]]])  # (S=1, N=1, K=2, H=2)
    values = th.tensor([[[5.0, 7.0], [1.0, 2.0]]])  # (N, K, H)
    actions = th.zeros(1, 2, 2, 1)
    collision = Objective("collision")(logits, None, actions)
    expected = [-(sigmoid(0) + sigmoid(2)), -(sigmoid(-1) + sigmoid(-3))]
    np.testing.assert_allclose(collision[0], expected, rtol=1e-6)
    assert th.equal(Objective("value")(logits, values, actions), th.tensor([[7.0, 2.0]]))
    hybrid = Objective("hybrid", value_weight=0.5)(logits, values, actions)
    np.testing.assert_allclose(hybrid[0], [expected[0] + 3.5, expected[1] + 1.0], rtol=1e-6)
    assert not Objective("collision").needs_values and Objective("value").needs_values


def test_collision_score_uses_the_risk_averse_estimate_of_the_samples():
    logits = th.randn(6, 2, 5, 4, generator=th.Generator().manual_seed(0))  # S=6, N=2, K=5
    score = Objective("collision", risk_lambda=1.0, risk_const=0.5)(logits, None, th.zeros(2, 5, 4))
    risk = th.sigmoid(logits.mean(0) + logits.std(0, correction=0) + 0.5)
    th.testing.assert_close(score, -risk.sum(dim=-1))
    mean_only = Objective("collision")(logits, None, th.zeros(2, 5, 4))
    assert th.all(score < mean_only)  # risk-averse: every sequence looks worse


def test_speed_cost_by_hand():
    cost = SpeedCost((0.5, 4.0), target_speed=3.0, task_weight=2.0, collision_weight=10.0)
    speed = th.tensor([[-1.0, 1.0]])  # 0.5 m/s then 4 m/s
    risk = th.tensor([[0.1, 0.5]])
    expected = 2 * (2.5**2 + 1.0**2) + 10 * (0.1 * 0.25 + 0.5 * 16)
    th.testing.assert_close(cost(speed, risk), th.tensor([expected]))
    assert SpeedCost((0.5, 4.0)).target == 4.0  # default: the top of the range
    th.testing.assert_close(cost.speeds(th.tensor([-1.0, 0.0, 1.0])), th.tensor([0.5, 2.25, 4.0]))


def test_speed_cost_slows_down_where_the_risk_is_high():
    """With the speed cost the plan is fast when the risk is low, slow when it is high."""
    objective = Objective(speed_cost=SpeedCost((0.5, 4.0)))
    fast = th.tensor([[[0.0, 1.0]] * 4])
    slow = th.tensor([[[0.0, -1.0]] * 4])
    candidates = th.cat([fast, slow])[None]  # (1, 2, H, 2): steering, speed
    for risk, expected in ((0.01, 0), (0.9, 1)):
        logits = th.full((1, 1, 2, 4), math.log(risk / (1 - risk)))
        assert objective(logits, None, candidates).argmax().item() == expected


def test_gcg_reads_the_speed_range_from_the_env():
    policy = tiny(speed_env(), horizon=4, speed_cost={"collision_weight": 5.0}).policy
    assert policy.objective.speed_cost == SpeedCost((0.5, 4.0), collision_weight=5.0)
    assert policy.speed_cost == {"collision_weight": 5.0, "speed_range": [0.5, 4.0]}


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"speed": 3}, "speed_cost keys ['speed'] are not known"),
        ({}, "speed_cost needs 'speed_range'"),
        ({"speed_range": [4, 1]}, "speed_cost['speed_range'] = [4, 1] must be [min, max]"),
        ({"speed_range": "fast"}, "speed_cost['speed_range'] = 'fast'"),
        ({"speed_range": [1, 2], "target_speed": 9.0}, "speed_cost['target_speed'] = 9.0"),
        ({"speed_range": [1, 2], "power": float("inf")}, "speed_cost['power'] = inf"),
        ({"speed_range": [1, 2], "task_weight": -1}, "speed_cost['task_weight'] = -1.0"),
    ],
)
def test_bad_speed_costs_are_clear_errors(kwargs, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        SpeedCost.from_kwargs(kwargs)


def test_an_unknown_objective_is_a_clear_error():
    with pytest.raises(ValueError, match=re.escape("objective = 'speed' is not known: must be")):
        Objective("speed")
