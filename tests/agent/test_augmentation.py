"""Augmentation: random shifts are edge-padded crops, any layout; mirrors flip images and map
actions to their mirror images."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from gcg_agent.augmentation import ActionMirror, mirror_images, random_shift
from gcg_envs.raycast import ray_angles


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


def test_mirror_images_reverses_the_columns_in_either_layout():
    images = th.arange(2 * 3 * 4 * 5).view(2, 3, 4, 5)  # (N, C, H, W)
    flipped = mirror_images(images, channels_last=False)
    assert th.equal(flipped[..., 0], images[..., 4]) and th.equal(flipped[..., 4], images[..., 0])
    last = mirror_images(images.permute(0, 2, 3, 1), channels_last=True)
    assert th.equal(last.permute(0, 3, 1, 2), flipped)
    assert th.equal(mirror_images(flipped, channels_last=False), images)
    with pytest.raises(ValueError, match=r"got \(4, 5\)"):
        mirror_images(images[0, 0], channels_last=False)


def test_the_hallway_camera_is_left_right_symmetric():
    """The premise of mirroring GCGHallway-v0's windows: column j looks at -angle of column
    W - 1 - j, so a flipped image is the image of the mirrored world."""
    angles = ray_angles(64, 120.0)
    np.testing.assert_allclose(angles, -angles[::-1], atol=1e-12)


def test_box_mirror_negates_the_named_entries_only():
    space = spaces.Box(np.array([-2, -1, 0], np.float32), np.array([2, 1, 1], np.float32))
    mirror = ActionMirror(space, [1, 0])
    actions = th.tensor([[[0.5, -0.25, 0.75]], [[-1.0, 1.0, 0.0]]])  # (B, H, A)
    expected = th.tensor([[[-0.5, 0.25, 0.75]], [[1.0, -1.0, 0.0]]])
    assert th.equal(mirror(actions), expected) and mirror.entries == [1, 0]
    assert th.equal(mirror(mirror(actions)), actions)


def test_discrete_mirror_maps_each_index():
    mirror = ActionMirror(spaces.Discrete(3), [2, 1, 0])
    indices = th.tensor([[[0.0], [1.0], [2.0]]])  # (B, H, 1) float indices, as the buffer stores
    assert th.equal(mirror(indices), th.tensor([[[2.0], [1.0], [0.0]]]))
    swap = ActionMirror(spaces.Discrete(4), [1, 0, 2, 3])
    assert th.equal(swap(th.tensor([[0.0], [1.0], [3.0]])), th.tensor([[1.0], [0.0], [3.0]]))


@pytest.mark.parametrize(
    ("space", "mirror", "fragment"),
    [
        (spaces.Box(-1, 1, (1,)), [1], "must list distinct action entries in [0, 0]"),
        (spaces.Box(-1, 1, (2,)), [0, 0], "must list distinct action entries in [0, 1]"),
        (spaces.Box(0, 1, (1,)), [0], "entry 0 has bounds [0.0, 1.0]"),
        (spaces.Discrete(3), [0, 1, 2, 3], "the mirrored action of each action 0..2"),
        (spaces.Discrete(3), [1, 2, 0], "a permutation that is its own inverse"),
        (spaces.Box(-1, 1, (1,)), [], "must be a non-empty list of integers"),
        (spaces.Box(-1, 1, (1,)), 0, "augment_mirror = 0 is not allowed"),
        (spaces.Box(-1, 1, (1,)), [True], "augment_mirror = [True] is not allowed"),
        (spaces.Box(-1, 1, (2, 2)), [0], "needs a Discrete or a 1-D Box action space"),
    ],
)
def test_bad_mirrors_are_clear_errors(space, mirror, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        ActionMirror(space, mirror)
