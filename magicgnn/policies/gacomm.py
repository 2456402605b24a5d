r"""GA-Comm (Liu et al., AAAI 2020, "Multi-Agent Game Abstraction via Graph Attention Neural
Network"), as the MAGIC paper's baseline (its ``baselines/ga_comm.py``), vectorised.

Two-stage attention after the LSTM step. Hard attention: for each receiver :math:`i`, a
bidirectional LSTM reads the sequence :math:`([h_i \| h_j])_{j \ne i}` over the other agents and
a linear layer plus a hard Gumbel-softmax decides each edge. Soft attention: scaled dot product
over the kept edges. The original builds the pair sequences with Python loops over agents; here
all receivers of all environments run as one batch of sequences (the recurrence steps over the
N - 1 positions), and each sequence holds only the alive others, so absent agents cannot
influence anyone.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor, nn

from . import register
from .base import CommPolicy, PolicyOutput, State
from ..nn.gumbel import gumbel_edge
from .comm_ops import masked_softmax
from .encoders import ActorCriticHeads, RecurrentEncoder, check_state, positive_int


@register("gacomm")
class GAComm(CommPolicy):
    r"""GA-Comm with an LSTM core, parameters shared across agents.

    .. math::
        h_i^t, c_i^t &= \mathrm{LSTMCell}(W_e o_i + b_e, (h_i^{t-1}, c_i^{t-1})) \\
        (z_{ij})_{j \ne i} &= \mathrm{BiLSTM}\big(([h_i \| h_j])_{j \ne i,\ j\ \text{alive}}\big), \qquad
        g_{ij} = \text{alive}_i\, \mathrm{GumbelSoftmax}_\text{hard}(W_h z_{ij})_1 \\
        a_{ij} &= g_{ij}\, \frac{\exp(q_i^\top k_j / \sqrt{d_k})}{\sum_{k} 1[g_{ik}]\exp(q_i^\top k_k / \sqrt{d_k})},
        \qquad m_i = \sum_j a_{ij} h_j \\
        \pi_i &= \mathrm{softmax}(W_\pi [h_i \| m_i]), \qquad V_i = w_V^\top [h_i \| m_i]

    The hard edges keep a straight-through gradient (:math:`a_{ij}` is multiplied by
    :math:`g_{ij}`), so the BiLSTM learns from the policy loss. ``eval()`` drops the Gumbel noise
    (argmax). Differences from the original: masked entries are left out of the softmax (the
    original multiplies scores by the hard mask, so dropped edges still add :math:`e^0` to the
    denominator), and absent agents are removed from the BiLSTM sequences. The BiLSTM reads the
    other agents in index order, so GA-Comm is **not** permutation equivariant (nor is the original).

    ``graphs`` is :math:`(1, B, N, N)`: the hard-attention graph, no self-loops, alive-masked
    (all zero when ``comm_blocked``, where :math:`m_i = 0`).

    Args:
        obs_dim (int): observation size :math:`D`.
        num_actions (int): number of discrete actions :math:`A`.
        hidden_size (int, optional): size of :math:`h` and :math:`c`. (default: :obj:`128`)
        key_channels (int, optional): size :math:`d_k` of soft-attention keys and queries.
            (default: :obj:`16`)
        hard_hidden_size (int, optional): hidden size of each BiLSTM direction; :obj:`None`
            means :math:`2H`, as in the original. (default: :obj:`None`)
        tau (float, optional): Gumbel-softmax temperature. (default: :obj:`1.0`)
    """

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 128,
                 key_channels: int = 16, hard_hidden_size: Optional[int] = None, tau: float = 1.0):
        super().__init__(obs_dim, num_actions)
        self.hidden_size = positive_int(hidden_size, "hidden_size")
        self.key_channels = positive_int(key_channels, "key_channels")
        self.hard_hidden_size = positive_int(2 * hidden_size if hard_hidden_size is None
                                             else hard_hidden_size, "hard_hidden_size")
        if not isinstance(tau, (int, float)) or isinstance(tau, bool) or not tau > 0:
            raise ValueError(f"tau: expected a positive float, got {tau!r}")
        self.tau = float(tau)
        self.core = RecurrentEncoder(obs_dim, hidden_size)
        self.hard_lstm = nn.LSTM(2 * hidden_size, self.hard_hidden_size, bidirectional=True)
        self.hard_head = nn.Linear(2 * self.hard_hidden_size, 2)
        self.query = nn.Linear(hidden_size, key_channels)
        self.key = nn.Linear(hidden_size, key_channels)
        self.heads = ActorCriticHeads(2 * hidden_size, num_actions)

    def initial_state(self, batch_size: int, num_agents: int) -> State:
        return self.core.initial_state(batch_size, num_agents)

    def _pair_lstm(self, h: Tensor, others: Tensor, valid: Tensor) -> Tensor:
        r"""The BiLSTM over each receiver's sequence ``([h_i || h_{others[i, t]}])_t``.

        Same function and parameters as ``self.hard_lstm`` on those sequences (packed to their
        valid prefix), computed step by step so that the input projection splits into a receiver
        and a sender part, :math:`W [h_i \| h_j] = W_r h_i + W_s h_j`: two ``[B, N]`` products
        instead of one per pair. ``valid`` ``[B, N, N-1]`` marks each sequence's prefix.
        Returns ``[B, N, N-1, 2 * hard_hidden_size]``.
        """
        B, N, H = h.shape
        T, hh = N - 1, self.hard_hidden_size
        lstm = self.hard_lstm
        idx = others.reshape(B, N * T, 1)
        outputs = []
        for suffix, steps in (("", range(T)), ("_reverse", range(T - 1, -1, -1))):
            w_ih = getattr(lstm, "weight_ih_l0" + suffix)  # [4hh, 2H]
            w_hh = getattr(lstm, "weight_hh_l0" + suffix)  # [4hh, hh]
            bias = getattr(lstm, "bias_ih_l0" + suffix) + getattr(lstm, "bias_hh_l0" + suffix)
            recv = h @ w_ih[:, :H].t() + bias  # [B, N, 4hh]
            send = h @ w_ih[:, H:].t()  # [B, N, 4hh]
            send = send.gather(1, idx.expand(-1, -1, 4 * hh)).view(B, N, T, 4 * hh)
            # time-major, unbound once: indexing per step would make backward allocate a full
            # [B*N, T, 4hh] gradient per step
            pre = (recv.unsqueeze(2) + send).reshape(B * N, T, 4 * hh).transpose(0, 1).unbind(0)
            z = h.new_zeros(B * N, hh)
            c = h.new_zeros(B * N, hh)
            out = [None] * T
            keep = valid.reshape(B * N, T, 1).to(h.dtype).transpose(0, 1)  # [T, B*N, 1]
            for t in steps:  # the recurrence over the sequence (N - 1 steps), batched over pairs
                gi, gf, gg, go = torch.addmm(pre[t], z, w_hh.t()).chunk(4, dim=-1)
                c = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
                z = torch.sigmoid(go) * torch.tanh(c)
                if suffix:  # reverse direction: start afresh at each sequence's last valid entry
                    c, z = c * keep[t], z * keep[t]
                out[t] = z
            outputs.append(torch.stack(out, dim=1))  # [B*N, T, hh]
        return torch.cat(outputs, dim=-1).view(B, N, T, 2 * hh)

    def edge_logits(self, h: Tensor, alive: Tensor) -> Tensor:
        """Two-channel hard-attention scores ``[B, N, N, 2]`` (row = receiver) from hidden
        states ``[B, N, H]``; entries of the diagonal and of absent agents are 0 (unused)."""
        B, N, H = h.shape
        if N == 1:
            return h.new_zeros(B, 1, 1, 2)
        # others[i, k] = k-th agent other than i, in index order: k + (k >= i).  [N, N-1]
        k = torch.arange(N - 1, device=h.device)
        others = k.unsqueeze(0) + (k.unsqueeze(0) >= torch.arange(N, device=h.device).unsqueeze(1)).long()
        others = others.unsqueeze(0).expand(B, N, N - 1)  # [B, N, N-1]
        sender_alive = alive.gather(1, others.reshape(B, -1)).view(B, N, N - 1) > 0
        # Alive senders first (stable, keeps index order): each sequence is then a valid prefix.
        order = torch.argsort((~sender_alive).long() * N + k, dim=-1, stable=True)
        others = others.gather(-1, order)
        valid = sender_alive.gather(-1, order)  # [B, N, N-1], a prefix of ones
        z = self._pair_lstm(h, others, valid)  # [B, N, N-1, 2hh]
        logits = self.hard_head(z)  # [B, N, N-1, 2], column k -> sender others[b, i, k]
        return h.new_zeros(B, N, N, 2).scatter(2, others.unsqueeze(-1).expand(-1, -1, -1, 2), logits)

    def hard_attention(self, h: Tensor, alive: Tensor) -> Tensor:
        """The hard-attention graph ``[B, N, N]``: no self-loops, alive-masked."""
        N = h.shape[1]
        edge = gumbel_edge(self.edge_logits(h, alive), tau=self.tau,
                           deterministic=not self.training)  # [B, N, N], straight-through 0/1
        off_diag = 1.0 - torch.eye(N, dtype=h.dtype, device=h.device)
        return edge * off_diag * alive.unsqueeze(-1) * alive.unsqueeze(-2)

    def forward(self, obs: Tensor, state: State, alive: Optional[Tensor] = None,
                aux_actions: Optional[Tensor] = None) -> PolicyOutput:
        alive = self.check_inputs(obs, alive)
        B, N, _ = obs.shape
        check_state(state, B, N, [(self.hidden_size,), (self.hidden_size,)])
        a = alive.to(obs.dtype)  # [B, N]
        h, c = self.core.step(self.core.encode(obs), state[0], state[1])  # [B, N, H]
        if self.comm_blocked:
            g, m = h.new_zeros(B, N, N), torch.zeros_like(h)
        else:
            g = self.hard_attention(h, a)  # [B, N, N]
            scores = torch.bmm(self.query(h), self.key(h).transpose(1, 2)) / math.sqrt(self.key_channels)
            attn = masked_softmax(scores, g) * g  # "* g": straight-through gradient to the edges
            m = torch.bmm(attn, h * a.unsqueeze(-1))  # [B, N, H]
        logits, value = self.heads(torch.cat([h, m], dim=-1))
        return PolicyOutput(logits=logits, value=value, state=(h, c), graphs=g.unsqueeze(0))

    def __repr__(self) -> str:
        return (f"GAComm({self.obs_dim}, {self.num_actions}, hidden_size={self.hidden_size}, "
                f"key_channels={self.key_channels}, hard_hidden_size={self.hard_hidden_size}, tau={self.tau})")
