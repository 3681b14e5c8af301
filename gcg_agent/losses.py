"""GCG's training losses, as free functions of tensors (sb3-contrib's ``quantile_huber_loss``).

``collision_loss`` is the paper's sigmoid cross-entropy of the collision logits against the
post-collision labels, per ensemble member on its own bootstrap resample; ``value_loss`` is the
squared error of b-hat against the N-step double-Q target.
"""

from __future__ import annotations

import torch as th
from torch.nn import functional

__all__ = ["collision_accuracy", "collision_loss", "value_loss"]


def collision_loss(
    logits: th.Tensor,
    labels: th.Tensor,
    masks: th.Tensor,
    member_weights: th.Tensor | None = None,
) -> th.Tensor:
    """Sum over members of each member's mean masked cross-entropy.

    :param logits: collision logits (B, N, H) of B members on N windows of H steps.
    :param labels: collision labels (N, H), 1 from a collision on.
    :param masks: 1 where a label is defined (N, H).
    :param member_weights: the windows' bootstrap counts per member (N, B), or None (weight 1:
        every member sees every window).
    :return: the scalar loss.
    """
    total = th.zeros((), device=logits.device)
    for member, member_logits in enumerate(logits):
        bce = functional.binary_cross_entropy_with_logits(member_logits, labels, reduction="none")
        weights = masks if member_weights is None else masks * member_weights[:, member, None]
        total = total + (bce * weights).sum() / weights.sum().clamp_min(1.0)
    return total


def collision_accuracy(logits: th.Tensor, labels: th.Tensor, masks: th.Tensor) -> th.Tensor:
    """Share of the defined labels (N, H) that the members' mean logit (B, N, H) predicts."""
    predicted = (logits.mean(dim=0) > 0).float()
    return ((predicted == labels).float() * masks).sum() / masks.sum().clamp_min(1)


def value_loss(values: th.Tensor, targets: th.Tensor, masks: th.Tensor) -> th.Tensor:
    """Mean squared error of ``values`` (N,) against ``targets`` (N,) where ``masks`` (N,) is 1."""
    return ((values - targets) ** 2 * masks).sum() / masks.sum().clamp_min(1.0)
