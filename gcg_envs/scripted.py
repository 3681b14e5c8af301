"""The scripted reference policy: steer towards the most open part of the camera image.

It reads only the newest camera frame, as the learning agents do: in each image column it counts
the pixels that are neither ceiling (sky) nor floor (ground), taller is nearer, and steers
towards the most open column, preferring columns near the centre. The ceiling and floor shades
are read from the frame's top and bottom rows, so the same policy drives the 2D hallways, the
3D hallway and the forest. It is the "scripted" line of every env in docs/protocol.md.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["open_space_steering", "scripted_action"]


def open_space_steering(
    frame: np.ndarray, smoothing: int = 15, gain: float = 2.0, centre_bias: float = 5.0
) -> float:
    """Normalised steering in [-1, 1] (+1 full left) towards the most open image column.

    :param frame: the newest camera frame, shape (H, W), grayscale uint8.
    :param smoothing: width of the moving average over columns [px].
    :param gain: steering per unit of normalised column offset.
    :param centre_bias: cost [px of column height] of looking at the image edge.
    """
    if frame.ndim != 2:
        raise ValueError(f"frame must be one (H, W) image, got shape {frame.shape}")
    height, width = frame.shape
    top = np.bincount(frame[0].ravel()).argmax()  # the ceiling or sky
    bottom = np.bincount(frame[-1].ravel()).argmax()  # the floor or ground
    background = np.where(np.arange(height) < height / 2, top, bottom)
    nearness = (frame != background[:, None]).sum(axis=0).astype(float)  # taller is nearer
    nearness = np.convolve(nearness, np.ones(smoothing) / smoothing, mode="same")
    offset = (width / 2 - 0.5 - np.arange(width)) / (width / 2)  # +1 far left, -1 far right
    target = int(np.argmin(nearness + centre_bias * np.abs(offset)))
    return float(np.clip(gain * offset[target], -1.0, 1.0))


def scripted_action(frame: np.ndarray, action_space: spaces.Space) -> np.ndarray | int:
    """:func:`open_space_steering` as an action of ``action_space``.

    :param frame: the newest camera frame, shape (H, W), grayscale uint8.
    :param action_space: ``Box(-1, 1, (1,))`` (steering), ``Box(-1, 1, (2,))`` (steering and
        forward speed: the middle of the speed range) or ``Discrete(n)`` (the action whose
        steering, evenly spaced from full right to full left as in the envs' default
        ``steering``, is nearest).
    :return: a float32 array of the Box's shape, or the Discrete action's index.
    """
    steering = open_space_steering(frame)
    if isinstance(action_space, spaces.Discrete):
        fractions = np.linspace(-1.0, 1.0, int(action_space.n))
        return int(np.argmin(np.abs(fractions - steering)))
    if isinstance(action_space, spaces.Box) and action_space.shape in ((1,), (2,)):
        action = np.zeros(action_space.shape, dtype=np.float32)
        action[0] = steering
        return action
    raise ValueError(
        f"the scripted policy drives Box (1,) or (2,) and Discrete action spaces, got "
        f"{action_space}"
    )
