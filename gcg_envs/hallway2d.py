"""GCGHallway-v0 and its variants: the 2D cluttered hallway on pymunk with a ray-cast camera."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcg_envs.config import merge_config
from gcg_envs.hallway import HallwayBase
from gcg_envs.layout import Layout
from gcg_envs.physics2d import CarWorld
from gcg_envs.raycast import CameraRenderer, RayCaster, ray_angles

__all__ = ["HallwayDiscreteEnv", "HallwayEmptyEnv", "HallwayEnv"]


class HallwayEnv(HallwayBase):
    """
    ## Description

    A car drives at a fixed speed through the GCG paper's cluttered hallway (Kahn et al.,
    "Self-supervised Deep Reinforcement Learning with Generalized Computation Graphs for Robot
    Navigation", ICRA 2018): a square loop corridor 5 m wide with a 40 m centreline side (outer
    walls' inner faces at +-22.5 m, inner block +-17.5 m) and 21 random obstacles (circles and
    boxes of 0.3-1.0 m). It sees the world through a forward camera with a 120 deg field of view,
    rendered by casting one ray per pixel column. The task is to drive as far as possible without
    colliding. Physics: pymunk; the car is a 2.0 x 1.2 m box steered as a kinematic bicycle.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: steering as a fraction of the maximum angle (30 deg); +1 turns
    left. With ``config={"action": {"speed_range": [min, max]}}`` the box is ``(2,)`` and the
    second entry is the speed command (-1: min, +1: max, in m/s). With ``{"type": "discrete"}``
    (``GCGHallwayDiscrete-v0``): ``Discrete(n)`` over ``steering`` fractions, default
    ``[-1, 0, 1]``. An action outside the space raises ``ValueError``.

    ## Observation Space

    ``Box(0, 255, (36, 64, 4), uint8)``: the last 4 grayscale camera frames, oldest first, stacked
    in the channel axis (channel-last). Each column's height is inversely proportional to the
    planar depth of the surface its ray hits; walls are bright, obstacles darker, both fade with
    distance; ceiling (30) and floor (90) are constant. ``{"observation": {"type": "depth"}}``
    gives the raw ray distances instead: ``Box(0, max_range, (4 * 64,), float32)`` [m].

    ## Rewards

    ``distance_weight * metres driven forward this step - collision_penalty * collision``, by
    default the metres driven (0.5 per step at 2 m/s) and no collision penalty.

    ## Starting State

    On the centreline of a random straight, at least 5 m from a corner, heading counter-clockwise
    along the loop, with no obstacle within 4 m. Layout and spawn are drawn from ``np_random`` at
    every reset, so ``reset(seed=s)`` reproduces them exactly.

    ## Episode End

    Termination: a collision (contact with a wall or an obstacle) in ``mode="reset"`` (default).
    In ``mode="lifelong"`` the car instead backs up (1 m/s for 3 s with small random steering),
    stops and goes on; the collision is still reported. Truncation: after ``max_episode_steps``
    (1000 steps of 0.25 s = 500 m at 2 m/s).

    ## Info

    ``collision`` (bool), ``collision_speed`` [m/s] (0 without collision), ``speed`` [m/s],
    ``distance`` [m] this episode, ``position`` (x, y) [m], ``heading`` [rad], ``laps`` (float).

    ## Arguments

    ``gym.make("GCGHallway-v0", config={...}, render_mode=None | "rgb_array" | "human")``; the
    config keys, units and defaults are listed in ``docs/envs/hallway.md`` and
    :data:`gcg_envs.config.SCHEMA`. Unknown keys and out-of-range values raise ``ValueError``.

    ## Version History

    A change to the dynamics, observation or reward bumps the id (``GCGHallway-v1``) and adds a
    line here, so that a paper that cites ``GCGHallway-v0`` names one fixed task.

    * v0: the initial version (gcg-nav 0.1.0): the paper's loop hallway with 21 obstacles, a
      pymunk kinematic-bicycle car (2.0 x 1.2 m, wheelbase 1.4 m, +-30 deg) at 2 m/s, steps of
      0.25 s in sub-steps of at most 0.25 m, four stacked 36 x 64 ray-cast frames, reward =
      metres driven, termination on contact, truncation after 1000 steps.
    """

    def __init__(
        self, config: dict[str, Any] | None = None, render_mode: str | None = None
    ) -> None:
        super().__init__(config, render_mode)
        obs, car = self.config["observation"], self.config["car"]
        self._angles = ray_angles(obs["width"], obs["fov"])  # [rad] relative to the heading
        self._camera = CameraRenderer(obs["height"], self._angles, obs["fov"], obs["max_range"])
        self._world: CarWorld = CarWorld(
            car["length"], car["width"], self.config["max_substep_distance"]
        )
        self._caster: RayCaster | None = None
        self._scan: tuple[tuple[float, float], float, np.ndarray] | None = None

    def _build_world(self, layout: Layout) -> None:
        self._world.set_layout(layout)
        if self._caster is None:
            self._caster = RayCaster(layout, self._angles, self.config["observation"]["max_range"])
        else:
            self._caster.set_layout(layout)

    def camera_pose(self) -> tuple[tuple[float, float], float]:
        """Camera position (x, y) [m] and heading [rad] in the world frame."""
        x, y, heading = self._world.pose
        offset = self.config["car"]["camera_offset"]
        return (x + offset * math.cos(heading), y + offset * math.sin(heading)), heading

    def _frame(self) -> np.ndarray:
        assert self._caster is not None
        origin, heading = self.camera_pose()
        distance, hit_obstacle = self._caster.cast(origin, heading)
        self._scan = (origin, heading, distance)
        if self.observation_type.kind == "depth":
            return distance.astype(np.float32)
        return self._camera.render(distance, hit_obstacle)

    def _rays(self) -> np.ndarray | None:
        if self._scan is None or self._caster is None:
            return None
        origin, heading, distance = self._scan
        ends = np.asarray(origin) + self._caster.directions(heading) * distance[:, None]
        return np.concatenate([np.broadcast_to(origin, ends.shape), ends], axis=1)


class HallwayDiscreteEnv(HallwayEnv):
    """``GCGHallwayDiscrete-v0``: :class:`HallwayEnv` with ``Discrete(3)`` steering.

    ## Description

    ``GCGHallway-v0`` with ``config={"action": {"type": "discrete"}}``; everything else is as in
    its card (:class:`HallwayEnv`, ``docs/envs/hallway.md``).

    ## Action Space

    ``Discrete(3)``: steer -1, 0 or +1 of the maximum angle (30 deg); ``action.steering`` lists
    other fractions.

    ## Version History

    * v0: the initial version (gcg-nav 0.1.0): ``GCGHallway-v0`` v0 with ``Discrete(3)`` steering.
    """

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return merge_config(super().default_config(), {"action": {"type": "discrete"}})


class HallwayEmptyEnv(HallwayEnv):
    """``GCGHallwayEmpty-v0``: :class:`HallwayEnv` without clutter (the bare loop corridor).

    ## Description

    ``GCGHallway-v0`` with ``config={"clutter": {"count": 0}}``; everything else is as in its card
    (:class:`HallwayEnv`, ``docs/envs/hallway.md``).

    ## Version History

    * v0: the initial version (gcg-nav 0.1.0): ``GCGHallway-v0`` v0 without obstacles.
    """

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return merge_config(super().default_config(), {"clutter": {"count": 0}})
