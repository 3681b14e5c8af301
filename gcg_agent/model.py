"""The generalized computation graph: ``G(o_t, a_t .. a_{t+H-1}) -> (y_hat[H], b_hat[H])``.

:class:`GCGNetwork` is one graph (Kahn et al., ICRA 2018, https://arxiv.org/abs/1709.10489): an
observation encoder (an SB3 features extractor, then an MLP) gives the initial state of an LSTM
that runs over the embedded future actions; per-step heads read its output. ``y_hat`` is a
collision logit (collision presets) and ``b_hat`` a value (value presets).

:class:`GCGModel` holds B such networks, a bootstrap ensemble (Kahn et al. 2017,
https://arxiv.org/abs/1702.01182); B = 1 is the GCG paper's single model. The y-hat heads may
have dropout before their last layer, kept on for M passes when planning. Every caller sees the
same interface whatever B and M are: states and outputs carry a leading member (or sample) axis.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

__all__ = ["GCGModel", "GCGNetwork", "State"]

#: LSTM initial state (h0, c0), each (B, N, U): B members, N observations, U units.
State = tuple[th.Tensor, th.Tensor]


class GCGNetwork(nn.Module):
    """One graph ``G(obs, actions[H]) -> (y_hat[H], b_hat[H])``.

    :param features_extractor: SB3 features extractor of the (preprocessed) observation.
    :param action_space: ``Box`` (actions in [-1, 1]) or ``Discrete`` (one-hot inputs).
    :param obs_net_arch: hidden sizes of the MLP after the features extractor.
    :param action_net_arch: hidden sizes of the per-step action embedding.
    :param rnn_units: LSTM hidden size U; its initial (h, c) comes from the observation.
    :param head_net_arch: hidden sizes of the y-hat and b-hat heads.
    :param activation_fn: activation between layers.
    :param dropout: drop probability before the last layer of the y-hat head (0: none).
    """

    def __init__(
        self,
        features_extractor: BaseFeaturesExtractor,
        action_space: spaces.Space,
        obs_net_arch: list[int],
        action_net_arch: list[int],
        rnn_units: int = 64,
        head_net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        head_net_arch = [32] if head_net_arch is None else head_net_arch
        self.features_extractor = features_extractor
        # Convolutions train about 25% faster on CPU with channels-last weights and inputs.
        self.channels_last = any(isinstance(m, nn.Conv2d) for m in features_extractor.modules())
        if self.channels_last:
            features_extractor.to(memory_format=th.channels_last)  # type: ignore[call-overload]
        self.n_actions = int(action_space.n) if isinstance(action_space, spaces.Discrete) else 0
        action_in = self.n_actions or int(np.prod(action_space.shape))  # type: ignore[arg-type]
        obs_layers = create_mlp(features_extractor.features_dim, -1, obs_net_arch, activation_fn)
        self.obs_net = nn.Sequential(*obs_layers)
        obs_out = obs_net_arch[-1] if obs_net_arch else features_extractor.features_dim
        self.initial_state = nn.Linear(obs_out, 2 * rnn_units)
        self.action_net = nn.Sequential(*create_mlp(action_in, -1, action_net_arch, activation_fn))
        action_out = action_net_arch[-1] if action_net_arch else action_in
        self.rnn = nn.LSTM(action_out, rnn_units, batch_first=True)
        y_layers = create_mlp(rnn_units, 1, head_net_arch, activation_fn)
        if dropout:
            y_layers.insert(len(y_layers) - 1, nn.Dropout(dropout))
        self.y_head = nn.Sequential(*y_layers)
        self.b_head = nn.Sequential(*create_mlp(rnn_units, 1, head_net_arch, activation_fn))
        self.rnn_units = rnn_units

    def encode(self, inputs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Initial LSTM state (h0, c0), each (N, U), of preprocessed observations (N, ...), or
        a dict of them by key (Dict spaces)."""
        features = self.features_extractor(inputs)
        h0, c0 = self.initial_state(self.obs_net(features)).chunk(2, dim=-1)
        return th.tanh(h0).contiguous(), c0.contiguous()

    def action_inputs(self, actions: th.Tensor) -> th.Tensor:
        """The action embedding's inputs for actions (..., A) in the model's action format:
        one-hot vectors (..., n) for Discrete actions (stored as their index), else unchanged."""
        if not self.n_actions:
            return actions
        return nn.functional.one_hot(actions[..., 0].long(), self.n_actions).float()

    def core(self, h0: th.Tensor, c0: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """LSTM outputs (N, H, U) from (h0, c0) (N, U) over ``actions`` (N, H, A)."""
        embedded = self.action_net(self.action_inputs(actions))
        out, _ = self.rnn(embedded, (h0[None].contiguous(), c0[None].contiguous()))
        return out

    def forward(
        self, h0: th.Tensor, c0: th.Tensor, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """y_hat, b_hat (N, H) from (h0, c0) (N, U) over ``actions`` (N, H, A)."""
        out = self.core(h0, c0, actions)
        return self.y_head(out)[..., 0], self.b_head(out)[..., 0]

    def dropout_logits(self, out: th.Tensor, scales: th.Tensor) -> th.Tensor:
        """Collision logits (M, N, H) of M dropout passes over LSTM outputs ``out`` (N, H, U).

        A pass drops the same hidden units for every sequence and step (one sampled network
        per pass, as MC dropout samples weights), so the passes share the head up to its last
        layer: ``scales`` (hidden, M) are the kept units' scales, 0 or 1 / (1 - p).
        """
        *hidden_layers, last = (m for m in self.y_head if not isinstance(m, nn.Dropout))
        x = out
        for layer in hidden_layers:
            x = layer(x)
        assert isinstance(last, nn.Linear)
        weights = last.weight[0][:, None] * scales  # (hidden, M)
        return (x @ weights + last.bias).permute(2, 0, 1)


class GCGModel(nn.Module):
    """B :class:`GCGNetwork` members evaluated together (B = 1: the GCG paper's model).

    :param make_member: builds one member; called B times.
    :param ensemble_size: B.
    :param dropout: drop probability of the members' y-head dropout (0: none); with dropout,
        planning samples M passes per member (:meth:`dropout_scales`).
    """

    def __init__(
        self, make_member: Callable[[], GCGNetwork], ensemble_size: int = 1, dropout: float = 0.0
    ) -> None:
        super().__init__()
        self.members = nn.ModuleList(make_member() for _ in range(ensemble_size))
        self.dropout = float(dropout)
        self.channels_last = self.members[0].channels_last

    def __len__(self) -> int:
        return len(self.members)

    @property
    def _members(self) -> list[GCGNetwork]:
        """``members`` as the type checker should see it (the ModuleList itself)."""
        return cast("list[GCGNetwork]", self.members)

    def encode(self, inputs: PyTorchObs) -> State:
        """Initial LSTM states (h0, c0), each (B, N, U), of preprocessed observations."""
        states = [member.encode(inputs) for member in self._members]
        return th.stack([s[0] for s in states]), th.stack([s[1] for s in states])

    def forward(self, state: State, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Every member's y_hat, b_hat (B, N, H) from ``state`` over ``actions`` (N, H, A),
        with dropout as in the current mode (training)."""
        outputs = [m(state[0][i], state[1][i], actions) for i, m in enumerate(self._members)]
        return th.stack([y for y, _ in outputs]), th.stack([b for _, b in outputs])

    def dropout_scales(
        self, passes: int, generator: th.Generator, device: th.device
    ) -> th.Tensor | None:
        """Kept-unit scales (B, hidden, M) of M dropout passes, 0 or 1 / (1 - p); None
        without dropout (one pass, the heads as they are)."""
        if not self.dropout:
            return None
        last = self._members[0].y_head[-1]
        assert isinstance(last, nn.Linear)
        shape = (len(self), last.in_features, passes)
        keep = th.rand(shape, generator=generator, device=device) >= self.dropout
        return keep.float() / (1.0 - self.dropout)

    @th.no_grad()
    def rollout(
        self,
        state: State,
        actions: th.Tensor,
        scales: th.Tensor | None,
        values: bool,
        chunk: int = 1024,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Planning forward: collision logit samples and the first member's b-hat.

        :param state: (h0, c0), each (B, 1, U) (one observation, shared by every sequence) or
            (B, n, U).
        :param actions: candidate sequences (n, H, A) in the model's action format.
        :param scales: dropout scales from :meth:`dropout_scales`, or None (no dropout).
        :param values: also return b-hat (value presets have one member).
        :param chunk: sequences per LSTM call: blocks of about a thousand keep the gates in
            cache (docs/benchmarks.md, planner latency); a row's outputs do not depend on it
            beyond float rounding.
        :return: logits (B M, n, H) and b_hat (n, H) or None.
        """
        n = actions.shape[0]
        samples, b_hat = [], None
        for i, member in enumerate(self._members):
            h0, c0 = (s[i].expand(n, -1) for s in state)
            logits, b_parts = [], []
            for start in range(0, n, chunk):
                rows = slice(start, start + chunk)
                out = member.core(h0[rows], c0[rows], actions[rows])
                if scales is None:
                    logits.append(member.y_head(out)[..., 0][None])
                else:
                    logits.append(member.dropout_logits(out, scales[i]))
                if values and i == 0:
                    b_parts.append(member.b_head(out)[..., 0])
            samples.append(th.cat(logits, dim=1))
            if b_parts:
                b_hat = th.cat(b_parts)
        return th.cat(samples), b_hat
