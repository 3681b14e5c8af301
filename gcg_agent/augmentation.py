"""Image augmentation for training: random shifts and left-right mirrors.

- :func:`random_shift` (DrQ, Kostrikov et al. 2020, https://arxiv.org/abs/2004.13649): each
  training image is shifted by a random whole number of pixels in each direction, the uncovered
  border repeating the edge pixels (the same as padding by replication and cropping back to the
  original size). It regularises the image encoder, which otherwise fits each stored frame.
- :class:`ActionMirror` and :func:`mirror_images`: a training window seen in a mirror. Flipping
  its images left to right and mirroring its actions (negated steering) gives the window of the
  mirrored world, with the same collision labels wherever the world's physics and camera are
  left-right symmetric, as in the hallway envs. It doubles the situations the model learns from.

Planning always sees the unchanged observation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch as th
from gymnasium import spaces

from gcg_agent.checks import checked_int

__all__ = ["ActionMirror", "mirror_images", "random_shift"]


def random_shift(
    images: th.Tensor, max_shift: int, channels_last: bool, generator: th.Generator | None = None
) -> th.Tensor:
    """``images`` shifted by up to ``max_shift`` pixels, each image by its own draw.

    :param images: (N, C, H, W), or (N, H, W, C) with ``channels_last``; any dtype (uint8
        images stay uint8: pixels are moved, never interpolated).
    :param max_shift: the largest shift [pixels]; each image moves by integers drawn uniformly
        in [-max_shift, max_shift] along the height and along the width (0: unchanged).
    :param channels_last: whether the channels are the last dimension.
    :param generator: the random source (None: torch's global one, which SB3 seeds).
    :return: a new tensor of the same shape and dtype; every stacked frame of one image moves by
        the same shift.
    """
    max_shift = checked_int("max_shift", max_shift, 0)
    if images.dim() != 4:
        raise ValueError(f"random_shift needs images (N, C, H, W), got shape {tuple(images.shape)}")
    if max_shift == 0:
        return images.clone()
    n = images.shape[0]
    height, width = images.shape[1:3] if channels_last else images.shape[2:4]
    device = images.device
    shifts = th.randint(-max_shift, max_shift + 1, (n, 2), generator=generator, device=device)
    rows = (th.arange(height, device=device) + shifts[:, :1]).clamp_(0, height - 1)  # (N, H)
    cols = (th.arange(width, device=device) + shifts[:, 1:]).clamp_(0, width - 1)  # (N, W)
    source = (rows[:, :, None] * width + cols[:, None, :]).view(n, height * width)
    # One gather over the flattened pixels (several times faster than 3-tensor indexing).
    if channels_last:
        flat = images.reshape(n, height * width, -1)
        return th.gather(flat, 1, source[:, :, None].expand_as(flat)).view_as(images)
    flat = images.reshape(n, -1, height * width)
    return th.gather(flat, 2, source[:, None, :].expand_as(flat)).view_as(images)


def mirror_images(images: th.Tensor, channels_last: bool) -> th.Tensor:
    """``images`` flipped left to right: (N, C, H, W), or (N, H, W, C) with ``channels_last``."""
    if images.dim() != 4:
        raise ValueError(f"mirror_images needs images (N, C, H, W), got {tuple(images.shape)}")
    return images.flip(2 if channels_last else 3)


class ActionMirror:
    """Maps the model's actions to their mirror images, for one action space.

    :param space: the algorithm's action space, ``Box`` or ``Discrete``.
    :param mirror: for a ``Box``, the action entries whose sign flips in the mirror (e.g.
        ``[0]``, the steering of ``GCGHallway-v0``; ``[1]``, that of highway-env's continuous
        ``[acceleration, steering]``); each needs symmetric bounds, low = -high. For
        ``Discrete(n)``, the mirrored action of each action: an involution of ``range(n)`` (e.g.
        ``[2, 1, 0]`` for ``GCGHallwayDiscrete-v0``'s steering -1, 0, 1).
    :raises ValueError: naming the bad entry and what is allowed.
    """

    def __init__(self, space: spaces.Space, mirror: Sequence[int]) -> None:
        entries = list(mirror) if isinstance(mirror, (list, tuple, np.ndarray)) else None
        if not entries or not all(
            isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in entries
        ):
            raise ValueError(
                f"augment_mirror = {mirror!r} is not allowed: must be a non-empty list of integers "
                "(None: no mirroring)"
            )
        entries = [int(i) for i in entries]
        #: the validated ``mirror`` list.
        self.entries = entries
        if isinstance(space, spaces.Discrete):
            n = int(space.n)
            if sorted(entries) != list(range(n)) or any(entries[entries[i]] != i for i in range(n)):
                raise ValueError(
                    f"augment_mirror = {entries} is not allowed for {space}: must list the "
                    f"mirrored action of each action 0..{n - 1}, a permutation that is its own "
                    "inverse (e.g. [2, 1, 0] for steering left, straight, right)"
                )
            self._index = th.as_tensor(entries, dtype=th.long)
            self._sign = None
        elif isinstance(space, spaces.Box) and len(space.shape) == 1:
            dim = space.shape[0]
            if len(set(entries)) != len(entries) or not all(0 <= i < dim for i in entries):
                raise ValueError(
                    f"augment_mirror = {entries} is not allowed for {space}: must list distinct "
                    f"action entries in [0, {dim - 1}] whose sign flips in the mirror"
                )
            asymmetric = [i for i in entries if not np.isclose(space.low[i], -space.high[i])]
            if asymmetric:
                i = asymmetric[0]
                raise ValueError(
                    f"augment_mirror entry {i} has bounds [{space.low[i]}, {space.high[i]}] in "
                    f"{space}: a mirrored entry needs symmetric bounds, low = -high"
                )
            sign = th.ones(dim)
            sign[entries] = -1.0
            self._sign = sign
            self._index = None
        else:
            raise ValueError(
                f"augment_mirror needs a Discrete or a 1-D Box action space, got {space}"
            )

    def __call__(self, actions: th.Tensor) -> th.Tensor:
        """The mirrored actions of ``actions`` (..., A): scaled Box actions, or (..., 1) float
        indices 0..n-1 of a Discrete space, as the buffer stores them."""
        if self._sign is not None:
            return actions * self._sign.to(actions.device, actions.dtype)
        assert self._index is not None
        index = self._index.to(actions.device)
        return index[actions.long()].to(actions.dtype)
