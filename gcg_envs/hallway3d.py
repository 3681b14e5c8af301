"""GCGHallway3D-v0: the cluttered hallway of GCGHallway-v0 in pybullet, seen by a car's camera."""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar

import numpy as np

from gcg_envs.hallway import HallwayBase
from gcg_envs.layout import OUTER_HALF, Layout
from gcg_envs.world3d import BulletWorld, Camera, Scene

__all__ = ["Hallway3DBase", "Hallway3DEnv"]

CAR_HEIGHT = 0.5  # [m] of the car body
CAR_CLEARANCE = 0.05  # [m] between the floor and the car body
CAMERA_ABOVE_ROOF = 0.05  # [m]
WALL_HEIGHT = 3.0  # [m]
OBSTACLE_HEIGHT = 1.0  # [m] of the clutter's boxes and cylinders
CEILING_GRAY, FLOOR_GRAY = 30, 90  # as the 2D camera's


class Hallway3DBase(HallwayBase):
    """What the 3D envs add to :class:`~gcg_envs.hallway.HallwayBase`: a :class:`BulletWorld`,
    the camera / ``rayTestBatch`` frames and an outside view as the ``rgb_array`` render.

    A subclass supplies :meth:`_scene`; a vehicle that is no kinematic bicycle overrides
    :meth:`~gcg_envs.hallway.HallwayBase._yaw_rate`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}  # noqa: RUF012 - as HallwayBase
    #: Where the ``rgb_array`` view looks from, in the agent's frame (back, left, up) [m].
    outside_eye: ClassVar[tuple[float, float, float]] = (-7.0, 0.0, 5.0)
    outside_size: ClassVar[tuple[int, int]] = (640, 360)  # [px] width, height

    def __init__(
        self, config: dict[str, Any] | None = None, render_mode: str | None = None
    ) -> None:
        super().__init__(config, render_mode)
        obs = self.config["observation"]
        camera = Camera(obs["width"], obs["height"], obs["fov"], obs["max_range"])
        self._world: BulletWorld = BulletWorld(
            self._scene(), camera, self.config["max_substep_distance"]
        )

    @abstractmethod
    def _scene(self) -> Scene:
        """Geometry and looks of the world."""

    # ---- backend hooks -------------------------------------------------------------------
    def _build_world(self, layout: Layout) -> None:
        self._world.build(layout)

    def _frame(self) -> np.ndarray:
        if self.observation_type.kind == "depth":
            return self._world.depth()
        return self._world.image()

    def camera_pose(self) -> tuple[tuple[float, float, float], float]:
        """Camera position (x, y, z) [m] and heading [rad] in the world frame."""
        return self._world.camera_pose()

    # ---- rendering -----------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """``rgb_array``: the world seen from behind and above the agent, (360, 640, 3) uint8."""
        if self.render_mode is None or self.layout is None:
            return super().render()  # warns, or raises ResetNeeded, as the 2D env does
        width, height = self.outside_size
        return self._world.outside_view(width, height, self.outside_eye)

    def close(self) -> None:
        self._world.close()
        super().close()


class Hallway3DEnv(Hallway3DBase):
    """
    ## Description

    The cluttered hallway of ``GCGHallway-v0`` (Kahn et al., "Self-supervised Deep Reinforcement
    Learning with Generalized Computation Graphs for Robot Navigation", ICRA 2018) built in
    pybullet: the same layout generator and seed give the same hallway as the 2D env, a square
    loop corridor 5 m wide with a 40 m centreline side, walls 3 m tall and 21 random obstacles
    (boxes and cylinders of 0.3-1.0 m, 1 m tall). A car drives at a fixed speed and sees the world
    through a camera on its roof with a 120 deg field of view, rendered by pybullet's
    ``ER_TINY_RENDERER`` (headless, ``DIRECT`` mode). The task is to drive as far as possible
    without colliding. The car is a 2.0 x 1.2 x 0.5 m box steered as a kinematic bicycle (its
    velocity is set at every physics sub-step); Bullet resolves its contacts.

    ## Action Space

    As ``GCGHallway-v0``: ``Box(-1, 1, (1,), float32)``, steering as a fraction of 30 deg, +1
    turns left; ``{"action": {"speed_range": [min, max]}}`` adds a speed command (``(2,)``);
    ``{"action": {"type": "discrete"}}`` gives ``Discrete(3)``. An action outside the space raises
    ``ValueError``.

    ## Observation Space

    ``Box(0, 255, (36, 64, 4), uint8)``: the last 4 grayscale camera frames, oldest first, in the
    channel axis. Each frame is rendered directly at 36 x 64 (not rendered larger and shrunk),
    flat-shaded; ceiling (gray 30) and floor (gray 90) are constant, as in the 2D env, and so is
    anything beyond ``max_range`` (30 m, the far plane). ``{"observation": {"type": "depth"}}``
    gives distances along the 64 pixel-column rays from ``rayTestBatch`` instead:
    ``Box(0, max_range, (4 * 64,), float32)`` [m].

    ## Rewards

    ``distance_weight * metres driven forward this step - collision_penalty * collision``; by
    default the metres driven (0.5 per step at 2 m/s).

    ## Starting State

    As ``GCGHallway-v0``: the layout's spawn pose, on the centreline of a straight, heading
    counter-clockwise, at rest, with no obstacle within 4 m. ``reset(seed=s)`` rebuilds the
    simulation from scratch and reproduces layout, spawn and every later frame exactly.

    ## Episode End

    Termination: a contact point between the car and a wall or obstacle in ``mode="reset"``
    (default). In ``mode="lifelong"`` the car backs up (1 m/s for 3 s) and goes on. Truncation:
    after ``max_episode_steps`` (1000).

    ## Info

    ``collision`` (bool), ``collision_speed`` [m/s], ``speed`` [m/s], ``distance`` [m],
    ``position`` (x, y) [m], ``heading`` [rad], ``laps`` (float): the keys of every gcg-nav env.

    ## Arguments

    ``gym.make("GCGHallway3D-v0", config={...}, render_mode=None | "rgb_array")``: the config keys
    of ``GCGHallway-v0`` (``docs/envs/hallway.md``); ``rgb_array`` renders the car and hallway from
    behind and above (640 x 360). Unknown keys and out-of-range values raise ``ValueError``.

    ## Version History

    A change to the dynamics, observation or reward bumps the id (``GCGHallway3D-v1``) and adds a
    line here.

    * v0: the initial version (gcg-nav 0.1.0): the layouts of ``GCGHallway-v0`` in pybullet 3.2,
      walls 3 m and obstacles 1 m tall, a 2.0 x 1.2 x 0.5 m kinematic-bicycle car at 2 m/s, four
      stacked 36 x 64 ``ER_TINY_RENDERER`` frames, reward, episode end and info as
      ``GCGHallway-v0`` v0.
    """

    map_half = OUTER_HALF  # [m] the map is the square |x|, |y| < map_half

    def _scene(self) -> Scene:
        car = self.config["car"]
        return Scene(
            wall_height=WALL_HEIGHT,
            obstacle_height=OBSTACLE_HEIGHT,
            agent_size=(car["length"], car["width"], CAR_HEIGHT),
            agent_z=CAR_CLEARANCE + CAR_HEIGHT / 2,
            camera_offset=car["camera_offset"],
            camera_z=CAR_CLEARANCE + CAR_HEIGHT + CAMERA_ABOVE_ROOF,
            upper_gray=CEILING_GRAY,
            lower_gray=FLOOR_GRAY,
        )
