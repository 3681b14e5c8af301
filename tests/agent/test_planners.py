"""Planners find the known-best sequence of toy score functions."""

from __future__ import annotations

import re

import pytest
import torch as th
from gymnasium import spaces

from gcg_agent.planners import CEM, RandomShooting, make_planner

BOX = spaces.Box(-1.0, 1.0, (2,))
TARGET = th.tensor([0.5, -0.25])


def distance_score(candidates: th.Tensor) -> th.Tensor:
    """Higher is better: minus the squared distance of every step to TARGET."""
    return -((candidates - TARGET) ** 2).sum(dim=(-1, -2))


def count_twos(candidates: th.Tensor) -> th.Tensor:
    return (candidates[..., 0] == 2).float().sum(dim=-1)


def generator(seed: int = 0) -> th.Generator:
    return th.Generator().manual_seed(seed)


def test_random_shooting_returns_the_best_of_its_samples():
    planner = RandomShooting(BOX, horizon=3, num_samples=4096)
    best, state = planner.plan(distance_score, 2, generator(), th.device("cpu"))
    assert best.shape == (2, 3, 2) and state is None
    assert best.abs().max() <= 1.0
    # Exactly the best of the candidates drawn from the same generator state.
    candidates = planner.uniform((2, 4096), generator(), th.device("cpu"))
    expected = candidates[th.arange(2), distance_score(candidates).argmax(dim=1)]
    assert th.equal(best, expected)
    assert distance_score(best[:, None]).min() > -0.2  # near TARGET at every step


def test_random_shooting_discrete_finds_the_all_twos_sequence():
    planner = RandomShooting(spaces.Discrete(3), horizon=4, num_samples=512)
    best, _ = planner.plan(count_twos, 1, generator(), th.device("cpu"))
    assert best[0, :, 0].tolist() == [2.0, 2.0, 2.0, 2.0]


def test_cem_beats_random_shooting_at_equal_samples():
    rs = RandomShooting(BOX, horizon=8, num_samples=256)
    cem = CEM(BOX, horizon=8, num_samples=256, iterations=5, elites=32)
    best_rs, _ = rs.plan(distance_score, 4, generator(), th.device("cpu"))
    best_cem, mean = cem.plan(distance_score, 4, generator(), th.device("cpu"))
    assert mean.shape == (4, 8, 2)
    assert distance_score(best_cem[:, None]).mean() > distance_score(best_rs[:, None]).mean()
    th.testing.assert_close(best_cem.mean(dim=(0, 1)), TARGET, atol=0.1, rtol=0)


def test_cem_discrete_and_warm_start_shift():
    cem = CEM(spaces.Discrete(3), horizon=5, num_samples=64, iterations=4, elites=8)
    best, probs = cem.plan(count_twos, 1, generator(), th.device("cpu"))
    assert best[0, :, 0].tolist() == [2.0] * 5
    assert probs.shape == (1, 5, 3) and th.allclose(probs.sum(-1), th.ones(1, 5))
    shifted = cem._shifted(probs, 1, th.device("cpu"))
    th.testing.assert_close(shifted[:, :4], probs[:, 1:])
    th.testing.assert_close(shifted[:, 4], th.full((1, 3), 1 / 3))


@pytest.mark.parametrize("space", [BOX, spaces.Discrete(3)])
def test_random_shooting_hold_samples_piecewise_constant_sequences(space):
    planner = RandomShooting(space, horizon=10, num_samples=500, hold=4)
    seqs = planner.uniform((2, 500), generator(), th.device("cpu"), hold=4)
    assert seqs.shape == (2, 500, 10, planner.action_dim)
    for start, stop in ((0, 4), (4, 8), (8, 10)):  # the last segment is cut at H
        block = seqs[:, :, start:stop]
        assert th.equal(block, block[:, :, :1].expand_as(block))
    assert not th.equal(seqs[:, :, 0], seqs[:, :, 4])  # segments are drawn independently
    low = -1.0 if planner.n_actions is None else 0.0
    high = 1.0 if planner.n_actions is None else 2.0
    assert seqs.min() >= low and seqs.max() <= high and seqs.std() > 0.5
    # hold=1 draws exactly what the paper's independent sampling draws.
    assert th.equal(
        RandomShooting(space, 10, 8).uniform((1, 8), generator(), th.device("cpu")),
        planner.uniform((1, 8), generator(), th.device("cpu"), hold=1),
    )
    best, _ = planner.plan(lambda c: -c.abs().sum(dim=(-1, -2)), 2, generator(), th.device("cpu"))
    assert th.equal(best[:, :4], best[:, :1].expand(2, 4, planner.action_dim))


def test_cem_with_one_elite_stays_finite():
    planner = CEM(BOX, horizon=4, num_samples=16, iterations=3, elites=1)
    best, dist = planner.plan(distance_score, 2, generator(), th.device("cpu"))
    assert th.isfinite(best).all() and th.isfinite(dist).all()


def test_same_generator_seed_same_plan():
    planner = make_planner("cem", BOX, 4, 64, iterations=2, elites=8)
    a, _ = planner.plan(distance_score, 1, generator(3), th.device("cpu"))
    b, _ = planner.plan(distance_score, 1, generator(3), th.device("cpu"))
    c, _ = planner.plan(distance_score, 1, generator(4), th.device("cpu"))
    assert th.equal(a, b) and not th.equal(a, c)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"name": "mppi"}, "planner = 'mppi' is not known"),
        ({"name": "cem", "elites": 100}, "1 <= elites <= num_samples"),
        ({"name": "random_shooting", "horizon": 0}, "must be >= 1"),
        ({"name": "random_shooting", "hold": 5}, "hold = 5 is not allowed"),
        ({"name": "random_shooting", "hold": 0}, "hold = 0 is not allowed"),
        ({"name": "random_shooting", "hold": True}, "hold = True is not allowed"),
        ({"name": "cem", "iterations": 0}, "CEM needs iterations >= 1"),
        ({"name": "cem", "smoothing": 1.0}, "0 <= smoothing < 1 and init_std > 0"),
        ({"name": "cem", "init_std": 0.0}, "init_std = 0.0"),
        (
            {"name": "cem", "hold": 2},
            "planner_kwargs ['hold'] are not known for planner = 'cem': allowed ['elites', "
            "'init_std', 'iterations', 'smoothing']",
        ),
    ],
)
def test_bad_planner_settings(kwargs, fragment):
    settings = {"action_space": BOX, "horizon": 4, "num_samples": 64, **kwargs}
    with pytest.raises(ValueError, match=re.escape(fragment)):
        make_planner(**settings)


def targets_per_row(targets: th.Tensor):
    """A score whose best sequence differs per row: minus the distance to that row's target."""

    def score(candidates: th.Tensor) -> th.Tensor:
        return -((candidates - targets[:, None, None]) ** 2).sum(dim=(-1, -2))

    return score


@pytest.mark.parametrize(
    "planner",
    [RandomShooting(BOX, 4, 64, hold=2), CEM(BOX, 4, 64, iterations=2, elites=8)],
    ids=["random_shooting", "cem"],
)
def test_shared_draws_give_each_row_its_plan_alone(planner):
    """shared=True: each row's plan is the one it gets as a batch of one from the same
    generator state (deterministic planning of a batch); without it, the rows draw apart."""
    targets = th.tensor([[0.5, -0.25], [-0.8, 0.1], [0.0, 0.9]])
    batch, _ = planner.plan(targets_per_row(targets), 3, generator(), th.device("cpu"), shared=True)
    for row in range(3):
        alone, _ = planner.plan(
            targets_per_row(targets[row : row + 1]), 1, generator(), th.device("cpu"), shared=True
        )
        assert th.equal(batch[row], alone[0])
    same = targets[:1].expand(3, 2)
    apart, _ = planner.plan(targets_per_row(same), 3, generator(), th.device("cpu"))
    assert not th.equal(apart[0], apart[1])


def test_cem_warm_start_shifts_the_previous_mean_and_checks_its_shape():
    cem = CEM(BOX, horizon=4, num_samples=32, iterations=2, elites=4)
    mean = th.arange(16.0).reshape(1, 4, 4)[..., :2].contiguous()  # (1, H=4, A=2)
    shifted = cem._shifted(mean, 1, th.device("cpu"))
    assert th.equal(shifted[:, :3], mean[:, 1:]) and th.equal(shifted[:, 3], th.zeros(1, 2))
    assert th.equal(cem._shifted(None, 2, th.device("cpu")), th.zeros(2, 4, 2))
    with pytest.raises(ValueError, match=re.escape("CEM warm start has shape (1, 3, 2), expected")):
        cem.plan(distance_score, 1, generator(), th.device("cpu"), warm_start=th.zeros(1, 3, 2))
