"""Image augmentation for training: random shifts (DrQ, Kostrikov et al. 2020).

Each training image is shifted by a random whole number of pixels in each direction, the
uncovered border repeating the edge pixels (the same as padding by replication and cropping back
to the original size, https://arxiv.org/abs/2004.13649). It regularises the image encoder, which
otherwise fits each stored frame; planning always sees the unshifted observation.
"""

from __future__ import annotations

import torch as th

__all__ = ["random_shift"]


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
    if isinstance(max_shift, bool) or not isinstance(max_shift, int) or max_shift < 0:
        raise ValueError(f"max_shift = {max_shift!r} is not allowed: must be an integer >= 0")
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
