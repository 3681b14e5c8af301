"""Image encoders for GCG policies: a convolution stack whose layers are set by keyword.

:class:`ConvEncoder` with its defaults is the GCG paper's (and SB3's ``NatureCNN``) encoder: conv
32/64/64 filters, kernels 8/4/3, strides 4/2/1, then one fully connected layer. On the hallway's
36 x 64 images those strides leave a 1 x 4 grid of features; smaller strides keep more of where
things are in the image, e.g. ``strides=(2, 2, 1)`` with ``kernels=(5, 3, 3)`` a 5 x 12 grid.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["ConvEncoder"]


class ConvEncoder(BaseFeaturesExtractor):
    """Convolutions (each followed by ReLU), flatten, then FC ``features_dim`` with ReLU.

    :param observation_space: channel-first images (SB3's policies transpose channel-last ones).
    :param features_dim: output size of the fully connected layer.
    :param filters: output channels of each convolution.
    :param kernels: square kernel size of each convolution [pixels].
    :param strides: stride of each convolution [pixels].
    :param normalized_image: the images are already floats in [0, 1] (SB3's flag).
    :raises ValueError: when the three lists differ in length or hold a value below 1, or when
        the image is too small for the stack (naming the layer that would leave no pixel).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 256,
        filters: Sequence[int] = (32, 64, 64),
        kernels: Sequence[int] = (8, 4, 3),
        strides: Sequence[int] = (4, 2, 1),
        normalized_image: bool = False,
    ) -> None:
        if not isinstance(observation_space, spaces.Box) or not is_image_space(
            observation_space, check_channels=False, normalized_image=normalized_image
        ):
            raise ValueError(
                f"ConvEncoder needs an image observation space, got {observation_space}"
            )
        layers = [tuple(filters), tuple(kernels), tuple(strides)]
        if len({len(x) for x in layers}) != 1 or not layers[0]:
            raise ValueError(
                f"filters {filters}, kernels {kernels} and strides {strides} must be non-empty "
                "and of one length (one entry per convolution)"
            )
        if any(int(v) != v or v < 1 for x in layers for v in x) or features_dim < 1:
            raise ValueError(
                f"filters {filters}, kernels {kernels}, strides {strides} and features_dim "
                f"{features_dim} must be whole numbers >= 1"
            )
        super().__init__(observation_space, features_dim)
        channels, height, width = observation_space.shape
        modules: list[nn.Module] = []
        for i, (out, kernel, stride) in enumerate(zip(*layers, strict=True)):
            height, width = (height - kernel) // stride + 1, (width - kernel) // stride + 1
            if height < 1 or width < 1:
                raise ValueError(
                    f"convolution {i} (kernel {kernel}, stride {stride}) leaves no pixel of the "
                    f"{observation_space.shape[1]} x {observation_space.shape[2]} image"
                )
            modules += [nn.Conv2d(channels, int(out), int(kernel), int(stride)), nn.ReLU()]
            channels = int(out)
        self.cnn = nn.Sequential(*modules, nn.Flatten())
        #: Height x width of the last convolution's output grid.
        self.grid = (height, width)
        self.linear = nn.Sequential(nn.Linear(channels * height * width, features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations))
