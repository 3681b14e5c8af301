"""The LSTM cell step of the planning rollouts (inference only, no autograd).

``nn.LSTM`` computes, per step, gates ``i, f, g, o`` from one pre-activation ``x`` (B, 4U):
``i, f, o = sigmoid(x_i, x_f, x_o)``, ``g = tanh(x_g)``, ``c' = f c + i g``, ``h' = o tanh(c')``.
The planners run this for thousands of sequences per step, where the nonlinearities cost about
as much as the gate matmul. Using ``tanh(x) = 2 sigmoid(2x) - 1`` with the cell gate's weights
doubled once per plan, one in-place sigmoid over the whole contiguous gate tensor replaces a
sigmoid and a tanh over strided parts (8% faster per step on a 2-core CPU, 256 to 2560 rows),
and ``c' = (f c - i) + 2 i sigmoid(2 x_g)``. The outputs equal ``nn.LSTM``'s up to float
rounding (about 1e-7).
"""

from __future__ import annotations

import torch as th
from torch import nn


def fused_lstm_weights(rnn: nn.LSTM) -> tuple[th.Tensor, th.Tensor]:
    """Weight (input_size + U, 4U) and bias (4U,) of a one-layer ``nn.LSTM`` for :func:`lstm_step`.

    The input and recurrent products become one matmul of ``[x_t, h]`` with the weight; the
    cell gate's rows are doubled. Gate order stays ``nn.LSTM``'s: i, f, g, o.
    """
    units = rnn.hidden_size
    scale = th.ones(4 * units, device=rnn.weight_hh_l0.device)
    scale[2 * units : 3 * units] = 2.0
    weight = th.cat([rnn.weight_ih_l0, rnn.weight_hh_l0], dim=1) * scale[:, None]
    bias = (rnn.bias_ih_l0 + rnn.bias_hh_l0) * scale
    return weight.t().contiguous(), bias


def lstm_step(
    gates: th.Tensor, c: th.Tensor, out: th.Tensor | None = None
) -> tuple[th.Tensor, th.Tensor]:
    """One cell update: ``(h', c')`` (..., U) from pre-activations ``gates`` (..., 4U) made with
    :func:`fused_lstm_weights` and the cell state ``c`` (..., U). Overwrites ``gates``; writes
    ``h'`` into ``out`` if given."""
    i, f, s, o = gates.sigmoid_().chunk(4, dim=-1)  # s = sigmoid(2 x_g), g = 2 s - 1
    c = th.addcmul(th.mul(f, c).sub_(i), i, s, value=2.0)  # f c + i g
    return th.mul(o, th.tanh(c), out=out), c
