"""Config defaults, nested merging and validation errors (highway-env style)."""

from __future__ import annotations

import gymnasium as gym
import pytest

import gcg_envs  # noqa: F401  (registers the ids)
from gcg_envs.config import SCHEMA, Param, build_config, default_config


def _walk(schema, path=()):
    for key, spec in schema.items():
        if isinstance(spec, Param):
            yield (*path, key), spec
        else:
            yield from _walk(spec, (*path, key))


def test_defaults_match_the_paper_setup():
    config = default_config()
    assert config["speed"] == 2.0
    assert config["max_steering"] == 30.0
    assert config["dt"] == 0.25
    assert config["observation"] == {
        "type": "image",
        "width": 64,
        "height": 36,
        "frame_stack": 4,
        "fov": 120.0,
        "max_range": 30.0,
    }
    assert config["clutter"]["count"] == 21
    assert config["max_episode_steps"] == 1000
    assert config["reward"] == {"distance_weight": 1.0, "collision_penalty": 0.0}


def test_every_key_has_unit_doc_and_a_valid_default():
    for path, spec in _walk(SCHEMA):
        assert spec.doc, path
        assert isinstance(spec.unit, str), path
        assert spec.check(spec.default) is None, path
    build_config()


def test_default_config_returns_a_fresh_copy():
    a = default_config()
    a["observation"]["width"] = 5
    assert default_config()["observation"]["width"] == 64


def test_nested_override_keeps_the_other_keys():
    env = gym.make("GCGHallway-v0", config={"observation": {"width": 32}})
    obs_config = env.unwrapped.config["observation"]
    assert obs_config["width"] == 32 and obs_config["height"] == 36
    assert env.observation_space.shape == (36, 32, 4)
    env.close()


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"speeed": 2.0}, "unknown key config['speeed']"),
        ({"observation": {"colour": 1}}, "unknown key config['observation']['colour']"),
        ({"speed": -1.0}, "config['speed'] = -1.0 is not allowed"),
        ({"speed": float("nan")}, "config['speed'] = nan"),
        ({"observation": {"width": 0}}, "config['observation']['width'] = 0"),
        ({"observation": {"width": 64.0}}, "an integer in [4, 1024]"),
        ({"observation": {"type": "rgb"}}, "one of ['image', 'depth']"),
        ({"mode": "forever"}, "one of ['reset', 'lifelong']"),
        ({"action": {"type": "continuous", "steering": [-1, 1]}}, "must be None"),
        ({"action": {"type": "discrete", "steering": [2.0]}}, "numbers in [-1, 1]"),
        ({"action": {"type": "discrete", "steering": []}}, "non-empty list"),
        ({"action": {"speed_range": [3.0, 1.0]}}, "[min, max] with 0 <= min < max"),
        ({"action": {"type": "discrete", "speed_range": [0.5, 4.0]}}, "speed control"),
        ({"clutter": {"min_size": 0.9, "max_size": 0.5}}, "config['clutter']['min_size']"),
        ({"car": {"wheelbase": 3.0}}, "config['car']['wheelbase']"),
        ({"car": {"camera_offset": 1.5}}, "config['car']['camera_offset']"),
        ({"max_substep_distance": 0.5, "car": {"width": 0.8}}, "config['max_substep_distance']"),
        ({"clutter": {"spawn_clearance": 0.5}}, "config['clutter']['spawn_clearance']"),
        ({"observation": 3}, "config['observation'] must be a dict"),
        # GCGForest3D-v0's keys are its own: the base config does not know them.
        ({"forest": {"trees": 10}}, "unknown key config['forest']; allowed keys: ['action'"),
    ],
)
def test_bad_config_names_key_value_and_what_is_allowed(overrides, fragment):
    with pytest.raises(ValueError) as info:
        gym.make("GCGHallway-v0", config=overrides)
    assert fragment in str(info.value)


def test_the_base_schema_knows_no_env_specific_keys():
    assert "forest" not in SCHEMA and "forest" not in default_config()
    for env_id in ("GCGHallway-v0", "GCGHallwayDiscrete-v0", "GCGHallwayEmpty-v0"):
        assert set(gym.make(env_id).unwrapped.config) == set(SCHEMA)


def test_variants_default_config():
    discrete = gym.make("GCGHallwayDiscrete-v0")
    assert discrete.action_space == gym.spaces.Discrete(3)
    empty = gym.make("GCGHallwayEmpty-v0")
    empty.reset(seed=0)
    assert len(empty.unwrapped.layout.circles) + len(empty.unwrapped.layout.boxes) == 0
    # A variant's default can still be overridden.
    back = gym.make("GCGHallwayDiscrete-v0", config={"action": {"type": "continuous"}})
    assert back.action_space.shape == (1,)
