"""What a physics backend reports after driving the car for a while."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DriveResult"]


@dataclass(frozen=True)
class DriveResult:
    """Outcome of one drive command of a backend.

    :param time: simulated time driven [s] (up to and including the sub-step of a contact).
    :param collided: whether the car touched a wall or obstacle.
    :param collision_speed: the car's speed when the contact began [m/s]; 0 without contact.
    """

    time: float
    collided: bool
    collision_speed: float
