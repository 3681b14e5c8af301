"""GCG's losses (gcg_agent.losses) against hand-computed values, and the preset losses of GCG."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch as th
from torch.nn import functional

from gcg_agent.losses import collision_accuracy, collision_loss, value_loss
from tests.agent.common import tiny


def bce(logit: float, label: float) -> float:
    p = 1 / (1 + math.exp(-logit))
    return -(label * math.log(p) + (1 - label) * math.log(1 - p))


def test_collision_loss_by_hand():
    """Per member the mean cross-entropy over the defined labels, summed over the members."""
    logits = th.tensor([[[0.0, 2.0, -1.0]], [[1.0, -2.0, 3.0]]])  # B=2, N=1, H=3
    labels = th.tensor([[0.0, 1.0, 1.0]])
    masks = th.tensor([[1.0, 1.0, 0.0]])  # the last step is not known
    member0 = (bce(0.0, 0) + bce(2.0, 1)) / 2
    member1 = (bce(1.0, 0) + bce(-2.0, 1)) / 2
    loss = collision_loss(logits, labels, masks)
    assert loss.shape == ()
    assert math.isclose(loss.item(), member0 + member1, rel_tol=1e-6)


def test_collision_loss_of_one_model_is_the_masked_mean_cross_entropy():
    logits = th.randn(1, 8, 16, generator=th.Generator().manual_seed(0))
    labels = (th.rand(8, 16, generator=th.Generator().manual_seed(1)) > 0.7).float()
    ones = th.ones(8, 16)
    th.testing.assert_close(
        collision_loss(logits, labels, ones),
        functional.binary_cross_entropy_with_logits(logits[0], labels),
    )
    masks = ones.clone()
    masks[:, 10:] = 0
    th.testing.assert_close(
        collision_loss(logits, labels, masks),
        functional.binary_cross_entropy_with_logits(logits[0, :, :10], labels[:, :10]),
    )
    assert collision_loss(logits, labels, th.zeros(8, 16)).item() == 0  # nothing defined


def test_member_weights_are_each_members_bootstrap_counts():
    """A window counted twice weighs twice, one left out (count 0) not at all."""
    logits = th.tensor([[[0.5], [-1.0], [2.0]], [[1.5], [0.0], [-0.5]]])  # B=2, N=3, H=1
    labels = th.tensor([[1.0], [0.0], [1.0]])
    masks = th.ones(3, 1)
    counts = th.tensor([[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # (N, B)
    member0 = (2 * bce(0.5, 1) + bce(2.0, 1)) / 3
    member1 = (bce(0.0, 0) + bce(-0.5, 1)) / 2
    loss = collision_loss(logits, labels, masks, counts)
    assert math.isclose(loss.item(), member0 + member1, rel_tol=1e-6)
    unweighted = collision_loss(logits, labels, masks, th.ones(3, 2))
    th.testing.assert_close(unweighted, collision_loss(logits, labels, masks))


def test_collision_accuracy_by_hand():
    logits = th.tensor([[[1.0, -1.0, 2.0, -3.0]], [[-3.0, -1.0, 1.0, 1.0]]])  # mean: -1,-1,1.5,-1
    labels = th.tensor([[0.0, 1.0, 1.0, 0.0]])
    masks = th.tensor([[1.0, 1.0, 1.0, 0.0]])
    assert collision_accuracy(logits, labels, masks).item() == pytest.approx(2 / 3)


def test_value_loss_by_hand():
    values = th.tensor([1.0, 2.0, 4.0])
    targets = th.tensor([0.0, 2.5, 100.0])
    masks = th.tensor([1.0, 1.0, 0.0])  # the third target is unknown
    assert value_loss(values, targets, masks).item() == pytest.approx((1 + 0.25) / 2)
    assert value_loss(values, targets, th.zeros(3)).item() == 0


@pytest.mark.parametrize("preset", ["collision", "double_q", "hybrid"])
def test_the_presets_train_on_their_losses(preset):
    """GCG's loss of a batch is the collision loss, the value loss against the double-Q
    targets, or their sum, as the preset table says."""
    model = tiny(gym.make("GCGHallway-v0"), preset, learning_starts=30).learn(40)
    data = model.replay_buffer.sample(8)
    model.policy.set_training_mode(False)
    with th.no_grad():
        model.policy.reseed(5)  # the double-Q argmax draws its candidate sequences
        loss, logs = model._loss(data)
        y_hat, b_hat = model.policy.evaluate(data.observations, data.actions)
        expected = th.zeros(())
        if preset != "double_q":
            collision = collision_loss(y_hat, data.labels, data.masks)
            expected = expected + collision
            assert logs["train/collision_loss"] == pytest.approx(collision.item())
        else:
            assert "train/collision_loss" not in logs
        if preset != "collision":
            model.policy.reseed(5)
            targets = model._value_targets(data)
            value = value_loss(b_hat[0, :, -1], targets, data.value_masks)
            expected = expected + value
            assert logs["train/value_loss"] == pytest.approx(value.item())
        else:
            assert "train/value_loss" not in logs
    th.testing.assert_close(loss, expected)
