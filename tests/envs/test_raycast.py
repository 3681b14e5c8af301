"""Batched ray casting equals pymunk's own queries; the camera image follows the scan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcg_envs.layout import INNER_HALF, OUTER_HALF, generate_layout
from gcg_envs.physics2d import CarWorld
from gcg_envs.raycast import CameraRenderer, RayCaster, ray_angles

MAX_RANGE = 30.0


def _free_poses(world: CarWorld, rng: np.random.Generator, n: int):
    """Random camera poses in the corridor, outside every shape."""
    poses = []
    while len(poses) < n:
        x, y = rng.uniform(-OUTER_HALF, OUTER_HALF, size=2)
        if not INNER_HALF < max(abs(x), abs(y)) < OUTER_HALF:
            continue
        hit = world.space.point_query_nearest((x, y), 0.0, world.query_filter)
        if hit is not None:
            continue
        poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    return poses


@pytest.mark.parametrize("seed", range(12))
def test_distances_equal_pymunk_segment_query_first(seed):
    rng = np.random.default_rng(seed)
    layout = generate_layout(rng, count=40)
    world = CarWorld(2.0, 1.2, 0.25)
    world.set_layout(layout)
    world.body.position = (1e3, 1e3)  # park the car away: it is not part of the scene
    world.space.reindex_shapes_for_body(world.body)
    caster = RayCaster(layout, ray_angles(64, 120.0), MAX_RANGE)
    obstacle_shapes = {id(s) for s in world._circles + world._boxes}
    checked = 0
    for x, y, heading in _free_poses(world, rng, 40):
        distance, hit_obstacle = caster.cast((x, y), heading)
        for i, (dx, dy) in enumerate(caster.directions(heading)):
            end = (x + dx * MAX_RANGE, y + dy * MAX_RANGE)
            query = world.space.segment_query_first((x, y), end, 0.0, world.query_filter)
            expected = MAX_RANGE if query is None else query.alpha * MAX_RANGE
            assert distance[i] == pytest.approx(expected, abs=1e-6)
            if query is not None:
                assert hit_obstacle[i] == (id(query.shape) in obstacle_shapes)
            checked += 1
    assert checked == 40 * 64


def test_rays_fan_left_to_right_across_the_field_of_view():
    angles = ray_angles(64, 120.0)
    assert angles[0] > 0 > angles[-1]
    assert np.all(np.diff(angles) < 0)
    assert math.degrees(angles[0]) < 60.0 < math.degrees(angles[0]) + 2.0
    np.testing.assert_allclose(angles, -angles[::-1])


def test_ray_that_hits_nothing_reads_max_range():
    layout = generate_layout(np.random.default_rng(0), count=0)
    caster = RayCaster(layout, np.zeros(1), max_range=3.0)
    distance, hit = caster.cast((0.0, -20.0), 0.0)  # 22.5 m of empty corridor ahead
    assert distance[0] == 3.0 and not hit[0]


def test_camera_columns_shrink_with_distance_and_obstacles_are_darker():
    camera = CameraRenderer(36, ray_angles(64, 120.0), 120.0, MAX_RANGE)
    distance = np.full(64, 5.0)
    hit = np.zeros(64, dtype=bool)
    # Columns 30..33 straddle the optical axis: near wall, far wall, far obstacle, nothing.
    distance[30:34] = [2.0, 8.0, 8.0, MAX_RANGE]
    hit[32] = True
    image = camera.render(distance, hit)
    assert image.shape == (36, 64) and image.dtype == np.uint8
    background = np.where(np.arange(36) < 18, camera.CEILING, camera.FLOOR)[:, None]
    heights = (image != background).sum(axis=0)
    near, far, far_obstacle, nothing = heights[30:34]
    assert near > far > 0  # nearer surface: taller column
    assert far == far_obstacle  # same depth, same height
    assert nothing == 0  # no hit: background only
    assert image[18, 32] < image[18, 31]  # obstacle darker than a wall at the same distance
    # Column height is inversely proportional to depth: 2 m vs 8 m (whole pixels: +-2).
    assert near == pytest.approx(4 * far, abs=2)
