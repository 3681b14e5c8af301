"""Configuration of the hallway environments: defaults, merging and validation.

Like highway-env, an environment is configured with a nested dict that is merged into its
``default_config()``. Every key is declared once in a schema with its default, unit and allowed
range, so that the docs, the defaults and the error messages cannot drift apart. :data:`SCHEMA`
holds the keys of every env; an env with keys of its own (``GCGForest3D-v0``'s ``forest``)
declares them in its module and extends ``super().config_schema()``, and this module never knows
about them.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "SCHEMA",
    "Param",
    "build_config",
    "default_config",
    "defaults",
    "integer_in",
    "merge_config",
    "one_of",
    "real_in",
    "require_at_most",
    "validate_config",
]


@dataclass(frozen=True)
class Param:
    """One configuration key.

    :param default: value used when the key is not given.
    :param unit: physical unit shown in the docs, e.g. ``"m"``; ``""`` when dimensionless.
    :param doc: one-line meaning of the key.
    :param check: returns an error text (what is allowed) for a bad value, or ``None`` if valid.
    """

    default: Any
    unit: str
    doc: str
    check: Callable[[Any], str | None]


def _isreal_in(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def real_in(low: float, high: float, *, low_open: bool = False) -> Callable[[Any], str | None]:
    bracket = "(" if low_open else "["

    def check(value: Any) -> str | None:
        ok = _isreal_in(value) and (low < value if low_open else low <= value) and value <= high
        return None if ok else f"a finite number in {bracket}{low}, {high}]"

    return check


def integer_in(low: int, high: int) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        ok = isinstance(value, int) and not isinstance(value, bool) and low <= value <= high
        return None if ok else f"an integer in [{low}, {high}]"

    return check


def one_of(*options: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        return None if value in options else f"one of {list(options)}"

    return check


def _steering_list(value: Any) -> str | None:
    allowed = "None or a non-empty list of distinct numbers in [-1, 1] (fractions of full steering)"
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not value:
        return allowed
    if not all(_isreal_in(v) and -1.0 <= v <= 1.0 for v in value) or len(set(value)) != len(value):
        return allowed
    return None


def _speed_range(value: Any) -> str | None:
    allowed = "None or [min, max] with 0 <= min < max <= 10 (m/s)"
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        return allowed
    low, high = value
    if not (_isreal_in(low) and _isreal_in(high) and 0.0 <= low < high <= 10.0):
        return allowed
    return None


#: Every configuration key, nested as in the config dict. Units follow highway-env's ``# [m]``.
SCHEMA: dict[str, Any] = {
    "observation": {
        "type": Param(
            "image",
            "",
            "'image' (camera-like grayscale) or 'depth' (ray distances)",
            one_of("image", "depth"),
        ),
        "width": Param(
            64,
            "rays / px",
            "number of rays across the field of view = image width",
            integer_in(4, 1024),
        ),
        "height": Param(36, "px", "image height (ignored by 'depth')", integer_in(4, 1024)),
        "frame_stack": Param(
            4,
            "frames",
            "frames stacked oldest first (image: channel axis; depth: concatenated)",
            integer_in(1, 16),
        ),
        "fov": Param(120.0, "deg", "horizontal field of view of the camera", real_in(1.0, 179.0)),
        "max_range": Param(
            30.0, "m", "ray length; farther surfaces read as this distance", real_in(0.5, 200.0)
        ),
    },
    "action": {
        "type": Param(
            "continuous",
            "",
            "'continuous' (Box) or 'discrete' (Discrete)",
            one_of("continuous", "discrete"),
        ),
        "steering": Param(
            None,
            "fraction",
            "discrete only: the steering fractions of the actions (None: [-1, 0, 1])",
            _steering_list,
        ),
        "speed_range": Param(
            None,
            "m/s",
            "None: fixed `speed`; [min, max]: continuous only, adds "
            "a normalised speed command as the second action",
            _speed_range,
        ),
    },
    "mode": Param(
        "reset",
        "",
        "'reset': a collision ends the episode; 'lifelong': the car backs up and goes on",
        one_of("reset", "lifelong"),
    ),
    "max_episode_steps": Param(
        1000, "steps", "episode truncated after this many steps", integer_in(1, 10_000_000)
    ),
    "dt": Param(0.25, "s", "simulated time per env step", real_in(0.01, 2.0)),
    "max_substep_distance": Param(
        0.25,
        "m",
        "longest move of the car per physics sub-step "
        "(sets the number of sub-steps; keeps walls tunnel-proof)",
        real_in(0.01, 0.5),
    ),
    "speed": Param(
        2.0, "m/s", "forward speed when `speed_range` is None", real_in(0.0, 10.0, low_open=True)
    ),
    "max_steering": Param(30.0, "deg", "steering angle at action +-1", real_in(1.0, 60.0)),
    "car": {
        "length": Param(2.0, "m", "car body length", real_in(0.5, 4.0)),
        "width": Param(1.2, "m", "car body width", real_in(0.3, 2.5)),
        "wheelbase": Param(1.4, "m", "axle distance of the kinematic bicycle", real_in(0.3, 4.0)),
        "camera_offset": Param(
            0.5, "m", "camera position ahead of the car centre", real_in(-2.0, 2.0)
        ),
    },
    "clutter": {
        "count": Param(
            21,
            "obstacles",
            "obstacles placed at every reset (0: empty hallway)",
            integer_in(0, 200),
        ),
        "min_size": Param(0.3, "m", "smallest obstacle diameter / box side", real_in(0.05, 2.0)),
        "max_size": Param(1.0, "m", "largest obstacle diameter / box side", real_in(0.05, 2.0)),
        "box_fraction": Param(
            0.5,
            "",
            "fraction of the obstacles that are boxes (rounded half up), the rest circles",
            real_in(0.0, 1.0),
        ),
        "spawn_clearance": Param(
            4.0, "m", "no obstacle within this distance of the spawn point", real_in(0.0, 20.0)
        ),
        "gap_margin": Param(
            0.5, "m", "the free passage is at least car width + this everywhere", real_in(0.0, 2.0)
        ),
    },
    "reward": {
        "distance_weight": Param(1.0, "1/m", "reward per metre driven forward", real_in(-1e6, 1e6)),
        "collision_penalty": Param(
            0.0, "", "subtracted from the reward on a collision step", real_in(-1e6, 1e6)
        ),
    },
    "backup": {
        "speed": Param(
            1.0, "m/s", "lifelong mode: reverse speed after a collision", real_in(0.0, 10.0)
        ),
        "duration": Param(3.0, "s", "lifelong mode: how long the car reverses", real_in(0.0, 30.0)),
        "steering": Param(
            0.3,
            "fraction",
            "lifelong mode: random steering drawn uniformly in +- this fraction of full steering",
            real_in(0.0, 1.0),
        ),
    },
}


def defaults(schema: Mapping[str, Any]) -> dict[str, Any]:
    """A fresh nested dict of the defaults of every key of ``schema``."""
    return {
        key: defaults(spec) if isinstance(spec, Mapping) else copy.deepcopy(spec.default)
        for key, spec in schema.items()
    }


def default_config() -> dict[str, Any]:
    """Return a fresh copy of the default configuration of :data:`SCHEMA` (nested dict)."""
    return defaults(SCHEMA)


def merge_config(
    base: Mapping[str, Any],
    overrides: Mapping[str, Any] | None,
    schema: Mapping[str, Any] = SCHEMA,
    path: str = "config",
) -> dict[str, Any]:
    """Merge ``overrides`` into a copy of ``base``, recursing into nested dicts.

    :param schema: the keys allowed (an env's ``config_schema()``).
    :param path: how error messages name ``overrides``.
    :raises ValueError: an override key that the schema does not know, or a dict given for a
        plain key (or the reverse).
    """
    merged = copy.deepcopy(dict(base))
    if overrides is None:
        return merged
    if not isinstance(overrides, Mapping):
        raise ValueError(f"{path} must be a dict, got {overrides!r}")
    for key, value in overrides.items():
        if key not in schema:
            raise ValueError(f"unknown key {path}[{key!r}]; allowed keys: {sorted(schema)}")
        spec = schema[key]
        if isinstance(spec, Mapping):
            merged[key] = merge_config(merged[key], value, spec, f"{path}[{key!r}]")
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _check_values(config: Mapping[str, Any], schema: Mapping[str, Any], path: str) -> None:
    for key, spec in schema.items():
        value = config[key]
        if isinstance(spec, Mapping):
            _check_values(value, spec, f"{path}[{key!r}]")
            continue
        allowed = spec.check(value)
        if allowed is not None:
            raise ValueError(f"{path}[{key!r}] = {value!r} is not allowed: must be {allowed}")


def require_at_most(config: Mapping[str, Any], section: str, low: str, high: str) -> None:
    """Check ``config[section][low] <= config[section][high]``.

    :raises ValueError: naming both keys and their values.
    """
    values = config[section]
    if values[low] > values[high]:
        raise ValueError(
            f"config[{section!r}][{low!r}] = {values[low]!r} is not allowed: must be <= "
            f"config[{section!r}][{high!r}] = {values[high]!r}"
        )


def validate_config(config: Mapping[str, Any], schema: Mapping[str, Any] = SCHEMA) -> None:
    """Check every value of a merged config and the rules that tie the keys of :data:`SCHEMA`
    together.

    :param schema: the keys to check the values of (an env's ``config_schema()``).
    :raises ValueError: naming the key, the bad value and what is allowed.
    """
    _check_values(config, schema, "config")
    action = config["action"]
    if action["type"] == "continuous" and action["steering"] is not None:
        raise ValueError(
            f"config['action']['steering'] = {action['steering']!r} is not allowed with "
            "config['action']['type'] = 'continuous': must be None (it lists discrete actions)"
        )
    if action["type"] == "discrete" and action["speed_range"] is not None:
        raise ValueError(
            f"config['action']['speed_range'] = {action['speed_range']!r} is not allowed with "
            "config['action']['type'] = 'discrete': must be None (speed control is continuous)"
        )
    require_at_most(config, "clutter", "min_size", "max_size")
    require_at_most(config, "car", "wheelbase", "length")
    clutter, car = config["clutter"], config["car"]
    if config["max_substep_distance"] > car["width"] / 2:
        raise ValueError(
            f"config['max_substep_distance'] = {config['max_substep_distance']!r} is not allowed: "
            f"must be <= config['car']['width'] / 2 = {car['width'] / 2!r}, so that no contact is "
            "resolved to the wrong side of a wall (tunnelling)"
        )
    half_diagonal = math.hypot(car["length"], car["width"]) / 2
    if clutter["spawn_clearance"] < half_diagonal:
        raise ValueError(
            f"config['clutter']['spawn_clearance'] = {clutter['spawn_clearance']!r} is not "
            f"allowed: must be >= the car's half diagonal {half_diagonal:.3f} m, or the car could "
            "start inside an obstacle"
        )
    if abs(car["camera_offset"]) >= car["length"] / 2:
        raise ValueError(
            f"config['car']['camera_offset'] = {car['camera_offset']!r} is not allowed: the camera "
            f"must sit inside the car, |offset| < length / 2 = {car['length'] / 2!r}"
        )


def build_config(
    overrides: Mapping[str, Any] | None = None,
    base: Mapping[str, Any] | None = None,
    schema: Mapping[str, Any] = SCHEMA,
) -> dict[str, Any]:
    """Merge ``overrides`` into ``base`` (default: the defaults of ``schema``) and validate."""
    config = merge_config(defaults(schema) if base is None else base, overrides, schema)
    validate_config(config, schema)
    return config
