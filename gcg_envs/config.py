"""Configuration of the hallway environments: defaults, merging and validation.

Like highway-env, an environment is configured with a nested dict that is merged into
:func:`default_config`. Every key is declared once in :data:`SCHEMA` with its default, unit and
allowed range, so that the docs, the defaults and the error messages cannot drift apart.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["SCHEMA", "Param", "default_config", "merge_config", "validate_config"]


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


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _real(low: float, high: float, *, low_open: bool = False) -> Callable[[Any], str | None]:
    bracket = "(" if low_open else "["

    def check(value: Any) -> str | None:
        ok = _is_real(value) and (low < value if low_open else low <= value) and value <= high
        return None if ok else f"a finite number in {bracket}{low}, {high}]"

    return check


def _integer(low: int, high: int) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        ok = isinstance(value, int) and not isinstance(value, bool) and low <= value <= high
        return None if ok else f"an integer in [{low}, {high}]"

    return check


def _choice(*options: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        return None if value in options else f"one of {list(options)}"

    return check


def _steering_list(value: Any) -> str | None:
    allowed = "None or a non-empty list of distinct numbers in [-1, 1] (fractions of full steering)"
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not value:
        return allowed
    if not all(_is_real(v) and -1.0 <= v <= 1.0 for v in value) or len(set(value)) != len(value):
        return allowed
    return None


def _speed_range(value: Any) -> str | None:
    allowed = "None or [min, max] with 0 <= min < max <= 10 (m/s)"
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        return allowed
    low, high = value
    if not (_is_real(low) and _is_real(high) and 0.0 <= low < high <= 10.0):
        return allowed
    return None


#: Every configuration key, nested as in the config dict. Units follow highway-env's ``# [m]``.
SCHEMA: dict[str, Any] = {
    "observation": {
        "type": Param(
            "image",
            "",
            "'image' (camera-like grayscale) or 'depth' (ray distances)",
            _choice("image", "depth"),
        ),
        "width": Param(
            64,
            "rays / px",
            "number of rays across the field of view = image width",
            _integer(4, 1024),
        ),
        "height": Param(36, "px", "image height (ignored by 'depth')", _integer(4, 1024)),
        "frame_stack": Param(
            4,
            "frames",
            "frames stacked oldest first (image: channel axis; depth: concatenated)",
            _integer(1, 16),
        ),
        "fov": Param(120.0, "deg", "horizontal field of view of the camera", _real(1.0, 179.0)),
        "max_range": Param(
            30.0, "m", "ray length; farther surfaces read as this distance", _real(0.5, 200.0)
        ),
    },
    "action": {
        "type": Param(
            "continuous",
            "",
            "'continuous' (Box) or 'discrete' (Discrete)",
            _choice("continuous", "discrete"),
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
        _choice("reset", "lifelong"),
    ),
    "max_episode_steps": Param(
        1000, "steps", "episode truncated after this many steps", _integer(1, 10_000_000)
    ),
    "dt": Param(0.25, "s", "simulated time per env step", _real(0.01, 2.0)),
    "max_substep_distance": Param(
        0.25,
        "m",
        "longest move of the car per physics sub-step "
        "(sets the number of sub-steps; keeps walls tunnel-proof)",
        _real(0.01, 0.5),
    ),
    "speed": Param(
        2.0, "m/s", "forward speed when `speed_range` is None", _real(0.0, 10.0, low_open=True)
    ),
    "max_steering": Param(30.0, "deg", "steering angle at action +-1", _real(1.0, 60.0)),
    "car": {
        "length": Param(2.0, "m", "car body length", _real(0.5, 4.0)),
        "width": Param(1.2, "m", "car body width", _real(0.3, 2.5)),
        "wheelbase": Param(1.4, "m", "axle distance of the kinematic bicycle", _real(0.3, 4.0)),
        "camera_offset": Param(
            0.5, "m", "camera position ahead of the car centre", _real(-2.0, 2.0)
        ),
    },
    "clutter": {
        "count": Param(
            21, "obstacles", "obstacles placed at every reset (0: empty hallway)", _integer(0, 200)
        ),
        "min_size": Param(0.3, "m", "smallest obstacle diameter / box side", _real(0.05, 2.0)),
        "max_size": Param(1.0, "m", "largest obstacle diameter / box side", _real(0.05, 2.0)),
        "box_fraction": Param(
            0.5,
            "",
            "fraction of the obstacles that are boxes (rounded half up), the rest circles",
            _real(0.0, 1.0),
        ),
        "spawn_clearance": Param(
            4.0, "m", "no obstacle within this distance of the spawn point", _real(0.0, 20.0)
        ),
        "gap_margin": Param(
            0.5, "m", "the free passage is at least car width + this everywhere", _real(0.0, 2.0)
        ),
    },
    "reward": {
        "distance_weight": Param(1.0, "1/m", "reward per metre driven forward", _real(-1e6, 1e6)),
        "collision_penalty": Param(
            0.0, "", "subtracted from the reward on a collision step", _real(-1e6, 1e6)
        ),
    },
    "forest": {
        "trees": Param(
            40, "trees", "GCGForest3D-v0 only: tree trunks placed at every reset", _integer(0, 300)
        ),
        "min_diameter": Param(
            0.3, "m", "GCGForest3D-v0 only: thinnest trunk diameter", _real(0.05, 3.0)
        ),
        "max_diameter": Param(
            0.8, "m", "GCGForest3D-v0 only: thickest trunk diameter", _real(0.05, 3.0)
        ),
        "half_size": Param(
            20.0,
            "m",
            "GCGForest3D-v0 only: half side of the fenced square forest, centred on the origin",
            _real(5.0, 100.0),
        ),
        "max_yaw_rate": Param(
            60.0, "deg/s", "GCGForest3D-v0 only: yaw rate at steering action +-1", _real(1.0, 360.0)
        ),
    },
    "backup": {
        "speed": Param(
            1.0, "m/s", "lifelong mode: reverse speed after a collision", _real(0.0, 10.0)
        ),
        "duration": Param(3.0, "s", "lifelong mode: how long the car reverses", _real(0.0, 30.0)),
        "steering": Param(
            0.3,
            "fraction",
            "lifelong mode: random steering drawn uniformly in +- this fraction of full steering",
            _real(0.0, 1.0),
        ),
    },
}


def _defaults(schema: Mapping[str, Any]) -> dict[str, Any]:
    return {
        key: _defaults(spec) if isinstance(spec, Mapping) else copy.deepcopy(spec.default)
        for key, spec in schema.items()
    }


def default_config() -> dict[str, Any]:
    """Return a fresh copy of the default configuration (nested dict)."""
    return _defaults(SCHEMA)


def merge_config(
    base: Mapping[str, Any],
    overrides: Mapping[str, Any] | None,
    _schema: Mapping[str, Any] = SCHEMA,
    _path: str = "config",
) -> dict[str, Any]:
    """Merge ``overrides`` into a copy of ``base``, recursing into nested dicts.

    :raises ValueError: an override key that the schema does not know, or a dict given for a
        plain key (or the reverse).
    """
    merged = copy.deepcopy(dict(base))
    if overrides is None:
        return merged
    if not isinstance(overrides, Mapping):
        raise ValueError(f"{_path} must be a dict, got {overrides!r}")
    for key, value in overrides.items():
        if key not in _schema:
            raise ValueError(f"unknown key {_path}[{key!r}]; allowed keys: {sorted(_schema)}")
        spec = _schema[key]
        if isinstance(spec, Mapping):
            merged[key] = merge_config(merged[key], value, spec, f"{_path}[{key!r}]")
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


def validate_config(config: Mapping[str, Any]) -> None:
    """Check every value of a merged config and the rules that tie keys together.

    :raises ValueError: naming the key, the bad value and what is allowed.
    """
    _check_values(config, SCHEMA, "config")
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
    clutter = config["clutter"]
    if clutter["min_size"] > clutter["max_size"]:
        raise ValueError(
            f"config['clutter']['min_size'] = {clutter['min_size']!r} is not allowed: must be "
            f"<= config['clutter']['max_size'] = {clutter['max_size']!r}"
        )
    forest = config["forest"]
    if forest["min_diameter"] > forest["max_diameter"]:
        raise ValueError(
            f"config['forest']['min_diameter'] = {forest['min_diameter']!r} is not allowed: must "
            f"be <= config['forest']['max_diameter'] = {forest['max_diameter']!r}"
        )
    car = config["car"]
    if car["wheelbase"] > car["length"]:
        raise ValueError(
            f"config['car']['wheelbase'] = {car['wheelbase']!r} is not allowed: must be <= "
            f"config['car']['length'] = {car['length']!r}"
        )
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
    overrides: Mapping[str, Any] | None = None, base: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Merge ``overrides`` into ``base`` (default: :func:`default_config`) and validate."""
    config = merge_config(default_config() if base is None else base, overrides)
    validate_config(config)
    return config
