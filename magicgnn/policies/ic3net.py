"""IC3Net (Singh, Jain and Sukhbaatar, ICLR 2019): CommNet plus a learned per-agent send gate.

The gate is an extra binary action drawn from the new hidden state :math:`h_i^t`; it is kept in
the recurrent state and decides whether agent :math:`i` sends :math:`h_i^t` at the next step,
as in IC3Net's trainer (which passes the last gate action back through ``info["comm_action"]``).
A reset state has every gate closed, so nobody sends on an episode's first step (as in the
original, which starts each episode with ``comm_action = 0``).
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from . import register
from .base import State
from .comm_ops import BinaryGate
from .commnet import CommNet
from .._checks import check_bool


@register("ic3net")
class IC3Net(CommNet):
    r"""CommNet whose senders are chosen by a learned gate :math:`\gamma_j \in \{0, 1\}`:

    .. math::
        u_i &= C\Big(\frac{1}{n_\text{alive} - 1} \sum_{j \ne i} g_{ij} h_j^{t-1}\Big), \qquad
        g_{ij} = \text{alive}_i\, \text{alive}_j\, \gamma_j^{t-1} \\
        \gamma_i^t &\sim \mathrm{softmax}(W_g h_i^t + b_g)

    The gate's ``aux_log_prob``, ``aux_entropy`` and ``aux_actions`` (all :math:`(B, N)`) are
    returned for the trainer's policy-gradient loss; in ``eval()`` the gate is the argmax.

    ``graphs`` is :math:`(K, B, N, N)`: the gated, alive-masked complete graph without
    self-loops, column :math:`j` set when :math:`j` sent.

    Args:
        obs_dim (int): observation size :math:`D`.
        num_actions (int): number of discrete actions :math:`A`.
        hidden_size (int, optional): size of :math:`h` and :math:`c`. (default: :obj:`128`)
        comm_passes (int, optional): communication passes per step. (default: :obj:`1`)
        force_gate (bool, optional): every alive agent always sends, from the first step on,
            and there is no gate head or aux output (the paper's Traffic Junction runs; the
            original still closes all gates on each episode's first step). (default: :obj:`False`)
        value_input, value_hidden: as in :class:`CommNet`.

    Shapes:
        - **state:** ``(h, c, gate)`` with h, c :math:`(B, N, H)` and gate :math:`(B, N)`
          (the last decision, 1 = send).
    """

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 128,
                 comm_passes: int = 1, force_gate: bool = False, value_input: str = "agent",
                 value_hidden: int = 128):
        super().__init__(obs_dim, num_actions, hidden_size=hidden_size, comm_passes=comm_passes,
                         value_input=value_input, value_hidden=value_hidden)
        self.force_gate = check_bool("force_gate", force_gate)
        self.gate = None if force_gate else BinaryGate(hidden_size)

    def state_shapes(self):
        return [(self.hidden_size,), (self.hidden_size,), ()]

    def _senders(self, state: State, alive: Tensor) -> Tensor:
        if self.force_gate:
            return alive
        return alive * state[2]

    def _extra_outputs(self, h: Tensor, state: State, aux_actions: Optional[Tensor]):
        if self.force_gate:
            return (torch.ones_like(state[2]),), None, None, None
        gate, actions, log_prob, entropy = self.gate(h, deterministic=not self.training,
                                                     actions=aux_actions)
        return (gate.detach(),), log_prob, entropy, actions

    def _repr_options(self) -> str:
        return f"{super()._repr_options()}, force_gate={self.force_gate}"
