"""Building blocks shared by the policies: the per-agent recurrent encoder and the action heads.

Every policy of the paper (MAGIC and its baselines) starts the same way: an observation encoder
:math:`e(o_i)` (one ``Linear``) feeding an ``LSTMCell`` whose parameters are shared by all agents.
These helpers run that core on ``[B, N, ...]`` tensors by folding agents into the batch.
"""
from __future__ import annotations

from typing import Tuple

from torch import Tensor, nn


def check_state(state, batch_size: int, num_agents: int, shapes, name: str = "state") -> None:
    """Raise ``ValueError`` unless ``state`` is a tuple whose tensors start with ``[B, N]`` and
    have the trailing ``shapes`` (one tuple per entry)."""
    if not isinstance(state, (tuple, list)) or len(state) != len(shapes):
        raise ValueError(f"{name}: expected a tuple of {len(shapes)} tensors, got {type(state).__name__}"
                         f" of length {len(state) if isinstance(state, (tuple, list)) else '?'}")
    for k, (s, tail) in enumerate(zip(state, shapes)):
        want = [batch_size, num_agents, *tail]
        if not isinstance(s, Tensor) or list(s.shape) != want:
            got = list(s.shape) if isinstance(s, Tensor) else type(s).__name__
            raise ValueError(f"{name}[{k}]: expected shape {want}, got {got}")


class RecurrentEncoder(nn.Module):
    r"""Observation encoder followed by an LSTM cell, shared across agents (paper eq. 3):

    .. math::
        x_i = W_e o_i + b_e, \qquad h_i^t, c_i^t = \mathrm{LSTMCell}(x_i + u_i, (h_i^{t-1}, c_i^{t-1}))

    where :math:`u_i` is an optional extra input (CommNet's communication vector).

    Args:
        obs_dim (int): observation size :math:`D`.
        hidden_size (int): size of :math:`x`, :math:`h` and :math:`c`.

    Shapes:
        - **encode:** obs :math:`(B, N, D)` -> :math:`(B, N, H)`
        - **step:** x :math:`(B, N, H)`, h, c :math:`(B, N, H)` -> h, c :math:`(B, N, H)`
    """

    def __init__(self, obs_dim: int, hidden_size: int):
        super().__init__()
        self.obs_encoder = nn.Linear(obs_dim, hidden_size)
        self.lstm_cell = nn.LSTMCell(hidden_size, hidden_size)

    def encode(self, obs: Tensor) -> Tensor:
        return self.obs_encoder(obs)

    def step(self, x: Tensor, h: Tensor, c: Tensor) -> Tuple[Tensor, Tensor]:
        B, N, H = x.shape
        h, c = self.lstm_cell(x.reshape(B * N, H), (h.reshape(B * N, H), c.reshape(B * N, H)))
        return h.view(B, N, H), c.view(B, N, H)


class ActorCriticHeads(nn.Module):
    r"""Policy and value heads on a per-agent feature :math:`z_i`:
    :math:`\text{logits}_i = W_\pi z_i + b_\pi`, :math:`V_i = w_V^\top z_i + b_V`.

    Shapes:
        z :math:`(B, N, F)` -> logits :math:`(B, N, A)`, value :math:`(B, N)`
    """

    def __init__(self, in_features: int, num_actions: int):
        super().__init__()
        self.policy_head = nn.Linear(in_features, num_actions)
        self.value_head = nn.Linear(in_features, 1)

    def forward(self, z: Tensor) -> Tuple[Tensor, Tensor]:
        return self.policy_head(z), self.value_head(z).squeeze(-1)


def check_bool(value, name: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected a bool, got {value!r}")
    return value


def positive_int(value, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return value
