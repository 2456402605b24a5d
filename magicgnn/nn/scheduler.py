"""MAGIC's learned Sub-Scheduler: GAT encoder, pairwise MLP, straight-through Gumbel-softmax."""
from __future__ import annotations

from typing import Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from .._checks import MUST_BE, positive_int
from ._validation import (check_edge_gradient, check_features, check_mask, check_rank,
                          check_self_loops)
from .dense_diff_gat_conv import DenseDiffGATConv
from .gumbel import gumbel_edge, sample_gumbel
from .masks import pair_mask


def apply_self_loops(adj: Tensor, self_loops: str) -> Tensor:
    """``"keep"``: unchanged; ``"add"``: diagonal forced to 1; ``"remove"``: forced to 0."""
    if self_loops == "keep":
        return adj
    # one masked_fill of the diagonal instead of adj * (1 - eye) (+ eye): same values, and the
    # same (zero) gradient on the diagonal
    eye = torch.eye(adj.size(-1), dtype=torch.bool, device=adj.device)
    return adj.masked_fill(eye, 1.0 if self_loops == "add" else 0.0)


def apply_mask(adj: Tensor, mask: Optional[Tensor]) -> Tensor:
    """Zeroes the rows and columns of masked (absent) agents: ``adj * m_i * m_j``."""
    if mask is None:
        return adj
    # the [B, N, N] pair mask has no gradient: one multiply on adj's autograd path instead of two
    return adj * pair_mask(mask.to(adj.dtype))


class Scheduler(torch.nn.Module):
    r"""MAGIC's learned Sub-Scheduler (paper §4.2): decides, per step, who talks to whom.

    An optional GAT encoder (a :class:`DenseDiffGATConv` over the complete graph of alive agents,
    heads averaged) maps each agent's state to :math:`\mathbf{z}_i`; an MLP :math:`f` scores every
    ordered pair; a straight-through Gumbel-softmax turns the scores into a hard graph:

    .. math::
        \boldsymbol{\ell}_{ij} = f\left([\mathbf{z}_i \,\|\, \mathbf{z}_j]\right) \in
        \mathbb{R}^2, \qquad
        g_{ij} = \mathbb{1}\left[\ell_{ij,1} + \gamma_{ij,1} > \ell_{ij,0} + \gamma_{ij,0}\right]
        \cdot m_i m_j,

    with :math:`\gamma \sim \mathrm{Gumbel}(0, 1)`. The backward pass uses
    :math:`\partial\,\mathrm{softmax}((\boldsymbol{\ell}_{ij} + \gamma_{ij}) / \tau)_1`, so a loss
    on anything computed from :math:`g` (for example :class:`DenseDiffGATConv`) trains the
    scheduler. Row :math:`i` = receiver, column :math:`j` = sender. In undirected mode the logits
    of :math:`(i, j)` and :math:`(j, i)` are averaged and one noise sample is drawn per unordered
    pair, so the graph is exactly symmetric. In deterministic mode (default: in ``eval()``) there
    is no noise and :math:`g_{ij} = \mathbb{1}[\ell_{ij,1} > \ell_{ij,0}]`.

    The MLP is, as in the paper's code, :math:`2D \to 16 \to 16 \to 2` with the encoder
    (:math:`D` = ``encoder_channels``) and :math:`2C \to C/2 \to C/8 \to 2` without it, ReLU
    between layers. Its first layer is applied as :math:`W_a \mathbf{z}_i + W_b \mathbf{z}_j`
    (identical to a linear layer on the concatenation) so no :math:`[B, N, N, 2D]` tensor is built.

    The buffer ``edge_offset`` :math:`b` (a scalar, 0 unless a density controller sets it, see
    :class:`magicgnn.nn.comm_budget.CommBudget`) is subtracted from every edge score,
    :math:`\ell_{ij,1} - b`: it moves all edge probabilities together, leaving the pairs' order
    to the learned scores. It is a buffer, not a parameter: the optimiser never moves it. With
    ``hold_common_mode = True`` (set by that controller) the gradient of the edge scores loses
    its mean over the batch's alive pairs, :math:`\partial \ell_{ij} \mapsto \partial
    \ell_{ij} - \overline{\partial \ell}`: the forward pass is unchanged, but the loss can no
    longer raise or lower every edge together, which is the offset's job; else both would drift
    up together without end (a task gain that rewards every edge).

    A second scheduler may share this one's encoder (paper: the second-round graph reads the same
    encoder output through its own head): pass ``encoder=first.encoder``, and feed it
    ``first.encode(x, mask)`` through :meth:`forward_from_encoding` to avoid recomputing it.

    Args:
        in_channels (int): size of each agent's input :math:`C`.
        hidden_channels (int or Sequence[int], optional): hidden sizes of the pair MLP;
            ``None`` gives the paper's ``(16, 16)`` with the encoder and ``(C // 2, C // 8)``
            without. (default: :obj:`None`)
        use_encoder (bool, optional): use a GAT encoder. (default: :obj:`True`)
        encoder_channels (int, optional): encoder output size :math:`D`. (default: :obj:`32`)
        encoder_heads (int, optional): encoder heads (averaged). (default: :obj:`8`)
        directed (bool, optional): directed graphs; else exactly symmetric ones.
            (default: :obj:`True`)
        self_loops (str, optional): ``"keep"`` the sampled diagonal, ``"add"`` force it to 1,
            ``"remove"`` force it to 0. (default: :obj:`"keep"`)
        tau (float, optional): Gumbel-softmax temperature. (default: :obj:`1.0`)
        hard (bool, optional): exact 0/1 samples with straight-through gradients; ``False``
            returns the soft relaxation (in training). (default: :obj:`True`)
        encoder (torch.nn.Module, optional): an existing encoder to share (its parameters are
            then common to both schedulers); must map ``(x, adj, mask)`` to
            ``[B, N, encoder_channels]``. Implies ``use_encoder=True``. (default: :obj:`None`)
        edge_gradient (str, optional): how a loss on the graph trains the scores.
            ``"straight_through"`` (the paper): the backward pass of the Gumbel-softmax above.
            ``"reinforce"`` (not in the paper): ``adj`` is returned without gradient, and the
            scores learn only through the score-function (REINFORCE) term
            :math:`\log p(g_{ij})` of :func:`~magicgnn.nn.gumbel.edge_log_prob`, which the
            caller puts into its policy-gradient loss (as :class:`~magicgnn.policies.magic.MAGIC` does),
            and through any loss on the probabilities (a communication cost). Each edge is then
            credited with the return it led to, not with the local slope of the loss in
            :math:`g_{ij}`. (default: :obj:`"straight_through"`)

    Shapes:
        - **input:** ``x`` :math:`(B, N, C)`, ``mask`` :math:`(B, N)` bool or ``None``
        - **output:** ``adj`` :math:`(B, N, N)`, values in {0, 1} (in [0, 1] if not ``hard``)
    """

    def __init__(self, in_channels: int, hidden_channels: Union[int, Sequence[int], None] = None,
                 use_encoder: bool = True, encoder_channels: int = 32, encoder_heads: int = 8,
                 directed: bool = True, self_loops: str = "keep", tau: float = 1.0,
                 hard: bool = True, encoder: Optional[torch.nn.Module] = None,
                 edge_gradient: str = "straight_through"):
        super().__init__()
        in_channels = positive_int("in_channels", in_channels, message=MUST_BE)
        if not tau > 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        self.in_channels = in_channels
        self.directed = directed
        self.self_loops = check_self_loops(self_loops)
        self.tau = float(tau)
        self.hard = hard
        self.edge_gradient = check_edge_gradient(edge_gradient)
        # a shared encoder belongs to its first owner: reset_parameters() here leaves it alone
        self._owns_encoder = encoder is None
        if encoder is not None:
            out = getattr(encoder, "out_channels", encoder_channels)
            self.encoder = encoder
            self.encoder_channels = out
        elif use_encoder:
            self.encoder = DenseDiffGATConv(in_channels, encoder_channels, heads=encoder_heads,
                                            concat=False)
            self.encoder_channels = encoder_channels
        else:
            self.encoder = None
            self.encoder_channels = None
        dim = self.encoder_channels if self.encoder is not None else in_channels

        if hidden_channels is None:
            hidden = (16, 16) if self.encoder is not None else (max(in_channels // 2, 1),
                                                                max(in_channels // 8, 1))
        elif isinstance(hidden_channels, int):
            hidden = (hidden_channels,)
        else:
            hidden = tuple(int(h) for h in hidden_channels)
        if len(hidden) == 0 or min(hidden) < 1:
            raise ValueError(f"hidden_channels must be positive sizes, got {hidden_channels!r}")
        self.hidden_channels = hidden
        sizes = (2 * dim,) + hidden + (2,)
        self.mlp = torch.nn.ModuleList(
            torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.register_buffer("edge_offset", torch.zeros(()))
        self.hold_common_mode = False  # set by an offset density controller (see above)
        self.reset_parameters()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # weights saved before edge_offset existed load with the offset at 0 (no change)
        state_dict.setdefault(prefix + "edge_offset", torch.zeros(()))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def reset_parameters(self):
        """Xavier weights, zero biases; also the encoder's, unless it was passed in (shared)."""
        for lin in self.mlp:
            torch.nn.init.xavier_uniform_(lin.weight)
            torch.nn.init.zeros_(lin.bias)
        if self._owns_encoder and self.encoder is not None:
            self.encoder.reset_parameters()

    # ------------------------------------------------------------------ encoding
    def encode(self, x: Tensor, mask: Optional[Tensor] = None, *, graph: Optional[Tensor] = None,
               _trusted: bool = False) -> Tensor:
        """The per-agent encoding :math:`\\mathbf{z}` ``[B, N, D]`` (``x`` itself without encoder),
        the GAT encoder over the complete graph of alive agents, or over ``graph`` ``[B, N, N]``
        (0/1, a candidate graph: then nothing reaches an agent from outside it).
        (``_trusted``, private: ``x`` built by the library, skip its finiteness check.)"""
        x, mask = self._check_input(x, mask, self.in_channels, "in_channels", trusted=_trusted)
        if self.encoder is None:
            return x
        if graph is not None:
            return self.encoder(x, graph.to(x.dtype), mask, _trusted=True)
        B, N, _ = x.shape
        complete = x.new_ones(B, N, N)  # complete graph among alive agents (masked in the conv)
        if isinstance(self.encoder, DenseDiffGATConv):
            # private flags: our own all-ones graph needs no [0, 1] range check, and without a
            # mask its weighted softmax is a plain one
            return self.encoder(x, complete, mask, _trusted=True, _complete=True)
        return self.encoder(x, complete, mask)

    def pair_logits(self, z: Tensor) -> Tensor:
        """Two-channel scores ``[B, N, N, 2]`` of every ordered pair ``[z_i || z_j]``."""
        first = self.mlp[0]
        d = z.size(-1)
        # the bias goes in with the receiver part ([B, N, h]), not as a second add over [B, N, N, h]
        a = F.linear(z, first.weight[:, :d], first.bias)  # [B, N, h] receiver part + bias
        b = F.linear(z, first.weight[:, d:])  # [B, N, h] sender part
        h = a.unsqueeze(2) + b.unsqueeze(1)  # [B, N(i), N(j), h]
        for lin in self.mlp[1:]:
            h = lin(torch.relu(h))
        if not self.directed:
            h = 0.5 * (h + h.transpose(1, 2))
        return h

    # ------------------------------------------------------------------ sampling
    def forward(self, x: Tensor, mask: Optional[Tensor] = None,
                deterministic: Optional[bool] = None, noise: Optional[Tensor] = None, *,
                _trusted: bool = False) -> Tensor:
        """Samples a graph from agent states ``x`` ``[B, N, C]``; see the class docstring.

        ``noise`` (``[B, N, N, 2]``, optional) replaces the Gumbel draw (for tests).
        """
        z = self.encode(x, mask, _trusted=_trusted)
        return self.forward_from_encoding(z, mask, deterministic=deterministic, noise=noise,
                                          _trusted=True)

    def forward_from_encoding(self, z: Tensor, mask: Optional[Tensor] = None,
                              deterministic: Optional[bool] = None,
                              noise: Optional[Tensor] = None, *, return_probs: bool = False,
                              _trusted: bool = False):
        r"""Samples a graph from an encoding ``z`` ``[B, N, D]`` (e.g. a shared encoder's output).

        With ``return_probs=True`` returns ``(adj, probs)``: ``probs`` ``[B, N, N]`` are the
        edge probabilities :math:`p_{ij} = \mathrm{softmax}(\boldsymbol{\ell}_{ij})_1 =
        P(g_{ij} = 1)` without noise, with gradient (so :math:`\mathrm{mean}\, p` is the
        expected density, differentiable in the logits; a communication cost is put on it), the
        self-loop option and the mask applied as to ``adj``.
        """
        dim = self.encoder_channels if self.encoder is not None else self.in_channels
        z, mask = self._check_input(z, mask, dim, "the encoding size", name="z", trusted=_trusted)
        if deterministic is None:
            deterministic = not self.training
        logits = self.pair_logits(z)  # [B, N, N, 2]
        # the density controller's offset on the edge channel (exactly unchanged while it is 0)
        logits = logits - F.pad(self.edge_offset.to(logits.dtype).reshape(1), (1, 0))
        if self.hold_common_mode and torch.is_grad_enabled() and logits.requires_grad:
            score = logits[..., 1] - logits[..., 0]  # [B, N, N]
            if mask is None:
                mean = score.mean()
            else:
                pairs = pair_mask(mask.to(score.dtype))
                mean = (score * pairs).sum() / pairs.sum().clamp_min(1.0)
            # exactly zero in value; its gradient removes the common mode of the scores'
            logits = logits - F.pad((mean - mean.detach()).reshape(1), (1, 0))
        if not deterministic:
            noise = self._gumbel_noise(logits, noise)
            if not self.directed:
                # one draw per unordered pair: keep the upper triangle (incl. diagonal), mirror it
                up = torch.triu(torch.ones(z.size(1), z.size(1), dtype=torch.bool,
                                           device=z.device)).unsqueeze(-1)
                noise = torch.where(up, noise, noise.transpose(1, 2))
        adj = gumbel_edge(logits, tau=self.tau, hard=self.hard, noise=noise,
                          deterministic=deterministic)  # [B, N, N]
        adj = apply_mask(apply_self_loops(adj, self.self_loops), mask)
        if self.edge_gradient == "reinforce":
            adj = adj.detach()  # the scores learn from log p(g) instead (see the class docstring)
        if not return_probs:
            return adj
        probs = torch.sigmoid(logits[..., 1] - logits[..., 0])  # softmax over the 2 channels, 1
        return adj, apply_mask(apply_self_loops(probs, self.self_loops), mask)

    @staticmethod
    def density(adj: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        """Mean of ``adj`` over valid entries (alive receiver x alive sender), a scalar tensor.

        Returns 0 when no entry is valid.
        """
        check_rank("adj", adj, 3, "[B, N, N]")
        B, N, _ = adj.shape
        mask = check_mask(mask, B, N)
        if mask is None:
            return adj.detach().float().mean() if adj.numel() else adj.new_zeros(())
        valid = pair_mask(mask.to(adj.dtype))
        return (adj.detach() * valid).sum() / valid.sum().clamp(min=1)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _gumbel_noise(logits: Tensor, noise: Optional[Tensor],
                      row_nodes: Optional[Tensor] = None) -> Tensor:
        """A fresh Gumbel draw shaped like ``logits``, or the given ``noise`` checked
        (``row_nodes``: see :func:`magicgnn.nn.sample_gumbel`)."""
        if noise is None:
            return sample_gumbel(logits.shape, logits, row_nodes)
        if tuple(noise.shape) != tuple(logits.shape):
            raise ValueError(f"noise must have shape {tuple(logits.shape)}, got {tuple(noise.shape)}")
        return noise

    def _check_input(self, x, mask, channels, what, name="x", trusted=False):
        check_rank(name, x, 3, "[B, N, C]")
        if x.size(-1) != channels:
            raise ValueError(f"{name} must have shape [B, N, {channels}] ({what}), "
                             f"got {tuple(x.shape)}")
        check_features(name, x, self, trusted=trusted)
        return x, check_mask(mask, x.size(0), x.size(1))

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.in_channels}, encoder="
                f"{self.encoder_channels if self.encoder is not None else None}, "
                f"directed={self.directed})")
