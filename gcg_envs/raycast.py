"""Batched ray casting against a static :class:`~gcg_envs.layout.Layout` and the camera image.

All rays of a step are cast in one compiled call (numba) against every wall segment, box edge and
circle of the layout, instead of one pymunk query per ray from Python (which caps near 350k
rays/s here). The distances equal pymunk's ``Space.segment_query_first`` on the same geometry
(tested to 1e-6 m). The camera image is drawn from the scan in a second compiled call.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gcg_envs.layout import Layout

__all__ = ["CameraRenderer", "RayCaster", "ray_angles"]


def ray_angles(width: int, fov_deg: float) -> np.ndarray:
    """Ray directions relative to the heading, shape (width,) [rad], left (+) to right (-).

    The rays pass through the centres of ``width`` equal pixel columns of a pinhole camera, so
    the first ray looks left and the image reads left to right as a photograph does.
    """
    half = math.tan(math.radians(fov_deg) / 2)
    columns = (np.arange(width) + 0.5) / width * 2 - 1  # (-1, 1) left to right
    return -np.arctan(columns * half)


@numba.njit(cache=True, nogil=True, inline="always")
def _segment_hit(
    ax: float, ay: float, a_cross_e: float, ex: float, ey: float, dx: float, dy: float, best: float
) -> float:  # pragma: no cover - compiled
    """Ray O + t D against segment P + u E, u in [0, 1], with A = P - O; returns min(t, best).

    t = (A x E) / (D x E) and u = (A x D) / (D x E); the sign tests avoid dividing for misses.
    """
    den = dx * ey - dy * ex
    a_cross_d = ax * dy - ay * dx
    if den > 0.0:
        if a_cross_e < 0.0 or a_cross_d < 0.0 or a_cross_d > den or a_cross_e >= best * den:
            return best
    elif den < 0.0:
        if a_cross_e > 0.0 or a_cross_d > 0.0 or a_cross_d < den or a_cross_e <= best * den:
            return best
    else:
        return best
    return a_cross_e / den


@numba.njit(cache=True, nogil=True)
def _cast(
    origin: np.ndarray,
    directions: np.ndarray,
    walls: np.ndarray,
    box_corners: np.ndarray,
    boxes: np.ndarray,
    circles: np.ndarray,
    distance: np.ndarray,
    hit_obstacle: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Fill ``distance`` (W,) and ``hit_obstacle`` (W,) for rays from ``origin`` (4,) = (x, y,
    heading, max_range).

    ``directions`` (W, 2) holds the rays' unit vectors in the camera frame (cos, sin of the angle
    to the heading); walls (n, 4) hold P, E; box corners (k, 4, 2), boxes (k, 5) and circles
    (c, 3) are as in :class:`~gcg_envs.layout.Layout`.
    """
    ox, oy, max_range = origin[0], origin[1], origin[3]
    ch, sh = math.cos(origin[2]), math.sin(origin[2])
    n_walls, n_boxes, n_circles = walls.shape[0], boxes.shape[0], circles.shape[0]
    # Per-primitive terms that depend on the origin only, hoisted out of the ray loop.
    wall_a = np.empty((n_walls, 3))
    for j in range(n_walls):
        ax, ay = walls[j, 0] - ox, walls[j, 1] - oy
        wall_a[j, 0], wall_a[j, 1] = ax, ay
        wall_a[j, 2] = ax * walls[j, 3] - ay * walls[j, 2]
    edge = np.empty((n_boxes, 4, 5))  # A = P - O, A x E, E of each box edge
    box_q = np.empty((n_boxes, 3))  # centre - origin, and |q|^2 - R^2 of the bounding circle
    for k in range(n_boxes):
        qx, qy = boxes[k, 0] - ox, boxes[k, 1] - oy
        box_q[k, 0], box_q[k, 1] = qx, qy
        r2 = (boxes[k, 2] * boxes[k, 2] + boxes[k, 3] * boxes[k, 3]) * (1.0 + 1e-9)
        box_q[k, 2] = qx * qx + qy * qy - r2
        for m in range(4):
            ax, ay = box_corners[k, m, 0] - ox, box_corners[k, m, 1] - oy
            ex = box_corners[k, (m + 1) % 4, 0] - box_corners[k, m, 0]
            ey = box_corners[k, (m + 1) % 4, 1] - box_corners[k, m, 1]
            edge[k, m, 0], edge[k, m, 1], edge[k, m, 2] = ax, ay, ax * ey - ay * ex
            edge[k, m, 3], edge[k, m, 4] = ex, ey
    circle_q = np.empty((n_circles, 3))
    inside_circle = False
    for k in range(n_circles):
        qx, qy = circles[k, 0] - ox, circles[k, 1] - oy
        circle_q[k, 0], circle_q[k, 1] = qx, qy
        circle_q[k, 2] = qx * qx + qy * qy - circles[k, 2] * circles[k, 2]
        inside_circle = inside_circle or circle_q[k, 2] <= 0.0
    for i in range(directions.shape[0]):
        dx = ch * directions[i, 0] - sh * directions[i, 1]
        dy = sh * directions[i, 0] + ch * directions[i, 1]
        wall = max_range
        for j in range(n_walls):
            wall = _segment_hit(
                wall_a[j, 0], wall_a[j, 1], wall_a[j, 2], walls[j, 2], walls[j, 3], dx, dy, wall
            )
        obstacle = 0.0 if inside_circle else wall
        for k in range(n_boxes):
            b = dx * box_q[k, 0] + dy * box_q[k, 1]
            c = box_q[k, 2]
            if c > 0.0 and (b <= 0.0 or b * b < c):  # misses the bounding circle
                continue
            for m in range(4):
                obstacle = _segment_hit(
                    edge[k, m, 0],
                    edge[k, m, 1],
                    edge[k, m, 2],
                    edge[k, m, 3],
                    edge[k, m, 4],
                    dx,
                    dy,
                    obstacle,
                )
        # Circle |O + t D - C| = r:  t = b - sqrt(b^2 - c),  b = D . (C - O),  c = |C - O|^2 - r^2.
        for k in range(n_circles):
            b = dx * circle_q[k, 0] + dy * circle_q[k, 1]
            disc = b * b - circle_q[k, 2]
            if b > 0.0 and disc >= 0.0:
                t = b - math.sqrt(disc)
                if t < obstacle:
                    obstacle = t
        if obstacle < wall:
            distance[i], hit_obstacle[i] = obstacle, True
        else:
            distance[i], hit_obstacle[i] = wall, False


@numba.njit(cache=True, nogil=True)
def _render(
    distance: np.ndarray,
    hit_obstacle: np.ndarray,
    cos_angle: np.ndarray,
    params: np.ndarray,
    image: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Draw ``image`` (H, W) from a scan; ``params`` = (focal [px], half height [m], max range
    [m], fade [m], wall and obstacle brightness, ceiling and floor gray levels)."""
    focal, half_height, max_range, fade = params[0], params[1], params[2], params[3]
    wall, obstacle, ceiling, floor = params[4], params[5], np.uint8(params[6]), np.uint8(params[7])
    rows, cols = image.shape
    centre = (rows - 1) / 2.0
    for j in range(cols):
        d = distance[j]
        half_px = 0.0
        if d < max_range:
            half_px = focal * half_height / max(d * cos_angle[j], 1e-3)
        surface = obstacle if hit_obstacle[j] else wall
        level = np.uint8(40.0 + 215.0 * surface / (1.0 + d / fade))
        for i in range(rows):
            if abs(i - centre) + 0.5 < half_px:
                image[i, j] = level
            elif i < rows / 2:
                image[i, j] = ceiling
            else:
                image[i, j] = floor


class RayCaster:
    """Casts a fan of rays from one point against the static geometry of a layout.

    :param layout: walls, boxes and circles to hit.
    :param angles: ray directions relative to the heading (W,) [rad], e.g. :func:`ray_angles`.
    :param max_range: ray length [m]; a ray that hits nothing reads ``max_range``.
    """

    def __init__(self, layout: Layout, angles: np.ndarray, max_range: float) -> None:
        self.max_range = float(max_range)
        self._local = np.ascontiguousarray(np.stack([np.cos(angles), np.sin(angles)], axis=1))
        self._wall_source: np.ndarray | None = None  # the walls the cached P, E came from
        self.set_layout(layout)

    def set_layout(self, layout: Layout) -> None:
        """Cast against ``layout`` from now on."""
        if self._wall_source is not layout.walls:
            walls = layout.walls
            self._wall_source = walls
            self._walls = np.ascontiguousarray(  # (n, 4): P, E
                np.concatenate([walls[:, :2], walls[:, 2:] - walls[:, :2]], axis=1),
                dtype=np.float64,
            )
        self._box_corners = np.ascontiguousarray(layout.box_corners, dtype=np.float64)
        self._boxes = np.ascontiguousarray(layout.boxes, dtype=np.float64)
        self._circles = np.ascontiguousarray(layout.circles, dtype=np.float64)

    def directions(self, heading: float) -> np.ndarray:
        """Unit ray directions (W, 2) in the world frame for a camera heading [rad]."""
        c, s = math.cos(heading), math.sin(heading)
        return self._local @ np.array([[c, s], [-s, c]])

    def cast(self, origin: tuple[float, float], heading: float) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first hit along each ray.

        :param origin: ray start x, y [m].
        :param heading: camera heading [rad]; ray ``i`` points at ``heading + angles[i]``.
        :return: ``(distance, hit_obstacle)``: (W,) float64 [m] in [0, max_range], and (W,) bool,
            True where the first hit is an obstacle (box or circle) rather than a wall.
        """
        n = len(self._local)
        distance = np.empty(n)
        hit_obstacle = np.empty(n, dtype=np.bool_)
        pose = np.array([origin[0], origin[1], heading, self.max_range], dtype=np.float64)
        _cast(
            pose,
            self._local,
            self._walls,
            self._box_corners,
            self._boxes,
            self._circles,
            distance,
            hit_obstacle,
        )
        return distance, hit_obstacle


class CameraRenderer:
    """Turns a ray scan into a first-person grayscale image, like a ray-casting game.

    Each ray is one pixel column. The column shows a surface of half-height
    :attr:`wall_half_height` centred on the horizon; its height in pixels is
    ``focal * wall_half_height / depth``, inversely proportional to the planar depth as a pinhole
    camera sees it. Its brightness depends on the surface (walls bright, obstacles darker) and
    fades with distance; ceiling and floor are constant. A ray that hit nothing shows background.

    :param height: image height [px].
    :param angles: ray directions relative to the heading (W,) [rad]; W is the image width.
    :param fov_deg: horizontal field of view [deg].
    :param max_range: ray length [m].
    """

    CEILING = 30  # gray level of the ceiling
    FLOOR = 90  # gray level of the floor
    WALL = 1.0  # relative brightness of walls
    OBSTACLE = 0.55  # relative brightness of obstacles
    FADE = 8.0  # [m] distance at which brightness has fallen to half
    wall_half_height = 1.0  # [m]

    def __init__(self, height: int, angles: np.ndarray, fov_deg: float, max_range: float) -> None:
        self.height, self.width = height, len(angles)
        self.max_range = float(max_range)
        self._cos = np.ascontiguousarray(np.cos(angles), dtype=np.float64)
        self.focal = (self.width / 2) / math.tan(math.radians(fov_deg) / 2)  # [px]
        self._params = np.array(
            [
                self.focal,
                self.wall_half_height,
                self.max_range,
                self.FADE,
                self.WALL,
                self.OBSTACLE,
                self.CEILING,
                self.FLOOR,
            ]
        )

    def render(self, distance: np.ndarray, hit_obstacle: np.ndarray) -> np.ndarray:
        """Image (height, width) uint8 from distances (width,) [m] and obstacle flags (width,)."""
        image = np.empty((self.height, self.width), dtype=np.uint8)
        _render(distance, hit_obstacle, self._cos, self._params, image)
        return image
