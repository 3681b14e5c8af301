"""The backend-free layout: the paper's map, clutter sizes, spawn pose and the free passage."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import ndimage

from gcg_envs.layout import (
    CENTRELINE_HALF,
    INNER_HALF,
    OUTER_HALF,
    box_corners,
    centreline_pose,
    generate_layout,
)

CAR_WIDTH, MARGIN = 1.2, 0.5


def test_walls_are_the_paper_map():
    layout = generate_layout(np.random.default_rng(0))
    outer, inner = layout.walls[:4], layout.walls[4:]
    assert np.abs(outer).max() == OUTER_HALF == 22.5
    assert np.abs(inner).max() == INNER_HALF == 17.5
    assert OUTER_HALF - INNER_HALF == 5.0  # corridor width [m]
    assert 2 * CENTRELINE_HALF == 40.0  # centreline side [m]
    for segments, half in ((outer, OUTER_HALF), (inner, INNER_HALF)):
        lengths = np.hypot(segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1])
        np.testing.assert_allclose(lengths, 2 * half)


@functools.lru_cache(maxsize=4)
def _walls_map(threshold: float, resolution: float) -> tuple[np.ndarray, ...]:
    axis = np.arange(-OUTER_HALF, OUTER_HALF + 1e-9, resolution)
    x, y = np.meshgrid(axis, axis, indexing="xy")
    ax, ay = np.abs(x), np.abs(y)
    to_outer = OUTER_HALF - np.maximum(ax, ay)
    to_inner = np.hypot(np.maximum(ax - INNER_HALF, 0), np.maximum(ay - INNER_HALF, 0))
    blocked = (np.maximum(ax, ay) < INNER_HALF) | (np.minimum(to_outer, to_inner) < threshold)
    return blocked, axis, x, y


def _blocked_map(layout, threshold: float, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid cells whose exact distance to a wall or obstacle is below ``threshold`` [m].

    Each obstacle only matters within ``threshold`` of its bounding circle, so it is rastered in
    a window around it.
    """
    walls, axis, x, y = _walls_map(threshold, resolution)
    blocked = walls.copy()

    def window(cx: float, cy: float, reach: float) -> tuple[slice, slice]:
        lo = np.searchsorted(axis, [cy - reach, cx - reach])
        hi = np.searchsorted(axis, [cy + reach, cx + reach]) + 1
        return slice(lo[0], hi[0]), slice(lo[1], hi[1])

    for cx, cy, r in layout.circles:
        w = window(cx, cy, r + threshold)
        blocked[w] |= np.hypot(x[w] - cx, y[w] - cy) - r < threshold
    for cx, cy, hx, hy, angle in layout.boxes:
        w = window(cx, cy, math.hypot(hx, hy) + threshold)
        c, s = math.cos(angle), math.sin(angle)
        px, py = x[w] - cx, y[w] - cy
        dx, dy = np.abs(c * px + s * py) - hx, np.abs(-s * px + c * py) - hy
        inside = np.minimum(np.maximum(dx, dy), 0)
        distance = np.hypot(np.maximum(dx, 0), np.maximum(dy, 0)) + inside
        blocked[w] |= distance < threshold
    return blocked, axis


def _loop_is_open(layout, gap: float, resolution: float = 0.04) -> bool:
    """Can a disc of diameter ``gap`` drive round the loop?

    On a raster of exact distances, the cells the disc's centre cannot reach are labelled
    8-connected; the loop is closed exactly when one blocked component joins the inner block to
    the outer wall. A passage exactly ``gap`` wide leaves the disc's centre a line of zero width,
    which a raster can miss: every point of a true path has a (4-connected) cell within one cell
    size whose clearance is at least ``gap / 2 - resolution``, so that is the threshold.
    """
    blocked, axis = _blocked_map(layout, gap / 2 - resolution, resolution)
    labels, _ = ndimage.label(blocked, structure=np.ones((3, 3)))
    centre = len(axis) // 2
    return bool(labels[centre, centre] != labels[0, 0])


def test_the_raster_check_can_fail():
    """A wall of circles across the corridor closes the loop, and the check sees it."""
    layout = generate_layout(np.random.default_rng(0), count=0)
    blocked = layout.__class__(
        walls=layout.walls,
        circles=np.array([[17.5 + 0.6 * k, 0.0, 0.45] for k in range(1, 9)]),
        boxes=np.zeros((0, 5)),
        spawn=layout.spawn,
    )
    assert _loop_is_open(layout, CAR_WIDTH + MARGIN)
    assert not _loop_is_open(blocked, CAR_WIDTH + MARGIN)


def test_clutter_never_closes_the_corridor():
    for seed in range(1000):
        layout = generate_layout(np.random.default_rng(seed), min_gap=CAR_WIDTH + MARGIN)
        assert _loop_is_open(layout, CAR_WIDTH + MARGIN), seed


def test_dense_clutter_still_leaves_the_gap():
    """Many large obstacles stress the chain rule: still a free loop for every seed."""
    for seed in range(30):
        layout = generate_layout(
            np.random.default_rng(seed),
            count=100,
            min_size=0.6,
            max_size=1.2,
            min_gap=CAR_WIDTH + MARGIN,
        )
        assert _loop_is_open(layout, CAR_WIDTH + MARGIN), seed


def test_clutter_count_sizes_and_placement():
    for seed in range(50):
        layout = generate_layout(np.random.default_rng(seed))
        assert len(layout.circles) + len(layout.boxes) == 21
        assert len(layout.boxes) == 11  # round half up of 21 * 0.5
        diameters = 2 * layout.circles[:, 2]
        sides = 2 * layout.boxes[:, 2:4]
        assert np.all((diameters >= 0.3) & (diameters <= 1.0))
        assert np.all((sides >= 0.3) & (sides <= 1.0))
        corners = layout.box_corners.reshape(-1, 2)
        points = np.concatenate([corners, layout.circles[:, :2]])
        ring = np.max(np.abs(points), axis=1)
        assert np.all((ring <= OUTER_HALF) & (ring >= INNER_HALF - 1.0))
        # Nothing within the spawn clearance (4 m) of the spawn point.
        dist = np.hypot(*(points - layout.spawn[:2]).T)
        assert dist.min() > 4.0 - 1.0


def test_spawn_is_on_the_centreline_heading_along_the_loop():
    for seed in range(100):
        x, y, heading = generate_layout(np.random.default_rng(seed)).spawn
        assert max(abs(x), abs(y)) == pytest.approx(CENTRELINE_HALF)
        # Counter-clockwise: the heading is the radial direction turned by +90 deg.
        side_normal = (np.sign(x), 0.0) if abs(x) > abs(y) else (0.0, np.sign(y))
        along = (-side_normal[1], side_normal[0])
        assert math.cos(heading) == pytest.approx(along[0], abs=1e-9)
        assert math.sin(heading) == pytest.approx(along[1], abs=1e-9)
        # On a straight, at least 5 m from the corners.
        assert min(abs(x), abs(y)) <= CENTRELINE_HALF - 5.0 + 1e-9


def test_centreline_pose_walks_the_square():
    assert centreline_pose(0.0) == pytest.approx([0.0, -20.0, 0.0])
    assert centreline_pose(20.0)[:2] == pytest.approx([20.0, -20.0])
    assert centreline_pose(40.0) == pytest.approx([20.0, 0.0, math.pi / 2])
    assert centreline_pose(160.0) == pytest.approx(centreline_pose(0.0))


def test_empty_layout_and_determinism():
    assert len(generate_layout(np.random.default_rng(1), count=0).circles) == 0
    a = generate_layout(np.random.default_rng(7))
    b = generate_layout(np.random.default_rng(7))
    c = generate_layout(np.random.default_rng(8))
    for name in ("circles", "boxes", "spawn"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.circles, c.circles)


def test_box_corners_are_rotated_rectangles():
    corners = box_corners(np.array([[1.0, 2.0, 0.5, 0.2, math.pi / 2]]))[0]
    np.testing.assert_allclose(
        corners, [[1.2, 1.5], [1.2, 2.5], [0.8, 2.5], [0.8, 1.5]], atol=1e-12
    )


def test_impossible_clutter_raises_a_clear_error():
    with pytest.raises(RuntimeError, match="could not place 200 obstacles"):
        generate_layout(
            np.random.default_rng(0), count=200, min_size=1.9, max_size=2.0, min_gap=3.0
        )
