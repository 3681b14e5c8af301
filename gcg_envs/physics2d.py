"""pymunk world of the 2D hallway: the static layout and one car driven by a kinematic bicycle.

The car is a dynamic pymunk box whose velocity is set at every physics sub-step by
:class:`~gcg_envs.kinematics.KinematicWorld` (the bicycle model's yaw rate comes from the env), so
pymunk detects and resolves its contacts with walls and obstacles. Sub-steps are short enough
(``max_substep_distance``, a fraction of the car's size) that nothing can tunnel through a wall at
any allowed speed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pymunk

from gcg_envs.kinematics import KinematicWorld
from gcg_envs.layout import Layout

__all__ = ["CAR", "OBSTACLE", "WALL", "CarWorld"]

# Body property accessors, bound once: calling them directly skips pymunk's per-attribute
# ``__setattr__`` hook, which costs more than the physics of a sub-step here. (Read from the class
# dict: type checkers see ``Body.angle`` as an overloaded function, not the property it is.)
_BODY = vars(pymunk.Body)
_get_angle = _BODY["angle"].fget
_set_velocity = _BODY["velocity"].fset
_set_angular_velocity = _BODY["angular_velocity"].fset

# pymunk collision types
CAR, WALL, OBSTACLE = 1, 2, 3
_CAR_CATEGORY = 0b10  # shape-filter category of the car, so ray queries can exclude it


class CarWorld(KinematicWorld):
    """A pymunk space holding the car and the static geometry of one layout at a time.

    The space and its shapes live as long as the env: :meth:`set_layout` moves pooled obstacle
    shapes into place (and adds or removes shapes only when the counts change), which is far
    cheaper than building a new space at every reset.

    :param length: car length [m].
    :param width: car width [m].
    :param max_substep_distance: longest move per physics sub-step [m].
    """

    #: Filter that lets a query see everything but the car.
    query_filter = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ _CAR_CATEGORY)

    def __init__(self, length: float, width: float, max_substep_distance: float) -> None:
        super().__init__(max_substep_distance)
        self.space = space = pymunk.Space()
        space.collision_slop = 0.005  # [m] default 0.1 is far too loose at this scale
        self._car_size = (length, width)
        self.body, self.car_shape = self._new_car()
        space.on_collision(CAR, None, pre_solve=self._on_contact)
        self._contact = False
        self._pose = (0.0, 0.0, 0.0)
        self._walls: list[pymunk.Segment] = []
        self._wall_data: np.ndarray = np.zeros((0, 4))
        self._circles: list[pymunk.Circle] = []
        self._boxes: list[pymunk.Poly] = []

    def _new_car(self) -> tuple[pymunk.Body, pymunk.Poly]:
        """A new car body and shape in the space.

        A new body, not the old one moved: after a collision Chipmunk leaves the penetration
        correction (the body's bias velocities, not reachable from pymunk) and the contact
        arbiters on the body, and the next step would apply them in the new episode.
        """
        mass = 1.0
        body = pymunk.Body(mass, pymunk.moment_for_box(mass, self._car_size))
        shape = pymunk.Poly.create_box(body, self._car_size)
        shape.collision_type = CAR
        shape.friction = 0.0
        shape.filter = pymunk.ShapeFilter(categories=_CAR_CATEGORY)
        self.space.add(body, shape)
        return body, shape

    def _resize(self, pool: list, n: int, make: Callable[[], pymunk.Shape]) -> None:
        while len(pool) < n:
            shape = make()
            shape.collision_type = OBSTACLE
            shape.friction = 0.0
            self.space.add(shape)
            pool.append(shape)
        while len(pool) > n:
            self.space.remove(pool.pop())

    def set_layout(self, layout: Layout) -> None:
        """Use ``layout``'s walls and obstacles and put the car, at rest, on ``layout.spawn``."""
        static = self.space.static_body
        if self._wall_data is not layout.walls and not np.array_equal(
            self._wall_data, layout.walls
        ):
            if self._walls:
                self.space.remove(*self._walls)
            self._walls = []
            for x0, y0, x1, y1 in layout.walls.tolist():
                wall = pymunk.Segment(static, (x0, y0), (x1, y1), 0.0)
                wall.collision_type = WALL
                wall.friction = 0.0
                self._walls.append(wall)
            self.space.add(*self._walls)
        self._wall_data = layout.walls
        self._resize(self._circles, len(layout.circles), lambda: pymunk.Circle(static, 1.0))
        for circle, (x, y, radius) in zip(self._circles, layout.circles.tolist(), strict=True):
            circle.unsafe_set_radius(radius)
            circle.unsafe_set_offset((x, y))
        square = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        self._resize(self._boxes, len(layout.boxes), lambda: pymunk.Poly(static, square))
        for box, corners in zip(self._boxes, layout.box_corners.tolist(), strict=True):
            box.unsafe_set_vertices(corners)
        self.space.reindex_static()
        self.space.remove(self.body, self.car_shape)
        self.body, self.car_shape = self._new_car()
        x, y, heading = layout.spawn.tolist()
        self.body.position = (x, y)
        self.body.angle = heading
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(self.body)
        self._read_pose()

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._contact = True

    @property
    def pose(self) -> tuple[float, float, float]:
        """Car centre x, y [m] and heading [rad] (unwrapped: it counts whole turns)."""
        return self._pose

    def _read_pose(self) -> None:
        x, y = self.body.position
        self._pose = (x, y, self.body.angle)

    # ---- KinematicWorld hooks ---------------------------------------------------------------
    def _heading(self) -> float:
        return _get_angle(self.body)

    def _advance(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        self._contact = False  # set again by _on_contact during this step
        _set_velocity(self.body, (vx, vy))
        _set_angular_velocity(self.body, yaw_rate)
        self.space.step(dt)

    def _in_contact(self) -> bool:
        return self._contact

    def _halt(self) -> None:
        _set_velocity(self.body, (0.0, 0.0))
        _set_angular_velocity(self.body, 0.0)
        self._read_pose()
