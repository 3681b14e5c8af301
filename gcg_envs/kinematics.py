"""The car's motion, written once for every physics backend.

The agent moves kinematically: before every physics sub-step its velocity is set to ``speed``
along its current heading and its turn rate to a constant yaw rate, and the physics engine only
advances it and resolves its contacts. The yaw rate comes from the kinematic bicycle
(:func:`bicycle_yaw_rate`) for the cars; GCGForest3D-v0's quadrotor commands it directly. A
sub-step moves the agent at most ``max_substep_distance``, so that nothing tunnels through a wall.

A backend (:class:`~gcg_envs.physics2d.CarWorld`, :class:`~gcg_envs.world3d.BulletWorld`)
subclasses :class:`KinematicWorld` and implements four small hooks; :meth:`KinematicWorld.drive`
is the one loop over the sub-steps.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

__all__ = ["DriveResult", "KinematicWorld", "bicycle_yaw_rate", "substeps"]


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


def bicycle_yaw_rate(speed: float, steering: float, wheelbase: float) -> float:
    """Turn rate [rad/s] of a kinematic bicycle at ``speed`` [m/s] with front-wheel angle
    ``steering`` [rad] and axle distance ``wheelbase`` [m]; positive turns left (forward)."""
    return speed * math.tan(steering) / wheelbase


def substeps(speed: float, duration: float, max_substep_distance: float) -> tuple[int, float]:
    """Number of physics sub-steps and their length [s] for driving ``duration`` [s] at
    ``speed`` [m/s], each moving at most ``max_substep_distance`` [m] (at least one)."""
    n = max(1, math.ceil(abs(speed) * duration / max_substep_distance))
    return n, duration / n


class KinematicWorld(ABC):
    """A physics world with one kinematically driven agent.

    :param max_substep_distance: longest move per physics sub-step [m].
    """

    def __init__(self, max_substep_distance: float) -> None:
        self.max_substep_distance = max_substep_distance

    @property
    @abstractmethod
    def pose(self) -> tuple[float, float, float]:
        """Agent centre x, y [m] and heading [rad]."""

    @abstractmethod
    def _heading(self) -> float:
        """The agent's current heading [rad]."""

    @abstractmethod
    def _advance(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        """Set the agent's velocity (vx, vy) [m/s] and yaw rate [rad/s], then step the physics
        by ``dt`` [s]."""

    @abstractmethod
    def _in_contact(self) -> bool:
        """Whether the agent touched a wall or obstacle in the last sub-step."""

    @abstractmethod
    def _halt(self) -> None:
        """Stop the agent (zero velocity and yaw rate) and update :attr:`pose`."""

    def drive(
        self, speed: float, yaw_rate: float, duration: float, stop_on_contact: bool = True
    ) -> DriveResult:
        """Move with constant speed and yaw rate, then stop the agent.

        :param speed: signed speed along the heading [m/s] (negative reverses).
        :param yaw_rate: turn rate [rad/s], positive counter-clockwise.
        :param duration: simulated time [s].
        :param stop_on_contact: end at the first sub-step with a contact.
        """
        n, dt = substeps(speed, duration, self.max_substep_distance)
        collided, collision_speed, time = False, 0.0, duration
        for i in range(n):
            heading = self._heading()
            self._advance(speed * math.cos(heading), speed * math.sin(heading), yaw_rate, dt)
            if not collided and self._in_contact():
                collided, collision_speed = True, abs(speed)
                if stop_on_contact:
                    time = (i + 1) * dt
                    break
        self._halt()
        return DriveResult(time=time, collided=collided, collision_speed=collision_speed)
