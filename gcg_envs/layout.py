"""Backend-free description of the worlds: corridor walls, clutter, forest and spawn pose.

The hallway is the GCG paper's square loop corridor: 5 m wide with a 40 m centreline side, so the
outer walls' inner faces lie at +-22.5 m and the inner block spans +-17.5 m. A :class:`Layout` is
plain numpy data built from a ``numpy.random.Generator`` (the env's ``np_random``), consumed by the
2D pymunk backend and the 3D pybullet backend, so that one seed gives one hallway in both.
:func:`generate_forest` builds GCGForest3D-v0's fenced forest as a :class:`Layout` too.

The clutter generator guarantees a free passage: a disc of diameter ``min_gap`` (car width plus a
margin) can drive round the whole loop. Obstacles are inflated by ``min_gap / 2``; the loop is
closed exactly when a chain of overlapping inflated obstacles joins the inner block to the outer
wall, so a candidate obstacle that would complete such a chain is rejected. The chain test uses
each obstacle's bounding circle, which is conservative: true gaps are at least as wide.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

__all__ = [
    "CENTRELINE_HALF",
    "INNER_HALF",
    "OUTER_HALF",
    "WALLS",
    "Layout",
    "box_corners",
    "centreline_pose",
    "generate_forest",
    "generate_layout",
]

OUTER_HALF = 22.5  # [m] inner face of the outer walls
INNER_HALF = 17.5  # [m] half side of the inner block
CENTRELINE_HALF = (OUTER_HALF + INNER_HALF) / 2  # [m] 20 m: the centreline is a 40 m square
CENTRELINE_LENGTH = 8 * CENTRELINE_HALF  # [m] 160 m per lap


_NEXT_CORNER = np.array([1, 2, 3, 0])  # corner i's edge ends at corner _NEXT_CORNER[i]


def _square(half: float) -> np.ndarray:
    """The four sides of an axis-aligned square as segments (4, 4): x0, y0, x1, y1 [m]."""
    c = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return np.concatenate([c, c[_NEXT_CORNER]], axis=1)


#: The corridor: the outer walls (counter-clockwise), then the inner block, as (8, 4) segments.
WALLS = np.concatenate([_square(OUTER_HALF), _square(INNER_HALF)])
WALLS.flags.writeable = False


@dataclass(frozen=True)
class Layout:
    """One hallway: static geometry and where the car starts.

    :param walls: wall segments, shape (n, 4): x0, y0, x1, y1 [m]; zero thickness.
    :param circles: cylindrical obstacles, shape (m, 3): x, y, radius [m].
    :param boxes: box obstacles, shape (k, 5): x, y, half_length, half_width [m], angle [rad].
    :param spawn: the car's start pose, shape (3,): x, y [m], heading [rad] (counter-clockwise
        along the loop).
    """

    walls: np.ndarray
    circles: np.ndarray
    boxes: np.ndarray
    spawn: np.ndarray

    @cached_property
    def box_corners(self) -> np.ndarray:
        """Corners of every box, counter-clockwise, shape (k, 4, 2) [m]."""
        return box_corners(self.boxes)

    @cached_property
    def box_segments(self) -> np.ndarray:
        """The box edges as segments, shape (4k, 4): x0, y0, x1, y1 [m]."""
        corners = self.box_corners
        return np.concatenate([corners, corners[:, _NEXT_CORNER]], axis=2).reshape(-1, 4)


@numba.njit(cache=True, nogil=True)
def _box_corners(boxes: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    corners = np.empty((boxes.shape[0], 4, 2))
    for k in range(boxes.shape[0]):
        x, y, hx, hy, angle = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3], boxes[k, 4]
        c, s = math.cos(angle), math.sin(angle)
        for m, (sx, sy) in enumerate(((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))):
            corners[k, m, 0] = x + c * sx * hx - s * sy * hy
            corners[k, m, 1] = y + s * sx * hx + c * sy * hy
    return corners


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of boxes (k, 5) as (k, 4, 2), counter-clockwise [m]."""
    return _box_corners(np.ascontiguousarray(np.reshape(boxes, (-1, 5)), dtype=np.float64))


def centreline_pose(s: float) -> np.ndarray:
    """Pose (x, y, heading) at arc length ``s`` [m] along the centreline, counter-clockwise.

    ``s = 0`` is the middle of the bottom side, (0, -20), heading +x.
    """
    h = CENTRELINE_HALF
    s = s % CENTRELINE_LENGTH
    # Sides in driving order: bottom (+x), right (+y), top (-x), left (-y).
    starts = [(-h, -h, 0.0), (h, -h, math.pi / 2), (h, h, math.pi), (-h, h, -math.pi / 2)]
    s_from_corner = (s + h) % CENTRELINE_LENGTH
    side = int(s_from_corner // (2 * h)) % 4
    along = s_from_corner - side * 2 * h
    x0, y0, heading = starts[side]
    return np.array([x0 + along * math.cos(heading), y0 + along * math.sin(heading), heading])


@numba.njit(cache=True, nogil=True, inline="always")
def _to_outer(x: float, y: float) -> float:  # pragma: no cover - compiled
    """Distance [m] from a point inside the outer square to its walls."""
    return OUTER_HALF - max(abs(x), abs(y))


@numba.njit(cache=True, nogil=True, inline="always")
def _to_inner(x: float, y: float) -> float:  # pragma: no cover - compiled
    """Distance [m] from a point to the inner block (0 inside it)."""
    return math.hypot(max(abs(x) - INNER_HALF, 0.0), max(abs(y) - INNER_HALF, 0.0))


@numba.njit(cache=True, nogil=True)
def _find(parent: np.ndarray, node: int) -> int:  # pragma: no cover - compiled
    while parent[node] != node:
        parent[node] = parent[parent[node]]
        node = parent[node]
    return node


@numba.njit(cache=True, nogil=True)
def _place(
    unit: np.ndarray,
    radius: np.ndarray,
    spawn: np.ndarray,
    min_gap: float,
    spawn_clearance: float,
) -> np.ndarray:  # pragma: no cover - compiled
    """Centres (n, 2) for obstacles of bounding radius ``radius`` (n,), NaN where none was found.

    Candidates are the points ``unit`` (B, 2) in [0, 1)^2 scaled to the outer square, tried in
    order. Obstacle i takes the first remaining candidate that lies inside the corridor, keeps
    ``spawn_clearance`` from the spawn, overlaps no earlier obstacle and does not complete a chain
    of gaps narrower than ``min_gap`` from the inner block (node n) to the outer wall (node n + 1).
    Chains are tracked with a union-find over the obstacles.
    """
    n = radius.shape[0]
    inner, outer = n, n + 1
    parent = np.arange(n + 2)
    centres = np.full((n, 2), np.nan)
    links = np.empty(n + 2, dtype=np.int64)
    k = 0
    for i in range(n):
        r = radius[i]
        while k < unit.shape[0]:
            x = (2.0 * unit[k, 0] - 1.0) * OUTER_HALF
            y = (2.0 * unit[k, 1] - 1.0) * OUTER_HALF
            k += 1
            to_inner, to_outer = _to_inner(x, y), _to_outer(x, y)
            if (
                to_inner < r
                or to_outer < r
                or math.hypot(x - spawn[0], y - spawn[1]) < spawn_clearance + r
            ):
                continue
            n_links = 0
            overlap = False
            for j in range(i):
                gap = math.hypot(x - centres[j, 0], y - centres[j, 1]) - r - radius[j]
                if gap < 0.0:
                    overlap = True
                    break
                if gap < min_gap:
                    links[n_links] = j
                    n_links += 1
            if overlap:
                continue
            if to_inner - r < min_gap:
                links[n_links] = inner
                n_links += 1
            if to_outer - r < min_gap:
                links[n_links] = outer
                n_links += 1
            root_inner, root_outer = _find(parent, inner), _find(parent, outer)
            joins_inner = joins_outer = False
            for m in range(n_links):
                root = _find(parent, links[m])
                joins_inner = joins_inner or root == root_inner
                joins_outer = joins_outer or root == root_outer
            if joins_inner and joins_outer:
                continue
            for m in range(n_links):
                parent[_find(parent, links[m])] = i
            centres[i, 0], centres[i, 1] = x, y
            break
    return centres


def _candidate_batches(rng: np.random.Generator, n: int, max_batches: int) -> Iterator[np.ndarray]:
    """Batches of candidate positions for ``n`` objects, uniform in [0, 1)^2, shape
    (16 * 2^b * n + 64, 2) in batch b: a crowded layout that runs out of candidates gets twice as
    many in the next batch. Each batch is drawn from ``rng`` only when the caller asks for it."""
    for batch in range(max_batches):
        yield rng.random(((16 << batch) * n + 64, 2))


@numba.njit(cache=True, nogil=True)
def _obstacles(
    u: np.ndarray,
    is_box: np.ndarray,
    unit: np.ndarray,
    spawn: np.ndarray,
    min_size: float,
    max_size: float,
    min_gap: float,
    spawn_clearance: float,
) -> tuple[np.ndarray, np.ndarray, bool]:  # pragma: no cover - compiled
    """Boxes (k, 5), circles (m, 3) and whether all were placed.

    ``u`` (3 n,) holds three uniforms in [0, 1) per obstacle: two sizes (diameter or box sides)
    scaled to [min_size, max_size) [m] and a box angle scaled to [-pi, pi); candidate centres
    ``unit`` are as in :func:`_place`.
    """
    n = is_box.shape[0]
    sizes = min_size + (max_size - min_size) * u
    radius = np.empty(n)
    for i in range(n):
        half_x, half_y = sizes[3 * i] / 2, sizes[3 * i + 1] / 2
        radius[i] = math.hypot(half_x, half_y) if is_box[i] else half_x
    centres = _place(unit, radius, spawn, min_gap, spawn_clearance)
    n_boxes = int(is_box.sum())
    boxes, circles = np.empty((n_boxes, 5)), np.empty((n - n_boxes, 3))
    b = c = 0
    for i in range(n):
        if is_box[i]:
            boxes[b, 0], boxes[b, 1] = centres[i, 0], centres[i, 1]
            boxes[b, 2], boxes[b, 3] = sizes[3 * i] / 2, sizes[3 * i + 1] / 2
            boxes[b, 4] = (2.0 * u[3 * i + 2] - 1.0) * math.pi
            b += 1
        else:
            circles[c, 0], circles[c, 1], circles[c, 2] = centres[i, 0], centres[i, 1], radius[i]
            c += 1
    return boxes, circles, n == 0 or not np.isnan(centres[n - 1, 0])


def generate_layout(
    rng: np.random.Generator,
    *,
    count: int = 21,
    min_size: float = 0.3,
    max_size: float = 1.0,
    box_fraction: float = 0.5,
    min_gap: float = 1.7,
    spawn_clearance: float = 4.0,
    max_batches: int = 4,
) -> Layout:
    """Build a hallway with ``count`` obstacles placed from ``rng``.

    :param rng: the random generator (the env's ``np_random``); the only source of randomness.
    :param count: number of obstacles; 0 gives the empty hallway.
    :param min_size: smallest circle diameter or box side [m].
    :param max_size: largest circle diameter or box side [m].
    :param box_fraction: fraction of the obstacles that are boxes (rounded half up); the rest
        are circles. Which obstacle is which is shuffled.
    :param min_gap: the guaranteed free passage width everywhere [m] (car width + margin).
    :param spawn_clearance: no obstacle (bounding circle) within this distance of the spawn [m].
    :param max_batches: batches of candidate positions tried before giving up.
    :raises RuntimeError: when the obstacles cannot be placed (only with extreme settings).
    """
    u = rng.random(2 + 3 * count)
    # Spawn on the centreline of a straight, at least 5 m from its corners.
    side = min(int(u[0] * 4), 3)
    along = (2 * u[1] - 1) * (CENTRELINE_HALF - 5.0)
    spawn = centreline_pose(side * 2 * CENTRELINE_HALF + along)

    is_box = rng.permutation(count) < int(count * box_fraction + 0.5)
    boxes = circles = np.zeros((0, 5))
    for unit in _candidate_batches(rng, count, max_batches):
        boxes, circles, placed = _obstacles(
            u[2:],
            is_box,
            unit,
            spawn,
            float(min_size),
            float(max_size),
            float(min_gap),
            float(spawn_clearance),
        )
        if placed:
            break
    else:
        raise RuntimeError(
            f"could not place {count} obstacles of {min_size}-{max_size} m with a free gap of "
            f"{min_gap} m; use fewer or smaller obstacles"
        )
    return Layout(walls=WALLS, circles=circles, boxes=boxes, spawn=spawn)


def generate_forest(
    rng: np.random.Generator,
    *,
    trees: int = 40,
    min_diameter: float = 0.3,
    max_diameter: float = 0.8,
    half_size: float = 20.0,
    spawn_clearance: float = 4.0,
    max_batches: int = 4,
) -> Layout:
    """A fenced square forest of non-overlapping trunks, all drawn from ``rng``.

    :param rng: the random generator (the env's ``np_random``); the only source of randomness.
    :param trees: number of trunks (circles of the layout).
    :param min_diameter: thinnest trunk [m]; ``max_diameter`` the thickest [m].
    :param half_size: the fence is the square |x|, |y| = half_size [m].
    :param spawn_clearance: no trunk, and no fence, within this distance of the spawn point [m];
        the spawn heading is uniform.
    :param max_batches: batches of candidate positions tried before giving up.
    :raises RuntimeError: when the trunks cannot be placed (only with extreme settings).
    """
    u = rng.random(3)
    reach = max(half_size - spawn_clearance, 0.0)
    spawn = np.array([(2 * u[0] - 1) * reach, (2 * u[1] - 1) * reach, (2 * u[2] - 1) * math.pi])
    radii = (min_diameter + (max_diameter - min_diameter) * rng.random(trees)) / 2
    walls = _square(float(half_size))
    for unit in _candidate_batches(rng, trees, max_batches):
        candidates = (2 * unit - 1) * half_size
        centres = np.empty((trees, 2))
        k = 0
        for i, r in enumerate(radii.tolist()):
            while k < len(candidates):
                x, y = candidates[k]
                k += 1
                placed = centres[:i]
                if (
                    max(abs(x), abs(y)) <= half_size - r
                    and math.hypot(x - spawn[0], y - spawn[1]) >= spawn_clearance + r
                    and np.all(np.hypot(*(placed - (x, y)).T) >= radii[:i] + r)
                ):
                    centres[i] = x, y
                    break
            else:
                break  # out of candidates: next batch
        else:
            circles = np.concatenate([centres, radii[:, None]], axis=1)
            return Layout(walls=walls, circles=circles, boxes=np.zeros((0, 5)), spawn=spawn)
    raise RuntimeError(
        f"could not place {trees} trees of {min_diameter}-{max_diameter} m in a "
        f"{2 * half_size} m square; use fewer or thinner trees"
    )
