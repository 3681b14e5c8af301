"""Random-shift augmentation: each image is an edge-padded crop of itself, any layout."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from gcg_agent.augmentation import random_shift


def shifted_by(image: np.ndarray, dy: int, dx: int, pad: int) -> np.ndarray:
    """Reference: pad (C, H, W) by repeating the edges, then crop at offset (pad + dy, pad + dx)."""
    padded = np.pad(image, ((0, 0), (pad, pad), (pad, pad)), mode="edge")
    h, w = image.shape[1:]
    return padded[:, pad + dy : pad + dy + h, pad + dx : pad + dx + w]


def test_each_image_is_one_edge_padded_crop_and_every_shift_occurs():
    pad = 2
    images = th.randint(
        0, 256, (300, 4, 9, 11), dtype=th.uint8, generator=th.Generator().manual_seed(0)
    )
    out = random_shift(images, pad, channels_last=False, generator=th.Generator().manual_seed(1))
    assert out.shape == images.shape and out.dtype == th.uint8
    seen = set()
    for image, got in zip(images.numpy(), out.numpy(), strict=True):
        matches = [
            (dy, dx)
            for dy in range(-pad, pad + 1)
            for dx in range(-pad, pad + 1)
            if np.array_equal(got, shifted_by(image, dy, dx, pad))
        ]
        assert len(matches) == 1, matches  # all 4 stacked frames moved by the same shift
        seen.add(matches[0])
    assert len(seen) == (2 * pad + 1) ** 2  # 300 draws cover all 25 shifts


def test_channels_last_moves_the_same_pixels_and_zero_shift_is_a_copy():
    images = th.randint(0, 256, (5, 3, 6, 8), dtype=th.uint8)
    first = random_shift(images, 1, False, th.Generator().manual_seed(2))
    last = random_shift(images.permute(0, 2, 3, 1), 1, True, th.Generator().manual_seed(2))
    assert th.equal(last.permute(0, 3, 1, 2), first)
    same = random_shift(images, 0, False)
    assert th.equal(same, images) and same.data_ptr() != images.data_ptr()


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_bad_shift_is_a_clear_error(bad):
    with pytest.raises(ValueError, match=f"max_shift = {bad!r} is not allowed"):
        random_shift(th.zeros((1, 1, 4, 4)), bad, False)


def test_images_must_be_a_batch():
    with pytest.raises(ValueError, match=r"got shape \(4, 4\)"):
        random_shift(th.zeros((4, 4)), 1, False)
