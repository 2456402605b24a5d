r"""GA-Comm (Liu et al., AAAI 2020, "Multi-Agent Game Abstraction via Graph Attention Neural
Network"), as the MAGIC paper's baseline (its ``baselines/ga_comm.py``), vectorised.

Two-stage attention after the LSTM step. Hard attention: for each receiver :math:`i`, a
bidirectional LSTM reads the sequence :math:`([h_i \| h_j])_{j \ne i}` over the other agents and
a linear layer plus a hard Gumbel-softmax decides each edge. Soft attention: scaled dot product
over the kept edges. The original builds the pair sequences with Python loops over agents; here
both directions of all receivers of all environments run as one batch of sequences (one
recurrence over the N - 1 positions with a hand-written backward pass, ``_BiLSTMRecurrence``),
and each sequence holds only the alive others, so absent agents cannot influence anyone.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor, nn

from . import register
from .base import CommPolicy, PolicyOutput, State
from ..nn.gumbel import gumbel_edge
from ..nn.masks import pair_mask
from .comm_ops import masked_softmax
from .._checks import positive_int
from .encoders import RecurrentEncoder
from .heads import ActorCriticHeads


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
        value_input, value_hidden: as in :class:`~magicgnn.policies.commnet.CommNet`.
    """

    splits_readout = True  # the LSTM reads the observation only: recur + readout (CommPolicy)

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 128,
                 key_channels: int = 16, hard_hidden_size: Optional[int] = None, tau: float = 1.0,
                 value_input: str = "agent", value_hidden: int = 128):
        super().__init__(obs_dim, num_actions)
        self.hidden_size = positive_int("hidden_size", hidden_size)
        self.key_channels = positive_int("key_channels", key_channels)
        self.hard_hidden_size = positive_int("hard_hidden_size", 2 * hidden_size
                                             if hard_hidden_size is None else hard_hidden_size)
        if not isinstance(tau, (int, float)) or isinstance(tau, bool) or not tau > 0:
            raise ValueError(f"tau: expected a positive float, got {tau!r}")
        self.tau = float(tau)
        self.core = RecurrentEncoder(obs_dim, hidden_size)
        self.hard_lstm = nn.LSTM(2 * hidden_size, self.hard_hidden_size, bidirectional=True)
        self.hard_head = nn.Linear(2 * self.hard_hidden_size, 2)
        self.query = nn.Linear(hidden_size, key_channels)
        self.key = nn.Linear(hidden_size, key_channels)
        self.heads = ActorCriticHeads(2 * hidden_size, num_actions, value_input=value_input,
                                      value_hidden=value_hidden)

    def initial_state(self, batch_size: int, num_agents: int) -> State:
        return self.core.initial_state(batch_size, num_agents)

    def _pair_lstm(self, h: Tensor, others: Tensor, valid: Tensor) -> Tensor:
        r"""The BiLSTM over each receiver's sequence ``([h_i || h_{others[i, t]}])_t``.

        Same function and parameters as ``self.hard_lstm`` on those sequences (packed to their
        valid prefix). The input projection splits into a receiver and a sender part,
        :math:`W [h_i \| h_j] = W_r h_i + W_s h_j`: two ``[B, N]`` products instead of one per
        pair; the recurrence of both directions over all ``B N`` sequences is one
        :class:`_BiLSTMRecurrence` (a ``[2, B N]`` batch). ``valid`` ``[B, N, N-1]`` marks each
        sequence's prefix. Returns ``[B, N, N-1, 2 * hard_hidden_size]``.
        """
        B, N, H = h.shape
        T, hh = N - 1, self.hard_hidden_size
        lstm = self.hard_lstm
        w_ih = torch.stack([lstm.weight_ih_l0, lstm.weight_ih_l0_reverse])  # [2, 4hh, 2H]
        bias = torch.stack([lstm.bias_ih_l0 + lstm.bias_hh_l0,
                            lstm.bias_ih_l0_reverse + lstm.bias_hh_l0_reverse])  # [2, 4hh]
        flat = h.reshape(1, B * N, H).expand(2, -1, -1)
        recv = torch.baddbmm(bias.unsqueeze(1), flat, w_ih[:, :, :H].transpose(1, 2))  # [2, BN, 4hh]
        send = torch.bmm(flat, w_ih[:, :, H:].transpose(1, 2)).reshape(2 * B * N, 4 * hh)
        # row (s, d, b, i) of the input: sender others[b, i, s] of direction d's processing
        # order (the reverse direction reads the sequence backwards); one index_select (whose
        # backward is an index_add) builds it in the layout of the recurrence
        base = torch.arange(B, device=h.device).view(B, 1, 1) * N
        order = torch.stack([others, others.flip(-1)]) + base  # [2, B, N, T]
        order = order + torch.arange(2, device=h.device).view(2, 1, 1, 1) * (B * N)
        send = send.index_select(0, order.permute(3, 0, 1, 2).reshape(-1))
        pre = send.view(T, 2, B * N, 4 * hh) + recv  # [T, 2, BN, 4hh]
        keep = valid.reshape(B * N, T).to(h.dtype).t()  # [T, BN]
        keep = torch.stack([torch.ones_like(keep), keep.flip(0)], dim=1).unsqueeze(-1)  # [T, 2, BN, 1]
        w_hh = torch.stack([lstm.weight_hh_l0, lstm.weight_hh_l0_reverse])  # [2, 4hh, hh]
        z = _BiLSTMRecurrence.apply(pre, w_hh, keep)  # [T, 2, BN, hh], processing order
        z_fwd, z_rev = z.unbind(1)
        z = torch.cat([z_fwd, z_rev.flip(0)], dim=-1)  # [T, BN, 2hh], position order
        return z.transpose(0, 1).reshape(B, N, T, 2 * hh)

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
        return edge * off_diag * pair_mask(alive)

    def recur(self, obs: Tensor, state: State, alive: Tensor):
        h, c = self.core.step(self.core.encode(obs), state[0], state[1])  # [B, N, H]
        return h, (h, c)

    def readout(self, h: Tensor, alive: Tensor) -> PolicyOutput:
        B, N, _ = h.shape
        a = alive.to(h.dtype)  # [B, N]
        if self.comm_blocked:
            g, m = h.new_zeros(B, N, N), torch.zeros_like(h)
        else:
            g = self.hard_attention(h, a)  # [B, N, N]
            scores = torch.bmm(self.query(h), self.key(h).transpose(1, 2)) / math.sqrt(self.key_channels)
            attn = masked_softmax(scores, g) * g  # "* g": straight-through gradient to the edges
            m = torch.bmm(attn, h * a.unsqueeze(-1))  # [B, N, H]
        logits, value = self.heads(torch.cat([h, m], dim=-1), alive)
        return PolicyOutput(logits=logits, value=value, state=None, graphs=g.unsqueeze(0))

    def __repr__(self) -> str:
        return (f"GAComm({self.obs_dim}, {self.num_actions}, hidden_size={self.hidden_size}, "
                f"key_channels={self.key_channels}, hard_hidden_size={self.hard_hidden_size}, tau={self.tau}"
                + self.heads.repr_options() + ")")


class _BiLSTMRecurrence(torch.autograd.Function):
    r"""The recurrence of a bidirectional LSTM layer over a batch of sequences whose input
    projections are given, both directions in one ``[2, M]`` batch (``d = 0`` forward,
    ``d = 1`` reverse, each in its own processing order ``s = 0 .. T-1``):

    .. math::
        (i, f, g, o) &= (\sigma, \sigma, \tanh, \sigma)(p_{s,d} + W_{hh,d}\, z_{s-1,d}) \\
        c_{s,d} &= k_{s,d} (f \odot c_{s-1,d} + i \odot g), \qquad z_{s,d} = o \odot \tanh c_{s,d}

    with :math:`z_{-1} = c_{-1} = 0` and :math:`k \in \{0, 1\}` a keep mask (a zero restarts
    the state: the reverse direction of a padded sequence starts at its last valid entry).
    ``pre`` ``[T, 2, M, 4h]`` (gate order i, f, g, o, biases included), ``w_hh`` ``[2, 4h, h]``,
    ``keep`` ``[T, 2, M, 1]`` (no gradient). Returns ``z`` ``[T, 2, M, h]``.

    The same function as ``torch.nn.LSTM``'s cell applied step by step; the backward pass is
    written out (back-propagation through time, with the gradient of :math:`W_{hh}` as one
    batched product over all steps), so a step is a handful of batched operations instead of an
    autograd graph of ~20 nodes per direction, and the products with the zero initial state
    are skipped.
    """

    @staticmethod
    def forward(ctx, pre: Tensor, w_hh: Tensor, keep: Tensor) -> Tensor:
        pre = pre.contiguous()
        T, D, M, G = pre.shape
        h = G // 4
        acts = torch.empty_like(pre)  # activated gates of step s
        cs = pre.new_zeros(T + 1, D, M, h)  # c_{s-1} at index s
        zs = pre.new_zeros(T + 1, D, M, h)  # z_{s-1} at index s
        tcs = pre.new_empty(T, D, M, h)  # tanh(c_s)
        w_t = w_hh.transpose(1, 2)  # [2, h, 4h]
        for s in range(T):  # the recurrence over the sequence, batched over both directions
            a = acts[s]
            if s == 0:
                a.copy_(pre[0])  # z_{-1} = 0
            else:
                torch.baddbmm(pre[s], zs[s], w_t, out=a)
            a[..., :2 * h].sigmoid_()
            a[..., 2 * h:3 * h].tanh_()
            a[..., 3 * h:].sigmoid_()
            i, f, g, o = a.split(h, dim=-1)
            torch.mul(torch.addcmul(f * cs[s], i, g), keep[s], out=cs[s + 1])
            torch.tanh(cs[s + 1], out=tcs[s])
            torch.mul(o, tcs[s], out=zs[s + 1])
        ctx.save_for_backward(acts, cs, zs, tcs, w_hh, keep)
        return zs[1:]

    @staticmethod
    def backward(ctx, grad_z: Tensor):
        acts, cs, zs, tcs, w_hh, keep = ctx.saved_tensors
        T, D, M, G = acts.shape
        h = G // 4
        d_pre = torch.empty_like(acts)
        dz = dc = None
        for s in range(T - 1, -1, -1):
            i, f, g, o = acts[s].split(h, dim=-1)
            tc = tcs[s]
            dz = grad_z[s] if dz is None else dz + grad_z[s]
            dgi, dgf, dgg, dgo = d_pre[s].split(h, dim=-1)
            torch.mul(dz, tc, out=dgo)  # d o
            dcs = dz * o * (1 - tc * tc)  # d c_s through z_s
            dc = dcs if dc is None else dc + dcs
            dc = dc * keep[s]  # d of f c_{s-1} + i g
            torch.mul(dc, g, out=dgi)  # d i
            torch.mul(dc, i, out=dgg)  # d g
            torch.mul(dc, cs[s], out=dgf)  # d f
            dc = dc * f  # d c_{s-1}
            dgi.mul_(i * (1 - i))
            dgf.mul_(f * (1 - f))
            dgg.mul_(1 - g * g)
            dgo.mul_(o * (1 - o))
            if s > 0:
                dz = torch.bmm(d_pre[s], w_hh)  # d z_{s-1}
        grad_w = None
        if ctx.needs_input_grad[1] and T > 1:
            # sum over steps s >= 1 and sequences of d_gates^T z_{s-1}, one product per direction
            dg = d_pre[1:].transpose(0, 1).reshape(D, (T - 1) * M, G)
            zp = zs[1:T].transpose(0, 1).reshape(D, (T - 1) * M, h)
            grad_w = torch.bmm(dg.transpose(1, 2), zp)
        elif ctx.needs_input_grad[1]:
            grad_w = torch.zeros_like(w_hh)
        return d_pre, grad_w, None
