"""TarMAC-IC3Net: TarMAC's targeted attention (Das et al., ICML 2019) over IC3Net's gated messages,
as the MAGIC paper's baseline (its ``tar_comm.py`` with the IC3Net gate).

Each sender broadcasts a signature key :math:`k_j` and a value :math:`v_j`; each receiver forms a
query :math:`q_i` and attends over the agents whose gate is open, itself included.
"""
from __future__ import annotations

import math
from typing import Tuple

import torch
from torch import Tensor, nn

from . import register
from ..nn.masks import pair_mask
from .comm_ops import masked_softmax
from .._checks import positive_int
from .ic3net import IC3Net


@register("tarmac_ic3net")
class TarMACIC3Net(IC3Net):
    r"""IC3Net whose mean over senders is replaced by scaled dot-product soft attention:

    .. math::
        q_i = W_q h_i^{t-1},\; k_j = W_k h_j^{t-1},\; v_j = W_v h_j^{t-1}, \qquad
        g_{ij} = \text{alive}_i\, \text{alive}_j\, \gamma_j^{t-1} \\
        a_{ij} = \frac{g_{ij} \exp(q_i^\top k_j / \sqrt{d_k})}{\sum_k g_{ik} \exp(q_i^\top k_k / \sqrt{d_k})},
        \qquad u_i = C\Big(\sum_j a_{ij} v_j\Big)

    An alive receiver with no open sender receives zero (as in the original). The original code
    scales by :math:`\sqrt{H}` (hidden size) rather than :math:`\sqrt{d_k}`; we use TarMAC's
    :math:`\sqrt{d_k}`.

    ``graphs`` is :math:`(K, B, N, N)`: the gated, alive-masked complete graph *with*
    self-loops (an agent attends to its own message when its gate is open).

    Args:
        obs_dim (int): observation size :math:`D`.
        num_actions (int): number of discrete actions :math:`A`.
        hidden_size (int, optional): size of :math:`h`, :math:`c` and the values. (default: :obj:`128`)
        comm_passes (int, optional): communication passes per step. (default: :obj:`1`)
        force_gate (bool, optional): every alive agent always sends (plain TarMAC, no gate
            head). (default: :obj:`False`)
        key_channels (int, optional): size :math:`d_k` of keys and queries. (default: :obj:`16`)
        value_input, value_hidden: as in :class:`~magicgnn.policies.commnet.CommNet`.
    """

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 128,
                 comm_passes: int = 1, force_gate: bool = False, key_channels: int = 16,
                 value_input: str = "agent", value_hidden: int = 128):
        super().__init__(obs_dim, num_actions, hidden_size=hidden_size, comm_passes=comm_passes,
                         force_gate=force_gate, value_input=value_input, value_hidden=value_hidden)
        self.key_channels = positive_int("key_channels", key_channels)
        self.query = nn.Linear(hidden_size, key_channels)
        self.key = nn.Linear(hidden_size, key_channels)
        self.value = nn.Linear(hidden_size, hidden_size)

    def _combine(self, h: Tensor, senders: Tensor, alive: Tensor) -> Tuple[Tensor, Tensor]:
        g = pair_mask(alive, senders)  # [B, N, N]
        scores = torch.bmm(self.query(h), self.key(h).transpose(1, 2))  # [B, N, N]
        attn = masked_softmax(scores / math.sqrt(self.key_channels), g)  # [B, N, N]
        return torch.bmm(attn, self.value(h)), g  # [B, N, H]

    def _repr_options(self) -> str:
        return f"{super()._repr_options()}, key_channels={self.key_channels}"
