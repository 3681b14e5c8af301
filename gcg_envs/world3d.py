"""pybullet world of the 3D envs: a layout as static bodies, one box agent and its camera.

A :class:`~gcg_envs.layout.Layout` (the same data the 2D backend consumes) becomes static pybullet
bodies: every wall segment a thick box on its solid side, so that the free faces lie exactly on
the 2D segments, and the clutter's boxes and circles boxes and cylinders. The agent is a dynamic
box without gravity whose velocity is set at every physics sub-step by
:class:`~gcg_envs.kinematics.KinematicWorld` (a kinematic bicycle for the car, a unicycle for the
quadrotor); Bullet resolves its contacts, and a contact point with
negative distance between the agent and anything else is a collision.

Rendering is most of the cost of a step, so the camera sees minimal meshes: one mesh for all wall
faces (one quad each), one per obstacle kind, back faces culled by ``ER_TINY_RENDERER``. Floor and
ceiling (or ground and sky) are not drawn: pixels where nothing was drawn get the floor gray below
the horizon and the ceiling gray above it, which is what a flat-shaded floor and ceiling show to a
camera that never pitches.

Everything runs in ``pybullet.DIRECT`` mode: no GUI, no display, no GPU. Every reset builds a
fresh simulation (``resetSimulation``), so no solver or contact state survives an episode.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

try:
    import pybullet as pb
except ImportError as error:
    raise ImportError(
        "the 3D envs (GCGHallway3D-v0, GCGForest3D-v0) need pybullet, which the 3d extra "
        'installs: pip install "gcg-nav[3d]"'
    ) from error

from gcg_envs.kinematics import KinematicWorld
from gcg_envs.layout import Layout, box_corners
from gcg_envs.raycast import ray_angles

__all__ = ["BulletWorld", "Camera", "Scene", "free_side_normals"]

WALL_THICKNESS = 1.0  # [m] of the collision boxes behind each wall face
CYLINDER_SIDES = 12  # faces of the visual prism of a cylinder
MAX_COMPOUND = 16  # children pybullet keeps of one createCollisionShapeArray (it drops more)
_LUMA = np.array([77, 150, 29], dtype=np.uint16)  # ITU-R 601 weights * 256
_LIGHT = {  # flat shading: colour * (ambient + diffuse * max(0, n . l)), no shadows
    "lightDirection": (0.4, 0.7, 1.0),  # towards the light, world frame
    "lightColor": (1.0, 1.0, 1.0),
    "lightAmbientCoeff": 0.6,
    "lightDiffuseCoeff": 0.4,
    "lightSpecularCoeff": 0.0,
    "shadow": 0,
}
_FLOOR_RGB = (0.55, 0.55, 0.5)  # outside views only
_AGENT_RGB = (0.8, 0.15, 0.15)  # outside views only


@dataclass(frozen=True)
class Scene:
    """Geometry and looks of one kind of 3D world.

    :param wall_height: height of the wall faces [m].
    :param obstacle_height: height of the boxes and cylinders of the layout [m].
    :param agent_size: agent box length, width, height [m].
    :param agent_z: height of the agent's centre above the floor [m] (fixed: planar motion).
    :param camera_offset: camera position ahead of the agent centre [m].
    :param camera_z: camera height [m]; above the agent's top, so the agent is never in view.
    :param upper_gray: gray level where nothing is drawn above the horizon (ceiling / sky).
    :param lower_gray: gray level where nothing is drawn below the horizon (floor / ground).
    :param wall_rgb: wall colour, channels in [0, 1]; ``box_rgb`` and ``cylinder_rgb`` alike.
    """

    wall_height: float
    obstacle_height: float
    agent_size: tuple[float, float, float]
    agent_z: float
    camera_offset: float
    camera_z: float
    upper_gray: int
    lower_gray: int
    wall_rgb: tuple[float, float, float] = (0.85, 0.85, 0.82)
    box_rgb: tuple[float, float, float] = (0.25, 0.35, 0.7)
    cylinder_rgb: tuple[float, float, float] = (0.7, 0.35, 0.25)


@dataclass(frozen=True)
class Camera:
    """A horizontal pinhole camera looking along the agent's heading.

    :param width: image width [px] (= rays of the depth scan).
    :param height: image height [px].
    :param fov: horizontal field of view [deg].
    :param max_range: far plane and ray length [m].
    """

    width: int
    height: int
    fov: float
    max_range: float

    @property
    def vertical_fov(self) -> float:
        """Vertical field of view [deg] for square pixels."""
        half = math.tan(math.radians(self.fov) / 2) * self.height / self.width
        return math.degrees(2 * math.atan(half))


def _in_free_space(walls: np.ndarray, x: float, y: float) -> bool:
    """Even-odd rule: a point inside an odd number of closed wall loops is free space."""
    x0, y0, x1, y1 = walls.T
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return bool(np.count_nonzero(crosses & (x_cross > x)) % 2)


def free_side_normals(walls: np.ndarray) -> np.ndarray:
    """Unit normals (n, 2) of closed loops of wall segments (n, 4), pointing to the free side."""
    d = walls[:, 2:] - walls[:, :2]
    normals = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    middles = (walls[:, :2] + walls[:, 2:]) / 2
    for i in range(len(walls)):
        if not _in_free_space(walls, *(middles[i] + 1e-3 * normals[i])):
            normals[i] = -normals[i]
    return normals


def _vertical_quads(
    a: np.ndarray, b: np.ndarray, z0: float, z1: float
) -> tuple[np.ndarray, np.ndarray]:
    """Quads (q, 4, 3) from edges a -> b (q, 2) between heights z0 < z1 [m], facing the right of
    the edge direction, and their unit normals (q, 3)."""
    d = b - a
    normals = np.stack([d[:, 1], -d[:, 0], np.zeros(len(d))], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    z = np.array([z0, z0, z1, z1])
    xy = np.stack([a, b, b, a], axis=1)
    corners = np.concatenate([xy, np.broadcast_to(z[None, :, None], (len(d), 4, 1))], axis=2)
    return corners, normals


def _quad_triangles(q: int) -> np.ndarray:
    """Triangles (2q, 3) of q quads stored as 4 consecutive vertices each."""
    return (4 * np.arange(q)[:, None] + np.array([0, 1, 2, 0, 2, 3])).reshape(-1, 3)


def _prisms(rings: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-top prisms over polygons (k, m, 2) counter-clockwise from above, from the floor to
    ``height`` [m]: vertices (v, 3), normals (v, 3), triangles (t, 3)."""
    k, m = rings.shape[:2]
    a, b = rings.reshape(-1, 2), np.roll(rings, -1, axis=1).reshape(-1, 2)
    sides, normals = _vertical_quads(a, b, 0.0, height)
    triangles = [_quad_triangles(k * m)]
    vertices, vertex_normals = [sides.reshape(-1, 3)], [np.repeat(normals, 4, axis=0)]
    # Top caps: a triangle fan over each polygon.
    top = np.concatenate([rings, np.full((k, m, 1), height)], axis=2).reshape(-1, 3)
    start = 4 * k * m + m * np.arange(k)[:, None]
    fan = np.stack([np.zeros(m - 2, int), np.arange(1, m - 1), np.arange(2, m)], axis=1)
    triangles.append((start[:, None, :] + fan[None]).reshape(-1, 3))
    vertices.append(top)
    vertex_normals.append(np.tile([0.0, 0.0, 1.0], (k * m, 1)))
    return np.concatenate(vertices), np.concatenate(vertex_normals), np.concatenate(triangles)


class _MeshLists:
    """The Python lists handed to ``createVisualShape``, refilled in place for every mesh.

    pybullet 3.2.7 keeps a reference to the vertex, normal and index sequences it is given (a
    reference-count leak: they are never freed, about 120 KB per reset of the hallway). Reusing
    the same list objects turns that into counts on objects that live anyway.
    """

    def __init__(self) -> None:
        self._vertex_rows: list[list[float]] = []
        self._normal_rows: list[list[float]] = []
        self._vertices: list[list[float]] = []
        self._normals: list[list[float]] = []
        self._indices: list[int] = []

    def fill(
        self, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray
    ) -> tuple[list[list[float]], list[list[float]], list[int]]:
        """The persistent lists holding vertices (n, 3), normals (n, 3) and triangles (t, 3)."""
        n = len(vertices)
        for rows in (self._vertex_rows, self._normal_rows):
            rows.extend([0.0, 0.0, 0.0] for _ in range(n - len(rows)))
        for rows, target, values in (
            (self._vertex_rows, self._vertices, vertices),
            (self._normal_rows, self._normals, normals),
        ):
            for row, value in zip(rows, values.tolist(), strict=False):
                row[:] = value
            target[:] = rows[:n]
        self._indices[:] = triangles.reshape(-1).tolist()
        return self._vertices, self._normals, self._indices


def _rgba(rgb: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """An opaque colour, one tuple object per colour (pybullet keeps references, see
    :class:`_MeshLists`)."""
    return _RGBA.setdefault(rgb, (*rgb, 1.0))


_RGBA: dict[tuple[float, float, float], tuple[float, float, float, float]] = {}
_NOTHING = ([[0.0, 0.0, 0.0]] * 3, [0, 1, 2])  # one degenerate triangle


def _quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


class BulletWorld(KinematicWorld):
    """One pybullet ``DIRECT`` client holding one layout and the agent at a time.

    :param scene: geometry and looks.
    :param camera: the agent's camera.
    :param max_substep_distance: longest move of the agent per physics sub-step [m].
    """

    def __init__(self, scene: Scene, camera: Camera, max_substep_distance: float) -> None:
        super().__init__(max_substep_distance)
        self.scene, self.camera = scene, camera
        self.client = pb.connect(pb.DIRECT)
        # Disconnect when the world is garbage-collected, also without close() (pybullet allows
        # a limited number of clients per process).
        self._disconnect = weakref.finalize(self, pb.disconnect, physicsClientId=self.client)
        self.agent = -1
        self.static_bodies: list[int] = []  # bodies that the agent collides with
        self._mesh_lists = _MeshLists()
        self._pose = (0.0, 0.0, 0.0)
        self._time_step = 0.0
        self._projection = pb.computeProjectionMatrixFOV(
            camera.vertical_fov, camera.width / camera.height, 0.05, camera.max_range
        )
        rows = np.arange(camera.height)[:, None] < camera.height / 2
        self._background = np.where(rows, scene.upper_gray, scene.lower_gray).astype(np.uint8)
        self._background = np.ascontiguousarray(
            np.broadcast_to(self._background, (camera.height, camera.width))
        )
        angles = ray_angles(camera.width, camera.fov)  # [rad] left to right, as the image
        self._ray_local = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        self._ray_from = np.empty((camera.width, 3))
        self._ray_to = np.empty((camera.width, 3))
        self._ray_from[:, 2] = self._ray_to[:, 2] = scene.camera_z

    # ---- building -------------------------------------------------------------------------
    def _body(self, collision: int, visual: int, mass: float = 0.0, **kwargs: object) -> int:
        return pb.createMultiBody(mass, collision, visual, physicsClientId=self.client, **kwargs)

    def _visual_mesh(
        self, mesh: tuple[np.ndarray, np.ndarray, np.ndarray], rgb: tuple[float, float, float]
    ) -> int:
        vertices, normals, triangles = self._mesh_lists.fill(*mesh)
        return pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=vertices,
            normals=normals,
            indices=triangles,
            rgbaColor=_rgba(rgb),
            physicsClientId=self.client,
        )

    def _invisible(self) -> int:
        """A visual shape that draws nothing: without one, the TinyRenderer draws a body's
        collision shapes (the camera would see the car's roof)."""
        return pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=_NOTHING[0],
            indices=_NOTHING[1],
            physicsClientId=self.client,
        )

    def _static_boxes(self, boxes: np.ndarray, height: float) -> list[tuple]:
        """Collision entries of boxes (k, 5) as in the layout, from the floor to ``height``."""
        return [
            (pb.GEOM_BOX, 0.0, (hx, hy, height / 2), 0.0, (x, y, height / 2), _quaternion(a))
            for x, y, hx, hy, a in boxes.tolist()
        ]

    def _static(self, entries: list[tuple], visual: int) -> None:
        """Static bodies for collision entries (kind, radius, half extents, length, position,
        orientation), at most :data:`MAX_COMPOUND` per compound shape; the first gets
        ``visual``."""
        for start in range(0, len(entries), MAX_COMPOUND):
            chunk = entries[start : start + MAX_COMPOUND]
            kinds, radii, halves, lengths, positions, orientations = zip(*chunk, strict=True)
            shape = pb.createCollisionShapeArray(
                list(kinds),
                radii=list(radii),
                halfExtents=list(halves),
                lengths=list(lengths),
                collisionFramePositions=list(positions),
                collisionFrameOrientations=list(orientations),
                physicsClientId=self.client,
            )
            self.static_bodies.append(
                self._body(shape, visual if start == 0 else self._invisible())
            )

    def _build_walls(self, walls: np.ndarray) -> None:
        """Collision: a thick box behind each wall face; an end is lengthened by the thickness
        where that corner lies in solid space, so that outer corners are closed. Visual: the free
        faces and the box tops (the tops only show in outside views)."""
        height, t = self.scene.wall_height, WALL_THICKNESS
        normals = free_side_normals(walls)
        boxes = []
        for (x0, y0, x1, y1), (nx, ny) in zip(walls.tolist(), normals.tolist(), strict=True):
            length = math.hypot(x1 - x0, y1 - y0)
            ux, uy = (x1 - x0) / length, (y1 - y0) / length
            ends = []
            for sign, (ex, ey) in ((-1.0, (x0, y0)), (1.0, (x1, y1))):
                px, py = ex + sign * ux * t / 2 - nx * t / 2, ey + sign * uy * t / 2 - ny * t / 2
                ends.append(0.0 if _in_free_space(walls, px, py) else t)
            shift = (ends[1] - ends[0]) / 2
            cx = (x0 + x1) / 2 - nx * t / 2 + ux * shift
            cy = (y0 + y1) / 2 - ny * t / 2 + uy * shift
            boxes.append((cx, cy, (length + ends[0] + ends[1]) / 2, t / 2, math.atan2(uy, ux)))
        boxes_array = np.array(boxes)
        # Faces: a -> b with the free side on the right, as _vertical_quads wants.
        a, b = walls[:, :2].copy(), walls[:, 2:].copy()
        d = b - a
        flip = d[:, 1] * normals[:, 0] - d[:, 0] * normals[:, 1] < 0
        a[flip], b[flip] = walls[flip, 2:], walls[flip, :2]
        faces, face_normals = _vertical_quads(a, b, 0.0, height)
        corners = box_corners(boxes_array)
        tops = np.concatenate([corners, np.full((*corners.shape[:2], 1), height)], axis=2)
        quads = np.concatenate([faces, tops])
        quad_normals = np.concatenate([face_normals, np.tile([0.0, 0.0, 1.0], (len(tops), 1))])
        mesh = (
            quads.reshape(-1, 3),
            np.repeat(quad_normals, 4, axis=0),
            _quad_triangles(len(quads)),
        )
        self._static(
            self._static_boxes(boxes_array, height), self._visual_mesh(mesh, self.scene.wall_rgb)
        )

    def _build_obstacles(self, layout: Layout) -> None:
        scene, h = self.scene, self.scene.obstacle_height
        entries = self._static_boxes(layout.boxes, h)
        entries += [
            (pb.GEOM_CYLINDER, r, (0.0, 0.0, 0.0), h, (x, y, h / 2), (0.0, 0.0, 0.0, 1.0))
            for x, y, r in layout.circles.tolist()
        ]
        if entries:
            self._static(entries, self._invisible())
        if len(layout.boxes):
            mesh = _prisms(layout.box_corners, h)
            self._body(-1, self._visual_mesh(mesh, scene.box_rgb))
        if len(layout.circles):
            theta = np.linspace(0.0, 2 * np.pi, CYLINDER_SIDES, endpoint=False)
            unit = np.stack([np.cos(theta), np.sin(theta)], axis=1)
            circles = layout.circles
            rings = circles[:, None, :2] + circles[:, None, 2:3] * unit[None]
            self._body(-1, self._visual_mesh(_prisms(rings, h), scene.cylinder_rgb))

    def build(self, layout: Layout) -> None:
        """A fresh simulation with ``layout``'s walls and obstacles and the agent, at rest, on
        ``layout.spawn``."""
        client, scene = self.client, self.scene
        pb.resetSimulation(physicsClientId=client)
        pb.setGravity(0.0, 0.0, 0.0, physicsClientId=client)
        pb.setPhysicsEngineParameter(
            deterministicOverlappingPairs=1, numSolverIterations=10, physicsClientId=client
        )
        self._time_step = 0.0
        self.static_bodies = []
        self._build_walls(layout.walls)
        self._build_obstacles(layout)
        length, width, height = scene.agent_size
        shape = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=(length / 2, width / 2, height / 2), physicsClientId=client
        )
        x, y, heading = layout.spawn.tolist()
        self.agent = self._body(
            shape,
            self._invisible(),
            mass=1.0,
            basePosition=(x, y, scene.agent_z),
            baseOrientation=_quaternion(heading),
        )
        # Frictionless, and (almost) no roll or pitch from off-centre contacts. (A multibody:
        # on a maximal-coordinates body pybullet 3.2 zeroes the mass when setting the inertia.)
        pb.changeDynamics(
            self.agent,
            -1,
            lateralFriction=0.0,
            restitution=0.0,
            linearDamping=0.0,
            angularDamping=0.0,
            localInertiaDiagonal=(1e6, 1e6, (length**2 + width**2) / 12),
            physicsClientId=client,
        )
        self._pose = (x, y, heading)

    # ---- driving --------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        """Agent centre x, y [m] and heading [rad] in (-pi, pi]."""
        return self._pose

    def _read_pose(self) -> None:
        """Read the pose; put the agent back on its plane if contacts tilted or lifted it."""
        (x, y, z), (qx, qy, qz, qw) = pb.getBasePositionAndOrientation(
            self.agent, physicsClientId=self.client
        )
        heading = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        if abs(qx) > 1e-9 or abs(qy) > 1e-9 or abs(z - self.scene.agent_z) > 1e-9:
            pb.resetBasePositionAndOrientation(
                self.agent,
                (x, y, self.scene.agent_z),
                _quaternion(heading),
                physicsClientId=self.client,
            )
        self._pose = (x, y, heading)

    # ---- KinematicWorld hooks ---------------------------------------------------------------
    def _heading(self) -> float:
        return self._pose[2]

    def _advance(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        client = self.client
        if dt != self._time_step:
            pb.setTimeStep(dt, physicsClientId=client)
            self._time_step = dt
        pb.resetBaseVelocity(
            self.agent, (vx, vy, 0.0), (0.0, 0.0, yaw_rate), physicsClientId=client
        )
        pb.stepSimulation(physicsClientId=client)
        self._read_pose()

    def _in_contact(self) -> bool:
        pb.performCollisionDetection(physicsClientId=self.client)
        points = pb.getContactPoints(bodyA=self.agent, physicsClientId=self.client)
        return any(point[8] < 0.0 for point in points)

    def _halt(self) -> None:
        pb.resetBaseVelocity(
            self.agent, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=self.client
        )

    # ---- sensing --------------------------------------------------------------------------
    def camera_pose(self) -> tuple[tuple[float, float, float], float]:
        """Camera position (x, y, z) [m] and heading [rad] in the world frame."""
        x, y, heading = self._pose
        c, s = math.cos(heading), math.sin(heading)
        offset = self.scene.camera_offset
        return (x + offset * c, y + offset * s, self.scene.camera_z), heading

    def _render(self, width: int, height: int, view: list[float], projection: list[float]):
        return pb.getCameraImage(
            width,
            height,
            view,
            projection,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
            **_LIGHT,
        )

    def image(self) -> np.ndarray:
        """The camera's grayscale image (height, width) uint8."""
        (x, y, z), heading = self.camera_pose()
        target = (x + math.cos(heading), y + math.sin(heading), z)
        view = pb.computeViewMatrix((x, y, z), target, (0.0, 0.0, 1.0))
        cam = self.camera
        _, _, rgba, depth, _ = self._render(cam.width, cam.height, view, self._projection)
        gray = (rgba[..., :3] @ _LUMA >> 8).astype(np.uint8)
        return np.where(depth < 1.0, gray, self._background)

    def depth(self) -> np.ndarray:
        """Distances (width,) float32 [m] along the camera's rays (``rayTestBatch``), in
        [0, max_range]; a ray that hits nothing reads ``max_range``."""
        (x, y, _), heading = self.camera_pose()
        c, s = math.cos(heading), math.sin(heading)
        local = self._ray_local
        r = self.camera.max_range
        self._ray_from[:, 0], self._ray_from[:, 1] = x, y
        self._ray_to[:, 0] = x + r * (c * local[:, 0] - s * local[:, 1])
        self._ray_to[:, 1] = y + r * (s * local[:, 0] + c * local[:, 1])
        hits = pb.rayTestBatch(self._ray_from, self._ray_to, physicsClientId=self.client)
        return np.array([hit[2] for hit in hits], dtype=np.float32) * np.float32(r)

    def outside_view(
        self, width: int, height: int, eye: tuple[float, float, float], fov: float = 60.0
    ) -> np.ndarray:
        """An RGB picture (height, width, 3) uint8 of the world and the agent from ``eye`` (x, y,
        z in the agent's frame: forward, left, up [m]) looking at the agent.

        The floor and the agent's box are drawn for this picture only (visual-only bodies,
        removed again, so physics and camera frames are unaffected).
        """
        client, scene = self.client, self.scene
        x, y, heading = self._pose
        c, s = math.cos(heading), math.sin(heading)
        extent = 200.0  # [m] half side of the floor
        floor = np.array(
            [[[-extent, -extent], [extent, -extent], [extent, extent], [-extent, extent]]]
        )
        length, width_m, h = scene.agent_size
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * (length / 2, width_m / 2)
        rotation = np.array([[c, s], [-s, c]])
        agent = (corners @ rotation + (x, y))[None]
        bottom = scene.agent_z - h / 2
        added = [
            self._body(
                -1, self._visual_mesh(_prisms(floor, 0.01), _FLOOR_RGB), basePosition=(0, 0, -0.01)
            ),
            self._body(
                -1,
                self._visual_mesh(_prisms(agent, h), _AGENT_RGB),
                basePosition=(0.0, 0.0, bottom),
            ),
        ]
        ex, ey, ez = eye
        position = (x + c * ex - s * ey, y + s * ex + c * ey, scene.agent_z + ez)
        view = pb.computeViewMatrix(position, (x, y, scene.agent_z), (0.0, 0.0, 1.0))
        projection = pb.computeProjectionMatrixFOV(fov, width / height, 0.1, 300.0)
        _, _, rgba, _, _ = self._render(width, height, view, projection)
        for body in added:
            pb.removeBody(body, physicsClientId=client)
        return np.ascontiguousarray(np.asarray(rgba)[..., :3])

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        self._disconnect()
