"""The no-communication baseline: each agent acts on its own recurrent encoding of its observations."""
from __future__ import annotations

import torch
from torch import Tensor

from . import register
from .base import CommPolicy, PolicyOutput, State
from .._checks import positive_int
from .encoders import RecurrentEncoder
from .heads import ActorCriticHeads


@register("no_comm")
class NoComm(CommPolicy):
    r"""Independent recurrent agents with shared parameters:

    .. math::
        h_i^t, c_i^t = \mathrm{LSTMCell}(W_e o_i + b_e, (h_i^{t-1}, c_i^{t-1})), \qquad
        \pi_i = \mathrm{softmax}(W_\pi h_i^t), \quad V_i = w_V^\top h_i^t

    ``graphs`` is empty, :math:`(0, B, N, N)`; ``comm_blocked`` changes nothing.

    Args:
        obs_dim (int): observation size :math:`D`.
        num_actions (int): number of discrete actions :math:`A`.
        hidden_size (int, optional): size of :math:`h` and :math:`c`. (default: :obj:`128`)
        value_input, value_hidden: as in :class:`~magicgnn.policies.commnet.CommNet`.

    Shapes:
        - **input:** obs :math:`(B, N, D)`, state ``(h, c)`` each :math:`(B, N, H)`, alive :math:`(B, N)`
        - **output:** logits :math:`(B, N, A)`, value :math:`(B, N)`, graphs :math:`(0, B, N, N)`
    """

    splits_readout = True  # the LSTM reads the observation only: recur + readout (CommPolicy)

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 128,
                 value_input: str = "agent", value_hidden: int = 128):
        super().__init__(obs_dim, num_actions)
        self.hidden_size = positive_int("hidden_size", hidden_size)
        self.core = RecurrentEncoder(obs_dim, hidden_size)
        self.heads = ActorCriticHeads(hidden_size, num_actions, value_input=value_input,
                                      value_hidden=value_hidden)

    def initial_state(self, batch_size: int, num_agents: int) -> State:
        return self.core.initial_state(batch_size, num_agents)

    def recur(self, obs: Tensor, state: State, alive: Tensor):
        h, c = self.core.step(self.core.encode(obs), state[0], state[1])
        return h, (h, c)

    def readout(self, h: Tensor, alive: Tensor) -> PolicyOutput:
        logits, value = self.heads(h, alive)
        B, N = h.shape[:2]
        return PolicyOutput(logits=logits, value=value, state=None, graphs=h.new_zeros(0, B, N, N))

    def __repr__(self) -> str:
        return (f"NoComm({self.obs_dim}, {self.num_actions}, hidden_size={self.hidden_size}"
                + self.heads.repr_options() + ")")
