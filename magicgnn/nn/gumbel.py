"""Straight-through Gumbel-softmax over two channels (0 = no edge, 1 = edge)."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from . import noise_tape


def sample_gumbel(shape, like: Tensor, row_nodes: Optional[Tensor] = None) -> Tensor:
    """Standard Gumbel noise ``-log(-log U)``, ``U ~ Uniform(0, 1)``, clamped away from 0 and 1.

    Inside a ``magicgnn.nn.noise_tape.NoiseTape`` the draw is recorded, or played back.
    ``row_nodes`` (``[shape[0]]``, for a draw per edge of a candidate graph): the flattened
    receiver node of each row, recorded with the draw so that a minibatch of environments can
    take its rows (:func:`magicgnn.nn.noise_tape.select_rows`)."""
    tape = noise_tape.active()
    if tape is not None and not tape.recording:
        return tape.take(shape)
    u = torch.rand(shape, dtype=like.dtype, device=like.device)
    tiny = torch.finfo(like.dtype).tiny
    # in place on fresh temporaries (no autograd here): same values, fewer allocations
    u = u.clamp_(min=tiny, max=1.0 - torch.finfo(like.dtype).eps)
    g = u.log_().neg_().log_().neg_()
    if tape is not None:
        tape.draws.append(g)
        tape.row_nodes.append(row_nodes)
    return g


def gumbel_edge(logits: Tensor, tau: float = 1.0, hard: bool = True,
                noise: Optional[Tensor] = None, deterministic: bool = False) -> Tensor:
    r"""Edge probability/sample from two-channel logits ``[..., 2]``.

    .. math::
        y = \mathrm{softmax}\big((\ell + \gamma) / \tau\big)_1, \qquad
        \gamma \sim \mathrm{Gumbel}(0, 1)^2

    With ``hard=True`` the forward value is :math:`\mathbb{1}[y > 1/2]` (the argmax over the two
    channels) and the backward pass is that of the soft :math:`y` (straight-through).
    ``deterministic=True`` uses no noise and returns the argmax (exactly 0/1, no gradient path
    beyond the straight-through one).

    Args:
        logits (Tensor): ``[..., 2]``, channel 1 = edge.
        tau (float): temperature :math:`\tau > 0`. (default: :obj:`1.0`)
        hard (bool): straight-through 0/1 output. (default: :obj:`True`)
        noise (Tensor, optional): Gumbel noise ``[..., 2]`` to use instead of a fresh draw.
        deterministic (bool): no noise, argmax. (default: :obj:`False`)

    Returns:
        Tensor ``[...]`` with values in [0, 1] (exactly 0 or 1 if ``hard`` or ``deterministic``).
    """
    if deterministic:
        z = logits  # no noise (adding a zeros tensor would be a no-op copy)
    else:
        if noise is None:
            noise = sample_gumbel(logits.shape, logits)
        z = logits + noise  # perturbed logits, computed once for the soft and the hard value
    # softmax over two channels, channel 1, is sigmoid((z1 - z0) / tau): one cheap elementwise op
    # instead of a (slow, size-2) softmax and a select, with the same value and gradient.
    diff = z[..., 1] - z[..., 0]
    soft = torch.sigmoid(diff if tau == 1.0 else diff / tau)  # x / 1 == x: skip the division
    if not (hard or deterministic):
        return soft
    # argmax over two channels; ties (equal perturbed logits) go to "no edge", like argmax.
    hard_val = (z[..., 1] > z[..., 0]).to(soft.dtype)
    # h + (s - s.detach()) is exactly h in the forward pass (unlike h - s.detach() + s, which can
    # round to 0.99999994) and has the soft gradient in the backward pass.
    return hard_val + (soft - soft.detach())


def edge_log_prob(adj: Tensor, probs: Tensor, eps: float = 1e-6) -> Tensor:
    r"""Log-probability of each sampled edge under its Bernoulli, elementwise:

    .. math::
        \log p(g_{ij}) = g_{ij} \log p_{ij} + (1 - g_{ij}) \log (1 - p_{ij}),

    with :math:`p_{ij} = P(g_{ij} = 1)` (the Gumbel-max sample of two channels is a Bernoulli
    draw with :math:`p = \mathrm{softmax}(\boldsymbol{\ell})_1`). ``adj`` (the hard 0/1 graph,
    no gradient needed) and ``probs`` have the same shape; the gradient flows into ``probs``.
    Entries forced to 0 or 1 (masked agents, a fixed diagonal) have :math:`p = g` and add 0.
    Probabilities are clamped to :math:`[\epsilon, 1 - \epsilon]` so a saturated edge stays finite.
    """
    if adj.shape != probs.shape:
        raise ValueError(f"adj and probs must have the same shape, got {tuple(adj.shape)} "
                         f"and {tuple(probs.shape)}")
    p = probs.clamp(eps, 1.0 - eps)
    g = adj.detach()
    return g * p.log() + (1.0 - g) * (1.0 - p).log()


def edge_entropy(probs: Tensor, eps: float = 1e-6) -> Tensor:
    r"""Entropy of each edge's Bernoulli, :math:`-p \log p - (1 - p) \log (1 - p)`, elementwise."""
    p = probs.clamp(eps, 1.0 - eps)
    return -(p * p.log() + (1.0 - p) * (1.0 - p).log())
