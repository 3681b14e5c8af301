"""Backend-independent base of the hallway envs: spaces, reward, termination, info, back-up.

A backend (2D pymunk in :mod:`gcg_envs.hallway2d`, 3D pybullet in :mod:`gcg_envs.hallway3d`)
subclasses :class:`HallwayBase`, creates its :class:`~gcg_envs.kinematics.KinematicWorld` as
``self._world`` and implements two hooks: build the world from a layout and supply the current
observation frame. Everything an agent sees besides the frame -- how an action moves the car (the
kinematic bicycle), reward, episode end, info keys, the lifelong back-up -- is decided here, once.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from gcg_envs.action import ActionType, action_factory
from gcg_envs.config import SCHEMA, defaults, merge_config, validate_config
from gcg_envs.kinematics import DriveResult, KinematicWorld, bicycle_yaw_rate
from gcg_envs.layout import Layout, generate_layout
from gcg_envs.observation import ObservationType, observation_factory

__all__ = ["INFO_KEYS", "HallwayBase"]

#: Keys of the info dict of every reset and step.
INFO_KEYS = ("collision", "collision_speed", "speed", "distance", "position", "heading", "laps")


class HallwayBase(gym.Env[np.ndarray, Any]):
    """Common logic of the GCG hallway envs; see :class:`gcg_envs.hallway2d.HallwayEnv`.

    :param config: overrides merged into :meth:`default_config` (nested dicts merge).
    :param render_mode: ``None``, ``"rgb_array"`` (top-down picture) or ``"human"`` (window).
    """

    # Not a ClassVar: gymnasium.Env declares ``metadata`` an instance attribute (mypy would reject
    # the override).
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4}  # noqa: RUF012
    _world: KinematicWorld  # created by the backend's __init__

    def __init__(
        self, config: Mapping[str, Any] | None = None, render_mode: str | None = None
    ) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported: must be None or one "
                f"of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.config = merge_config(self.default_config(), config, self.config_schema())
        self._validate_config(self.config)
        self.action_type: ActionType = action_factory(self.config)
        self.observation_type: ObservationType = observation_factory(self.config)
        self.action_space = self.action_type.space()
        self.observation_space = self.observation_type.space()
        self.layout: Layout | None = None
        self._renderer: Any = None
        self._needs_reset = True

    # ---- configuration (highway-env's default_config) ------------------------------------
    @classmethod
    def config_schema(cls) -> dict[str, Any]:
        """Every config key of this env id with its default, unit and check: :data:`SCHEMA`. An
        env with keys of its own returns ``{**super().config_schema(), "its_keys": {...}}``."""
        return SCHEMA

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """The defaults of this env id: those of :meth:`config_schema`. A variant overrides a few
        keys: ``merge_config(super().default_config(), {...})``."""
        return defaults(cls.config_schema())

    def _validate_config(self, config: dict[str, Any]) -> None:
        """Check the merged config; a subclass adds the rules of its own keys.

        :raises ValueError: naming the key, the bad value and what is allowed.
        """
        validate_config(config, self.config_schema())

    # ---- the car's motion ------------------------------------------------------------------
    def _yaw_rate(self, speed: float, steering: float) -> float:
        """Turn rate [rad/s] for a speed [m/s] and the action type's steering angle [rad]: the
        kinematic bicycle of ``config["car"]["wheelbase"]``."""
        return bicycle_yaw_rate(speed, steering, self.config["car"]["wheelbase"])

    def _drive(
        self, speed: float, steering: float, duration: float, stop_on_contact: bool
    ) -> DriveResult:
        """Drive the car with constant controls, then stop it (:meth:`KinematicWorld.drive`)."""
        return self._world.drive(speed, self._yaw_rate(speed, steering), duration, stop_on_contact)

    def _car_pose(self) -> tuple[float, float, float]:
        """Car centre x, y [m] and heading [rad]."""
        return self._world.pose

    # ---- backend hooks -------------------------------------------------------------------
    @abstractmethod
    def _build_world(self, layout: Layout) -> None:
        """Create the physics world for ``layout`` with the car at ``layout.spawn``."""

    @abstractmethod
    def _frame(self) -> np.ndarray:
        """The current frame of ``self.observation_type.kind``: image (H, W) uint8 or depth (W,)."""

    def _rays(self) -> np.ndarray | None:
        """Optional: the last scan's rays as segments (W, 4) [m], drawn by the top-down view."""
        return None

    # ---- gymnasium API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        clutter = self.config["clutter"]
        self.layout = generate_layout(
            self.np_random,
            count=clutter["count"],
            min_size=clutter["min_size"],
            max_size=clutter["max_size"],
            box_fraction=clutter["box_fraction"],
            min_gap=self.config["car"]["width"] + clutter["gap_margin"],
            spawn_clearance=clutter["spawn_clearance"],
        )
        self._build_world(self.layout)
        self._steps = 0
        self._distance = 0.0  # [m] driven forward this episode
        self._laps = 0.0
        x, y, _ = self._car_pose()
        self._loop_angle = math.atan2(y, x)
        self._needs_reset = False
        obs = self.observation_type.reset(self._frame())
        info = self._info(collision=False, collision_speed=0.0, speed=0.0)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded("Cannot call env.step() before calling env.reset()")
        speed, steering = self.action_type.controls(action)
        drive = self._drive(speed, steering, self.config["dt"], stop_on_contact=True)
        metres = speed * drive.time
        if drive.collided and self.config["mode"] == "lifelong":
            self._back_up()
        self._steps += 1
        self._distance += metres
        self._update_laps()
        terminated = self._is_terminated(drive)
        truncated = self._is_truncated() and not terminated
        self._needs_reset = terminated or truncated
        obs = self.observation_type.observe(self._frame())
        reward = self._reward(metres, drive)
        info = self._info(drive.collided, drive.collision_speed, speed)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # ---- episode logic (highway-env's private hooks) ----------------------------------------
    def _back_up(self) -> None:
        """Lifelong mode: reverse with a small random steering for a while, then stop."""
        backup = self.config["backup"]
        steering = self.np_random.uniform(-1.0, 1.0) * backup["steering"]
        steering *= self.action_type.max_steering
        if backup["speed"] > 0 and backup["duration"] > 0:
            self._drive(-backup["speed"], steering, backup["duration"], stop_on_contact=False)

    def _update_laps(self) -> None:
        x, y, _ = self._car_pose()
        angle = math.atan2(y, x)
        delta = (angle - self._loop_angle + math.pi) % (2 * math.pi) - math.pi
        self._loop_angle = angle
        self._laps += delta / (2 * math.pi)

    def _reward(self, metres: float, drive: DriveResult) -> float:
        reward = self.config["reward"]
        penalty = reward["collision_penalty"] if drive.collided else 0.0
        return float(reward["distance_weight"] * metres - penalty)

    def _is_terminated(self, drive: DriveResult) -> bool:
        return drive.collided and self.config["mode"] == "reset"

    def _is_truncated(self) -> bool:
        return self._steps >= self.config["max_episode_steps"]

    def _info(self, collision: bool, collision_speed: float, speed: float) -> dict[str, Any]:
        x, y, heading = self._car_pose()
        return {
            "collision": bool(collision),
            "collision_speed": float(collision_speed),  # [m/s]
            "speed": float(speed),  # [m/s] commanded this step
            "distance": self._distance,  # [m] driven forward this episode
            "position": (x, y),  # [m]
            "heading": (heading + math.pi) % (2 * math.pi) - math.pi,  # [rad] in [-pi, pi)
            "laps": self._laps,  # loops completed counter-clockwise
        }

    # ---- rendering -----------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """Top-down view: an (H, W, 3) uint8 array for ``rgb_array``, a window for ``human``."""
        if self.render_mode is None:
            name = self.spec.id if self.spec is not None else type(self).__name__
            gym.logger.warn(
                "You are calling render method without specifying any render mode. You can "
                f'specify the render_mode at initialization, e.g. gym.make("{name}", '
                'render_mode="rgb_array")'
            )
            return None
        if self.layout is None:
            raise ResetNeeded("Cannot call env.render() before calling env.reset()")
        from gcg_envs.rendering import TopDownRenderer  # pygame only when rendering

        if self._renderer is None:
            self._renderer = TopDownRenderer(self.render_mode, fps=self.metadata["render_fps"])
        car = self.config["car"]
        return self._renderer.draw(
            self.layout, self._car_pose(), car["length"], car["width"], self._rays()
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
