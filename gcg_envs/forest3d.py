"""GCGForest3D-v0: a simplified quadrotor flying at a fixed altitude through a random forest."""

from __future__ import annotations

import math
from typing import Any, ClassVar

from gcg_envs.config import Param, integer_in, merge_config, real_in, require_at_most
from gcg_envs.hallway3d import Hallway3DBase
from gcg_envs.layout import Layout, generate_forest
from gcg_envs.world3d import Scene

__all__ = ["FOREST_SCHEMA", "Forest3DEnv", "generate_forest"]

ALTITUDE = 1.5  # [m] of the quadrotor's centre
BODY_HEIGHT = 0.2  # [m] of its collision box (frame and propellers)
CAMERA_ABOVE_BODY = 0.05  # [m]
TREE_HEIGHT = 8.0  # [m]
FENCE_HEIGHT = 3.0  # [m]
SKY_GRAY, GROUND_GRAY = 170, 70


#: GCGForest3D-v0's own config keys, ``config["forest"]`` (the base schema does not know them).
FOREST_SCHEMA: dict[str, Param] = {
    "trees": Param(40, "trees", "tree trunks placed at every reset", integer_in(0, 300)),
    "min_diameter": Param(0.3, "m", "thinnest trunk diameter", real_in(0.05, 3.0)),
    "max_diameter": Param(
        0.8, "m", "thickest trunk diameter (>= `min_diameter`)", real_in(0.05, 3.0)
    ),
    "half_size": Param(
        20.0,
        "m",
        "half side of the fenced square forest, centred on the origin",
        real_in(5.0, 100.0),
    ),
    "max_yaw_rate": Param(60.0, "deg/s", "yaw rate at steering action +-1", real_in(1.0, 360.0)),
}


class Forest3DEnv(Hallway3DBase):
    """
    ## Description

    A simplified quadrotor flies at a fixed altitude (1.5 m) through a random forest of tree
    trunks (cylinders 8 m tall), as in the quadrotor experiments of Kahn et al., "Uncertainty-Aware
    Reinforcement Learning for Collision Avoidance" (2017), whose simulator also simplified the
    dynamics. The forest is a square of 40 x 40 m fenced by 3 m walls, with 40 trunks of 0.3-0.8
    m diameter drawn from ``np_random`` at every reset. The quadrotor is a 0.8 x 0.8 x 0.2 m box
    that moves as a unicycle: forward speed and yaw rate are commanded, altitude, roll and pitch
    are held. It sees through the same kind of forward camera as ``GCGHallway3D-v0`` (120 deg,
    ``ER_TINY_RENDERER``, headless). The task is to fly as far as possible without touching a
    trunk or the fence.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: entry 0 is the yaw rate as a fraction of ``max_yaw_rate`` (60
    deg/s), +1 turns left; entry 1 the forward speed, -1 to +1 mapped linearly onto
    ``speed_range`` = [0.5, 3.0] m/s. With ``{"action": {"speed_range": None}}`` the box is
    ``(1,)`` and the speed fixed at ``speed`` (2 m/s). An action outside the space raises
    ``ValueError``.

    ## Observation Space

    As ``GCGHallway3D-v0``: ``Box(0, 255, (36, 64, 4), uint8)``, the last 4 grayscale camera
    frames, oldest first, rendered directly at 36 x 64; sky (gray 170) and ground (gray 70) are
    constant. ``{"observation": {"type": "depth"}}``: the ``rayTestBatch`` distances
    ``Box(0, max_range, (4 * 64,), float32)`` [m].

    ## Rewards

    ``distance_weight * metres flown forward this step - collision_penalty * collision``; by
    default the metres flown.

    ## Starting State

    Uniform in the square at least ``clutter.spawn_clearance`` (4 m) from the fence, with a
    uniform heading, at rest, with no trunk within 4 m. ``reset(seed=s)`` reproduces forest,
    spawn and every later frame exactly.

    ## Episode End

    Termination: a contact point between the quadrotor and a trunk or the fence in
    ``mode="reset"`` (default). In ``mode="lifelong"`` it backs up (1 m/s for 3 s) and goes on.
    Truncation: after ``max_episode_steps`` (1000).

    ## Info

    ``collision`` (bool), ``collision_speed`` [m/s], ``speed`` [m/s], ``distance`` [m] flown this
    episode, ``position`` (x, y) [m], ``heading`` [rad], ``laps`` (float, turns about the forest's
    centre): the keys of every gcg-nav env.

    ## Arguments

    ``gym.make("GCGForest3D-v0", config={...}, render_mode=None | "rgb_array")``: the config keys
    of ``GCGHallway-v0`` (``docs/envs/hallway.md``) with these defaults changed: ``car`` is the
    quadrotor's box (``length`` 0.8, ``width`` 0.8, ``camera_offset`` 0.3; ``wheelbase`` is not
    used), ``action.speed_range`` [0.5, 3.0]; the ``forest`` keys set the trees, the square and
    the yaw rate. There is no hallway clutter: ``clutter.count`` must stay 0 (only
    ``clutter.spawn_clearance`` applies). ``rgb_array`` renders the quadrotor from behind and
    above (640 x 360). Unknown keys and out-of-range values raise ``ValueError``.

    ## Version History

    A change to the dynamics, observation or reward bumps the id (``GCGForest3D-v1``) and adds a
    line here.

    * v0: the initial version (gcg-nav 0.1.0): 40 trunks of 0.3-0.8 m in a fenced 40 x 40 m
      square, a 0.8 x 0.8 x 0.2 m quadrotor at 1.5 m moving as a unicycle (yaw rate +-60 deg/s,
      speed 0.5-3.0 m/s), four stacked 36 x 64 ``ER_TINY_RENDERER`` frames, reward = metres flown,
      termination on contact, truncation after 1000 steps.
    """

    outside_eye: ClassVar[tuple[float, float, float]] = (-6.0, 0.0, 4.0)

    @classmethod
    def config_schema(cls) -> dict[str, Any]:
        return {**super().config_schema(), "forest": FOREST_SCHEMA}

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        overrides = {
            "clutter": {"count": 0},
            "car": {"length": 0.8, "width": 0.8, "wheelbase": 0.8, "camera_offset": 0.3},
            "action": {"speed_range": [0.5, 3.0]},
        }
        return merge_config(super().default_config(), overrides, cls.config_schema())

    def _validate_config(self, config: dict[str, Any]) -> None:
        super()._validate_config(config)
        require_at_most(config, "forest", "min_diameter", "max_diameter")
        if config["clutter"]["count"] != 0:
            raise ValueError(
                f"config['clutter']['count'] = {config['clutter']['count']!r} is not "
                "allowed: GCGForest3D-v0 has no hallway clutter, must be 0 (set "
                "config['forest']['trees'] instead)"
            )

    @property
    def map_half(self) -> float:
        """Half side of the fenced square [m]."""
        return float(self.config["forest"]["half_size"])

    def _scene(self) -> Scene:
        car = self.config["car"]
        return Scene(
            wall_height=FENCE_HEIGHT,
            obstacle_height=TREE_HEIGHT,
            agent_size=(car["length"], car["width"], BODY_HEIGHT),
            agent_z=ALTITUDE,
            camera_offset=car["camera_offset"],
            camera_z=ALTITUDE + BODY_HEIGHT / 2 + CAMERA_ABOVE_BODY,
            upper_gray=SKY_GRAY,
            lower_gray=GROUND_GRAY,
            wall_rgb=(0.75, 0.75, 0.7),
            cylinder_rgb=(0.45, 0.3, 0.2),
        )

    def _build_world(self, layout: Layout) -> None:
        # HallwayBase.reset drew a hallway layout; with clutter.count = 0 that is only a spawn
        # draw. The forest replaces it, drawn from the same np_random.
        forest = self.config["forest"]
        self.layout = generate_forest(
            self.np_random,
            trees=forest["trees"],
            min_diameter=forest["min_diameter"],
            max_diameter=forest["max_diameter"],
            half_size=forest["half_size"],
            spawn_clearance=self.config["clutter"]["spawn_clearance"],
        )
        super()._build_world(self.layout)

    def _yaw_rate(self, speed: float, steering: float) -> float:
        fraction = steering / math.radians(self.config["max_steering"])
        return fraction * math.radians(self.config["forest"]["max_yaw_rate"])
