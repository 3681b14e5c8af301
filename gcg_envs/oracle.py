"""True collision outcomes of action sequences in the 2D hallway: a perfect collision model.

:func:`first_collisions` drives the car of a :class:`~gcg_envs.hallway2d.HallwayEnv` along K
candidate steering sequences from its current pose, with the same kinematic bicycle and physics
sub-steps as :class:`~gcg_envs.physics2d.CarWorld`, and reports the step of each sequence's first
contact with a wall or obstacle. It does not touch the env: it replays the geometry of
``env.layout`` with exact overlap tests (the car's rectangle against segments, circles and boxes)
in compiled code: about 2 ms for 256 sequences of 16 steps on a 2-core AMD EPYC.

It is the collision label a GCG model learns to predict (1 from the first collision on), known
exactly, so a planner that scores with it shows how far the planner alone could drive with a
perfect model: ``benchmarks/oracle_planner.py``. pymunk's contact test and this exact overlap
test could disagree in grazes of a few millimetres (pymunk's collision slop is 5 mm here); over
3,758 steps of random-action episodes with 300 collisions they agreed at every step.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gcg_envs.layout import Layout

__all__ = ["first_collisions", "first_collisions_in_env"]


@numba.njit(cache=True, nogil=True, inline="always")
def _hits_segment(
    x: float, y: float, c: float, s: float, hl: float, hw: float, seg: np.ndarray
) -> bool:  # pragma: no cover - compiled
    """Whether segment (x0, y0, x1, y1) meets the rectangle of half sizes hl x hw at (x, y)
    with heading (c, s) = (cos, sin): Liang-Barsky clipping in the car's frame."""
    dx0, dy0 = seg[0] - x, seg[1] - y
    dx1, dy1 = seg[2] - x, seg[3] - y
    u0, v0 = c * dx0 + s * dy0, -s * dx0 + c * dy0
    u1, v1 = c * dx1 + s * dy1, -s * dx1 + c * dy1
    du, dv = u1 - u0, v1 - v0
    t0, t1 = 0.0, 1.0
    for p, q in ((-du, u0 + hl), (du, hl - u0), (-dv, v0 + hw), (dv, hw - v0)):
        if p == 0.0:
            if q < 0.0:
                return False
        else:
            t = q / p
            if p < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
            if t0 > t1:
                return False
    return True


@numba.njit(cache=True, nogil=True, inline="always")
def _hits_circle(
    x: float, y: float, c: float, s: float, hl: float, hw: float, circle: np.ndarray
) -> bool:  # pragma: no cover - compiled
    dx, dy = circle[0] - x, circle[1] - y
    u, v = c * dx + s * dy, -s * dx + c * dy
    qu, qv = u - min(max(u, -hl), hl), v - min(max(v, -hw), hw)
    return qu * qu + qv * qv < circle[2] * circle[2]


@numba.njit(cache=True, nogil=True, inline="always")
def _hits_box(
    x: float, y: float, c: float, s: float, hl: float, hw: float, box: np.ndarray
) -> bool:  # pragma: no cover - compiled
    """Separating-axis test of two oriented rectangles; ``box`` is (x, y, hx, hy, angle)."""
    bc, bs = math.cos(box[4]), math.sin(box[4])
    dx, dy = box[0] - x, box[1] - y
    for nx, ny in ((c, s), (-s, c), (bc, bs), (-bs, bc)):
        car = hl * abs(c * nx + s * ny) + hw * abs(-s * nx + c * ny)
        other = box[2] * abs(bc * nx + bs * ny) + box[3] * abs(-bs * nx + bc * ny)
        if abs(dx * nx + dy * ny) > car + other:
            return False
    return True


@numba.njit(cache=True, nogil=True, inline="always")
def _car_hits(
    x: float,
    y: float,
    c: float,
    s: float,
    hl: float,
    hw: float,
    walls: np.ndarray,
    circles: np.ndarray,
    boxes: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """Whether the car's rectangle at (x, y), heading (c, s), overlaps anything."""
    for j in range(walls.shape[0]):
        if _hits_segment(x, y, c, s, hl, hw, walls[j]):
            return True
    for j in range(circles.shape[0]):
        if _hits_circle(x, y, c, s, hl, hw, circles[j]):
            return True
    for j in range(boxes.shape[0]):  # noqa: SIM110 - numba compiles no generator for any()
        if _hits_box(x, y, c, s, hl, hw, boxes[j]):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def _first_collisions(
    pose: np.ndarray,
    steering: np.ndarray,
    speed: float,
    wheelbase: float,
    dt: float,
    substeps: int,
    hl: float,
    hw: float,
    walls: np.ndarray,
    circles: np.ndarray,
    boxes: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled
    k, horizon = steering.shape
    first = np.full(k, horizon, dtype=np.int64)
    h_dt = dt / substeps
    for i in range(k):
        x, y, angle = pose[0], pose[1], pose[2]
        for h in range(horizon):
            omega = speed * math.tan(steering[i, h]) / wheelbase
            hit = False
            for _ in range(substeps):
                # pymunk's order: move with the velocity set from the old angle, then turn.
                x += speed * math.cos(angle) * h_dt
                y += speed * math.sin(angle) * h_dt
                angle += omega * h_dt
                hit = _car_hits(
                    x, y, math.cos(angle), math.sin(angle), hl, hw, walls, circles, boxes
                )
                if hit:
                    break
            if hit:
                first[i] = h
                break
    return first


def first_collisions(
    layout: Layout,
    pose: tuple[float, float, float],
    steering: np.ndarray,
    *,
    speed: float,
    wheelbase: float,
    dt: float,
    max_substep_distance: float,
    length: float,
    width: float,
    margin: float = 0.0,
) -> np.ndarray:
    """Step of the first collision of each steering sequence, H where it has none.

    :param layout: the hallway (walls, circles, boxes).
    :param pose: car centre x, y [m] and heading [rad] where the sequences start.
    :param steering: front-wheel angles, shape (K, H) [rad], one row per sequence.
    :param speed: forward speed [m/s].
    :param wheelbase: axle distance of the bicycle [m].
    :param dt: duration of one step [s].
    :param max_substep_distance: longest move per physics sub-step [m], as ``CarWorld``.
    :param length: car length [m].
    :param width: car width [m].
    :param margin: grows the car by this much on every side [m] (0: the true car).
    :return: shape (K,) int64: the index in [0, H) of the step whose motion first touches
        something, or H.
    """
    steering = np.ascontiguousarray(steering, dtype=np.float64)
    if steering.ndim != 2:
        raise ValueError(f"steering must have shape (K, H), got {steering.shape}")
    if margin < 0:
        raise ValueError(f"margin = {margin} must be >= 0 [m]")
    substeps = max(1, math.ceil(abs(speed) * dt / max_substep_distance))
    return _first_collisions(
        np.asarray(pose, dtype=np.float64),
        steering,
        float(speed),
        float(wheelbase),
        float(dt),
        substeps,
        length / 2 + margin,
        width / 2 + margin,
        np.ascontiguousarray(layout.walls, dtype=np.float64),
        np.ascontiguousarray(layout.circles, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(layout.boxes, dtype=np.float64).reshape(-1, 5),
    )


def first_collisions_in_env(env: object, actions: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """:func:`first_collisions` from the current state of a 2D hallway env.

    :param env: a ``HallwayEnv`` (or a wrapper of one) after ``reset``, with steering-only
        continuous actions.
    :param actions: normalised steering sequences in [-1, 1], shape (K, H) or (K, H, 1).
    :param margin: see :func:`first_collisions` [m].
    """
    from gcg_envs.action import ContinuousAction
    from gcg_envs.hallway2d import HallwayEnv

    base = getattr(env, "unwrapped", env)
    if not isinstance(base, HallwayEnv) or base.layout is None:
        raise ValueError(f"needs a reset 2D hallway env (GCGHallway-v0 and kin), got {env!r}")
    action_type = base.action_type
    if not isinstance(action_type, ContinuousAction) or action_type.speed_range is not None:
        raise ValueError("first_collisions_in_env supports steering-only continuous actions")
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim == 3 and actions.shape[-1] == 1:
        actions = actions[..., 0]
    if actions.ndim != 2 or np.abs(actions).max(initial=0.0) > 1.0:
        raise ValueError(
            f"actions must be (K, H) or (K, H, 1) in [-1, 1], got shape {actions.shape}"
        )
    config, car = base.config, base.config["car"]
    return first_collisions(
        base.layout,
        base._car_pose(),
        actions * action_type.max_steering,
        speed=config["speed"],
        wheelbase=car["wheelbase"],
        dt=config["dt"],
        max_substep_distance=config["max_substep_distance"],
        length=car["length"],
        width=car["width"],
        margin=margin,
    )
