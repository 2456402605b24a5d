"""CommNet (Sukhbaatar, Szlam and Fergus, NeurIPS 2016) in its recurrent form from IC3Net's code.

Each agent's communication vector is the mean of the other alive agents' hidden states from the
previous step; it is projected and added to the encoded observation before the LSTM cell.
IC3Net (``ic3net.py``) and TarMAC-IC3Net (``tarmac_ic3net.py``) subclass this module and change
who sends (a learned gate) and how messages are combined (attention).
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from . import register
from .base import CommPolicy, PolicyOutput, State
from ..nn.masks import pair_mask
from .._checks import positive_int
from ..nn._validation import check_state
from .encoders import RecurrentEncoder
from .heads import ActorCriticHeads


@register("commnet")
class CommNet(CommPolicy):
    r"""CommNet with an LSTM core, parameters shared across agents.

    .. math::
        x_i &= W_e o_i + b_e \\
        u_i &= C\Big(\frac{1}{n_\text{alive} - 1} \sum_{j \ne i} g_{ij} h_j^{t-1}\Big),
        \qquad g_{ij} = \text{alive}_i\, \text{alive}_j \\
        h_i^t, c_i^t &= \mathrm{LSTMCell}(x_i + u_i, (h_i^{t-1}, c_i^{t-1})) \\
        \pi_i &= \mathrm{softmax}(W_\pi h_i^t), \qquad V_i = w_V^\top h_i^t

    With ``comm_passes`` :math:`K > 1` the communicate-then-LSTM step repeats :math:`K` times on
    the same observation (IC3Net's code), each pass with its own :math:`C_k`.

    ``graphs`` is :math:`(K, B, N, N)`: the alive-masked complete graph without self-loops
    (all zero when ``comm_blocked``, where :math:`u_i = C(0)`).

    Args:
        obs_dim (int): observation size :math:`D`.
        num_actions (int): number of discrete actions :math:`A`.
        hidden_size (int, optional): size of :math:`h` and :math:`c`. (default: :obj:`128`)
        comm_passes (int, optional): communication passes per step. (default: :obj:`1`)
        value_input (str, optional): ``"agent"``, the value head on the agent's own features (the
            paper's), or ``"mean"``, a centralised critic that also reads the mean over the agents
            present (:class:`~magicgnn.policies.heads.ActorCriticHeads`; not in the paper).
            (default: :obj:`"agent"`)
        value_hidden (int, optional): the ``"mean"`` critic's hidden size. (default: :obj:`128`)

    Shapes:
        - **input:** obs :math:`(B, N, D)`, state ``(h, c)`` each :math:`(B, N, H)`,
          alive :math:`(B, N)` bool
        - **output:** :class:`PolicyOutput` with logits :math:`(B, N, A)`, value :math:`(B, N)`
    """

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 128,
                 comm_passes: int = 1, value_input: str = "agent", value_hidden: int = 128):
        super().__init__(obs_dim, num_actions)
        self.hidden_size = positive_int("hidden_size", hidden_size)
        self.comm_passes = positive_int("comm_passes", comm_passes)
        self.core = RecurrentEncoder(obs_dim, hidden_size)
        self.comm_proj = nn.ModuleList(nn.Linear(hidden_size, hidden_size) for _ in range(comm_passes))
        self.heads = ActorCriticHeads(hidden_size, num_actions, value_input=value_input,
                                      value_hidden=value_hidden)

    # --- hooks the gated subclasses override -------------------------------------------------
    def _senders(self, state: State, alive: Tensor) -> Tensor:
        """Who may send this step, [B, N] float."""
        return alive

    def _combine(self, h: Tensor, senders: Tensor, alive: Tensor) -> Tuple[Tensor, Tensor]:
        """Messages received by each agent and the graph they travelled on."""
        g = pair_mask(alive, senders, self_loops=False)  # [B, N, N]
        # IC3Net's "avg" mode: divide by the number of other alive agents (silent ones count).
        denom = (alive.sum(-1) - 1.0).clamp_min(1.0).view(-1, 1, 1)  # [B, 1, 1]
        return torch.bmm(g, h) / denom, g  # [B, N, H], [B, N, N]

    def _extra_outputs(self, h: Tensor, state: State, aux_actions: Optional[Tensor]):
        """(extra state entries, aux_log_prob, aux_entropy, aux_actions)."""
        return (), None, None, None

    # --- interface ---------------------------------------------------------------------------
    def initial_state(self, batch_size: int, num_agents: int) -> State:
        p = self.heads.value_head.weight
        return tuple(torch.zeros(batch_size, num_agents, *t, dtype=p.dtype, device=p.device)
                     for t in self.state_shapes())

    def forward(self, obs: Tensor, state: State, alive: Optional[Tensor] = None,
                aux_actions: Optional[Tensor] = None) -> PolicyOutput:
        alive = self.check_inputs(obs, alive)
        B, N, _ = obs.shape
        check_state(state, B, N, self.state_shapes())
        a = alive.to(obs.dtype)  # [B, N]
        x = self.core.encode(obs)  # [B, N, H]
        h, c = state[0], state[1]
        senders = self._senders(state, a)  # [B, N]
        graphs = []
        for proj in self.comm_proj:
            if self.comm_blocked:
                comm, g = torch.zeros_like(h), h.new_zeros(B, N, N)
            else:
                comm, g = self._combine(h, senders, a)
            graphs.append(g)
            h, c = self.core.step(x + proj(comm), h, c)
        logits, value = self.heads(h, alive)
        extra, log_prob, entropy, actions = self._extra_outputs(h, state, aux_actions)
        return PolicyOutput(logits=logits, value=value, state=(h, c, *extra),
                            graphs=torch.stack(graphs), aux_log_prob=log_prob,
                            aux_entropy=entropy, aux_actions=actions)

    def _repr_options(self) -> str:
        return f"hidden_size={self.hidden_size}, comm_passes={self.comm_passes}"

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.obs_dim}, {self.num_actions}, {self._repr_options()}"
                f"{self.heads.repr_options()})")
