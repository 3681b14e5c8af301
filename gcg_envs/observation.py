"""Observation types of the hallway envs, one class per ``config["observation"]["type"]``.

The backend supplies one frame per step (a camera image or a ray scan); an observation type owns
the observation space and stacks the last ``frame_stack`` frames, oldest first.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["DepthObservation", "ImageObservation", "ObservationType", "observation_factory"]


class ObservationType(ABC):
    """Frame stacking along :attr:`stack_axis` plus the space of the stacked observation.

    :param config: the env's full config (reads ``observation``).
    """

    kind: str  # which frame the backend must supply: "image" (H, W) uint8 or "depth" (W,) [m]
    stack_axis: int

    def __init__(self, config: Mapping[str, Any]) -> None:
        obs = config["observation"]
        self.width, self.height = obs["width"], obs["height"]
        self.frame_stack, self.max_range = obs["frame_stack"], float(obs["max_range"])
        self._stack: np.ndarray | None = None

    @abstractmethod
    def space(self) -> spaces.Box:
        """The Gymnasium observation space."""

    def _present(self, stack: np.ndarray) -> np.ndarray:
        """The observation made from the stacked frames (stack itself by default)."""
        return stack

    def reset(self, frame: np.ndarray) -> np.ndarray:
        """Start a new episode: the stack is ``frame_stack`` copies of ``frame``."""
        frame = np.expand_dims(frame, self.stack_axis)
        self._stack = np.repeat(frame, self.frame_stack, axis=self.stack_axis)
        return self._present(self._stack)

    def observe(self, frame: np.ndarray) -> np.ndarray:
        """Push ``frame`` and return the new observation (a fresh array: safe to keep)."""
        old = self._stack
        assert old is not None, "reset() first"
        new = np.empty_like(old)
        # Both layouts are C-contiguous, so dropping the oldest frame is a shift of the flat
        # buffer by one frame's stride: one memcpy. Channel-last, the shift also moves the next
        # pixel's oldest value into this pixel's newest slot, which the new frame overwrites.
        step = 1 if self.stack_axis == -1 else frame.size
        new.reshape(-1)[:-step] = old.reshape(-1)[step:]
        if self.stack_axis == -1:
            new[..., -1] = frame
        else:
            new[-1] = frame
        self._stack = new
        return self._present(new)


class ImageObservation(ObservationType):
    """Camera-like grayscale image ``(height, width, frame_stack)`` uint8, channel-last."""

    kind = "image"
    stack_axis = -1

    def space(self) -> spaces.Box:
        shape = (self.height, self.width, self.frame_stack)
        return spaces.Box(0, 255, shape=shape, dtype=np.uint8)


class DepthObservation(ObservationType):
    """Raw ray distances [m], ``(frame_stack * width,)`` float32 in ``[0, max_range]``.

    Frames are concatenated oldest first: entries ``[k * width, (k + 1) * width)`` are frame k.
    """

    kind = "depth"
    stack_axis = 0

    def space(self) -> spaces.Box:
        shape = (self.frame_stack * self.width,)
        return spaces.Box(0.0, self.max_range, shape=shape, dtype=np.float32)

    def _present(self, stack: np.ndarray) -> np.ndarray:
        return stack.reshape(-1)


def observation_factory(config: Mapping[str, Any]) -> ObservationType:
    """The observation type named by ``config["observation"]["type"]``."""
    types: dict[str, type[ObservationType]] = {"image": ImageObservation, "depth": DepthObservation}
    return types[config["observation"]["type"]](config)
