"""Action types of the hallway envs, one class per ``config["action"]["type"]`` (highway-env style).

An action type owns the action space and turns a validated action into the car's controls:
forward speed [m/s] and front-wheel steering angle [rad].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["ActionType", "ContinuousAction", "DiscreteAction", "action_factory"]

DEFAULT_STEERING = (-1.0, 0.0, 1.0)  # fractions of full steering of the discrete actions


class ActionType(ABC):
    """Maps actions of :meth:`space` to ``(speed, steering)``.

    :param config: the env's full config (reads ``action``, ``speed`` and ``max_steering``).
    """

    def __init__(self, config: Mapping[str, Any]) -> None:
        self.speed = float(config["speed"])  # [m/s] used when the speed is not commanded
        self.max_steering = math.radians(config["max_steering"])  # [rad]

    @abstractmethod
    def space(self) -> spaces.Space:
        """The Gymnasium action space."""

    @abstractmethod
    def controls(self, action: Any) -> tuple[float, float]:
        """Validate ``action`` and return ``(speed [m/s], steering [rad])``.

        :raises ValueError: naming the bad action and what the space allows.
        """


class ContinuousAction(ActionType):
    """``Box(-1, 1, (1,))``: normalised steering, as in the GCG paper.

    With ``speed_range = [min, max]`` the box is ``(2,)`` and the second entry commands the speed:
    -1 is ``min`` and +1 is ``max`` [m/s], linearly in between.
    """

    def __init__(self, config: Mapping[str, Any]) -> None:
        super().__init__(config)
        speed_range = config["action"]["speed_range"]
        self.speed_range = None if speed_range is None else tuple(map(float, speed_range))
        dim = 1 if speed_range is None else 2
        self._space = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)

    def space(self) -> spaces.Box:
        return self._space

    def controls(self, action: Any) -> tuple[float, float]:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"action {action!r} is not a number array: expected shape "
                f"{self._space.shape} with values in [-1, 1] (action space "
                f"{self._space})"
            ) from error
        shape = self._space.shape
        if a.shape != shape:
            raise ValueError(
                f"action {action!r} has shape {a.shape}; expected shape {shape} "
                f"with values in [-1, 1] (action space {self._space})"
            )
        values = a.tolist()
        # NaN fails both comparisons, +-inf the bounds.
        if not all(-1.0 <= v <= 1.0 for v in values):
            raise ValueError(
                f"action {action!r} is outside the action space: every entry must "
                f"be a finite number in [-1, 1] (action space {self._space})"
            )
        steering = values[0] * self.max_steering
        if self.speed_range is None:
            return self.speed, steering
        low, high = self.speed_range
        return low + (values[1] + 1.0) / 2.0 * (high - low), steering


class DiscreteAction(ActionType):
    """``Discrete(n)``: action ``i`` steers ``steering[i]`` of full steering at the fixed speed."""

    def __init__(self, config: Mapping[str, Any]) -> None:
        super().__init__(config)
        steering = config["action"]["steering"]
        fractions = DEFAULT_STEERING if steering is None else steering
        self.steering = tuple(float(s) for s in fractions)
        self._space = spaces.Discrete(len(self.steering))

    def space(self) -> spaces.Discrete:
        return self._space

    def controls(self, action: Any) -> tuple[float, float]:
        index = action
        if isinstance(action, np.ndarray) and action.shape in ((), (1,)):
            index = action.reshape(()).item() if np.issubdtype(action.dtype, np.integer) else None
        elif isinstance(action, np.integer):
            index = int(action)
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < self._space.n:
            raise ValueError(
                f"action {action!r} is outside the action space: must be an integer "
                f"in [0, {self._space.n - 1}] (action space {self._space})"
            )
        return self.speed, self.steering[index] * self.max_steering


def action_factory(config: Mapping[str, Any]) -> ActionType:
    """The action type named by ``config["action"]["type"]``."""
    kind = config["action"]["type"]
    types: dict[str, type[ActionType]] = {
        "continuous": ContinuousAction,
        "discrete": DiscreteAction,
    }
    return types[kind](config)
