r"""MAGIC's Sub-Scheduler on candidate edges (PyG style): cost linear in the edges, not in N²."""
from __future__ import annotations

from typing import Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from ._validation import check_features, check_rank
from .diff_gat_conv import DiffGATConv
from .gumbel import gumbel_edge
from .scheduler import Scheduler


class SparseScheduler(Scheduler):
    r""":class:`Scheduler` over a candidate graph ``edge_index`` ``[2, E]`` instead of all pairs.

    The same function on the candidates: the GAT encoder (a :class:`DiffGATConv`, heads averaged)
    runs over the candidate edges only, the pair MLP scores each candidate edge
    :math:`(j \to i)` from :math:`[\mathbf{z}_i \,\|\, \mathbf{z}_j]`, and a straight-through
    Gumbel-softmax gives a hard 0/1 weight per edge:

    .. math::
        g_e = \mathbb{1}\left[\ell_{e,1} + \gamma_{e,1} > \ell_{e,0} + \gamma_{e,0}\right],
        \qquad \boldsymbol{\ell}_e = f([\mathbf{z}_{i_e} \,\|\, \mathbf{z}_{j_e}])

    So nothing crosses the candidate graph, the encoder included: an agent's edge weights depend
    only on agents within two candidate hops (one through the encoder, one through the pair).
    Time and memory are :math:`O(E)` (the MLP's first layer is applied per node and gathered per
    edge). On the complete candidate graph with self-pairs it computes what the dense
    :class:`Scheduler` computes (same parameters, ``state_dict`` interchangeable; tested to 1e-5
    in values and gradients).

    ``directed=False`` averages the logits of :math:`(j \to i)` and :math:`(i \to j)` where both
    are candidates and draws one noise sample per such pair; ``self_loops`` acts on the self
    edges present in ``edge_index`` (``"add"`` forces them to 1, ``"remove"`` to 0; a builder's
    ``loop=True`` puts them there). Deterministic in ``eval()`` (no noise, argmax). The density
    offset and ``edge_gradient`` are as in :class:`Scheduler`.

    Args: as :class:`Scheduler`.

    Shapes:
        - **input:** ``x`` :math:`(N, C)` (nodes of all environments, flattened),
          ``edge_index`` :math:`(2, E)` (row 0 = sender, row 1 = receiver)
        - **output:** ``edge_weight`` :math:`(E)`, values in {0, 1}; with ``return_probs``
          also :math:`P(g_e = 1)` :math:`(E)`
    """

    def __init__(self, in_channels: int, hidden_channels: Union[int, Sequence[int], None] = None,
                 use_encoder: bool = True, encoder_channels: int = 32, encoder_heads: int = 8,
                 directed: bool = True, self_loops: str = "keep", tau: float = 1.0,
                 hard: bool = True, edge_gradient: str = "straight_through",
                 encoder: Optional[DiffGATConv] = None):
        owns = encoder is None
        if encoder is None and use_encoder:
            encoder = DiffGATConv(in_channels, encoder_channels, heads=encoder_heads, concat=False)
        super().__init__(in_channels, hidden_channels, use_encoder=use_encoder,
                         encoder_channels=encoder_channels, encoder_heads=encoder_heads,
                         directed=directed, self_loops=self_loops, tau=tau, hard=hard,
                         encoder=encoder, edge_gradient=edge_gradient)
        self._owns_encoder = owns  # a shared encoder (CommStack's later heads) is reset by its owner

    def encode_sparse(self, x: Tensor, edge_index: Tensor, *, _trusted: bool = False) -> Tensor:
        """The per-agent encoding ``[N, D]``: the GAT encoder over the candidate edges.
        (``_trusted``, private: inputs built by the library, their checks skipped.)"""
        if not _trusted:
            self._check_sparse(x, edge_index)
        if self.encoder is None:
            return x
        return self.encoder(x, edge_index, _trusted=True)

    def edge_logits(self, z: Tensor, edge_index: Tensor) -> Tensor:
        """Two-channel scores ``[E, 2]`` of each candidate edge ``[z_i || z_j]``."""
        first = self.mlp[0]
        d = z.size(-1)
        a = F.linear(z, first.weight[:, :d], first.bias)  # [N, h] receiver part + bias
        b = F.linear(z, first.weight[:, d:])  # [N, h] sender part
        h = a[edge_index[1]] + b[edge_index[0]]  # [E, h]
        for lin in self.mlp[1:]:
            h = lin(torch.relu(h))
        return h

    def forward(self, x: Tensor, edge_index: Tensor, deterministic: Optional[bool] = None,
                noise: Optional[Tensor] = None, *, return_probs: bool = False):
        """Edge weights ``[E]`` of the candidate graph; ``noise`` ``[E, 2]`` replaces the
        Gumbel draw (tests)."""
        z = self.encode_sparse(x, edge_index)
        return self.sample_edges(z, edge_index, deterministic, noise, return_probs=return_probs)

    def sample_edges(self, z: Tensor, edge_index: Tensor, deterministic: Optional[bool] = None,
                     noise: Optional[Tensor] = None, *, return_probs: bool = False):
        """:meth:`forward` from an encoding ``z`` ``[N, D]`` (e.g. a shared encoder's output):
        the candidate edges' hard weights ``[E]`` (and, with ``return_probs``, their
        :math:`P(g_e = 1)` with gradient)."""
        if deterministic is None:
            deterministic = not self.training
        logits = self.edge_logits(z, edge_index)  # [E, 2]
        logits = logits - F.pad(self.edge_offset.to(logits.dtype).reshape(1), (1, 0))
        if self.hold_common_mode and torch.is_grad_enabled() and logits.requires_grad:
            score = logits[:, 1] - logits[:, 0]
            mean = score.mean() if score.numel() else score.sum()
            logits = logits - F.pad((mean - mean.detach()).reshape(1), (1, 0))
        reverse = None if self.directed else _reverse_edges(edge_index, z.size(0))
        if reverse is not None:
            has = reverse >= 0
            back = logits[reverse.clamp_min(0)]
            logits = torch.where(has.unsqueeze(-1), 0.5 * (logits + back), logits)
        if not deterministic:
            noise = self._gumbel_noise(logits, noise, row_nodes=edge_index[1])
            if reverse is not None:  # one draw per pair, the dense form's: receiver <= sender's
                src, dst = edge_index
                use_back = (reverse >= 0) & (dst > src)
                noise = torch.where(use_back.unsqueeze(-1), noise[reverse.clamp_min(0)], noise)
        w = gumbel_edge(logits, tau=self.tau, hard=self.hard, noise=noise,
                        deterministic=deterministic)  # [E]
        loops = edge_index[0] == edge_index[1]
        if self.self_loops != "keep":
            w = w.masked_fill(loops, 1.0 if self.self_loops == "add" else 0.0)
        if self.edge_gradient == "reinforce":
            w = w.detach()
        if not return_probs:
            return w
        probs = torch.sigmoid(logits[:, 1] - logits[:, 0])
        if self.self_loops != "keep":
            probs = probs.masked_fill(loops, 1.0 if self.self_loops == "add" else 0.0)
        return w, probs

    def _check_sparse(self, x: Tensor, edge_index: Tensor) -> None:
        check_rank("x", x, 2, "[N, C]")
        if x.size(-1) != self.in_channels:
            raise ValueError(f"x must have shape [N, {self.in_channels}] (in_channels), "
                             f"got {tuple(x.shape)}")
        check_features("x", x, self)
        if edge_index.dim() != 2 or edge_index.size(0) != 2 or edge_index.dtype != torch.long:
            raise ValueError(f"edge_index must be a long tensor of shape [2, E], got shape "
                             f"{tuple(edge_index.shape)} and dtype {edge_index.dtype}")
        if edge_index.numel() and (int(edge_index.min()) < 0 or int(edge_index.max()) >= x.size(0)):
            raise ValueError(f"edge_index must index nodes in [0, N) with N = {x.size(0)} "
                             f"(from x), got values in [{int(edge_index.min())}, "
                             f"{int(edge_index.max())}]")

    @staticmethod
    def density(edge_weight: Tensor, num_pairs: Optional[int] = None) -> Tensor:
        """Mean edge weight over the candidate edges, or over ``num_pairs`` pairs (e.g. all
        alive pairs, for the paper's convention). 0 when there is none."""
        total = edge_weight.detach().float().sum()
        n = edge_weight.numel() if num_pairs is None else num_pairs
        return total / max(n, 1)


def _reverse_edges(edge_index: Tensor, num_nodes: int) -> Tensor:
    """For each edge ``(j -> i)`` the index of ``(i -> j)`` in ``edge_index``, or -1."""
    key = edge_index[1] * num_nodes + edge_index[0]
    order = torch.argsort(key)
    sorted_key = key[order]
    want = edge_index[0] * num_nodes + edge_index[1]
    pos = torch.searchsorted(sorted_key, want).clamp_max(max(key.numel() - 1, 0))
    found = sorted_key[pos] == want if key.numel() else torch.zeros_like(want, dtype=torch.bool)
    return torch.where(found, order[pos], torch.full_like(pos, -1))


__all__ = ["SparseScheduler"]
