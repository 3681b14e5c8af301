"""ConvEncoder: NatureCNN's layers by default, other strides by keyword, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import NatureCNN

import gcg_envs  # noqa: F401 - registers the env ids
from gcg_agent import GCG, ConvEncoder

IMAGES = spaces.Box(0, 255, (4, 36, 64), np.uint8)  # the hallway's stack, channel-first


def test_the_defaults_are_nature_cnn_layer_for_layer():
    ours, nature = ConvEncoder(IMAGES), NatureCNN(IMAGES, features_dim=256)
    assert ours.grid == (1, 4)
    ours.load_state_dict(nature.state_dict())  # the same parameter names and shapes
    x = th.rand(3, 4, 36, 64)
    assert th.equal(ours(x), nature(x))


def test_smaller_strides_keep_a_finer_grid():
    encoder = ConvEncoder(IMAGES, kernels=(6, 4, 3), strides=(3, 2, 1))
    assert encoder.grid == (2, 7)  # 36 x 64 -> 11 x 20 -> 4 x 9 -> 2 x 7
    assert encoder(th.rand(2, 4, 36, 64)).shape == (2, 256)
    assert ConvEncoder(IMAGES, filters=(8, 16), kernels=(5, 3), strides=(2, 2)).grid == (7, 14)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kernels": (8, 4)}, "of one length"),
        ({"filters": (), "kernels": (), "strides": ()}, "non-empty"),
        ({"strides": (4, 0, 1)}, "whole numbers >= 1"),
        ({"features_dim": 0}, "whole numbers >= 1"),
        ({"kernels": (8, 4, 12)}, r"convolution 2 \(kernel 12, stride 1\) leaves no pixel"),
    ],
)
def test_bad_layers_name_the_value_and_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ConvEncoder(IMAGES, **kwargs)


def test_vector_observations_are_rejected():
    with pytest.raises(ValueError, match="needs an image observation space"):
        ConvEncoder(spaces.Box(0.0, 30.0, (256,), np.float32))


def test_gcg_learns_saves_and_loads_with_the_encoder(tmp_path):
    kwargs = {"kernels": (6, 4, 3), "strides": (3, 2, 1)}
    model = GCG(
        "CnnPolicy",
        "GCGHallway-v0",
        num_samples=8,
        learning_starts=10,
        seed=0,
        policy_kwargs={
            "features_extractor_class": ConvEncoder,
            "features_extractor_kwargs": kwargs,
        },
    )
    assert model.policy.net_arch == [128]  # the paper's FC 128 after the encoder's FC 256
    assert model.policy.model.features_extractor.grid == (2, 7)
    model.learn(30)
    obs = model.env.reset()
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "m")
    loaded = GCG.load(tmp_path / "m", device="cpu")
    assert loaded.policy.model.features_extractor.grid == (2, 7)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], action)
