r"""The original MAGIC code's attention path, as a gradient for the adjacency (``adjacency_grad``).

The original layer (``gnn_layers.py`` of CORE-Robotics-Lab/MAGIC, with its ``normalize`` flag on,
as in every published run) computes the attention of receiver :math:`i` as

.. math::
    s_{ij} = \mathrm{softmax}_j(e_{ij}\, g_{ij}), \qquad
    \alpha^{ref}_{ij} = g_{ij}\, \frac{s_{ij} g_{ij} + \epsilon}{\sum_k (s_{ik} g_{ik} + \epsilon)},

with :math:`\epsilon = 10^{-15}`. For a 0/1 graph this is eq. 8's
:math:`g_{ij} e^{e_{ij}} / \sum_k g_{ik} e^{e_{ik}}` (up to :math:`\epsilon`), but its derivative
in :math:`g` is not: :math:`g` also scales the logits inside the softmax, which adds a term
proportional to :math:`e_{ij}`. :func:`with_reference_grad` keeps eq. 8's forward value
exactly and takes the whole backward pass (in :math:`e` and in :math:`g`) from
:math:`\alpha^{ref}`; in :math:`e` the two agree for a 0/1 graph, so only the adjacency's
gradient changes.
"""
from __future__ import annotations

from typing import Callable

from torch import Tensor

# the original's guard against empty rows (added before its renormalisation)
_EPS = 1e-15


def reference_attention(logits: Tensor, g: Tensor, group_softmax: Callable[[Tensor], Tensor],
                        group_sum: Callable[[Tensor], Tensor],
                        spread: Callable[[Tensor], Tensor] = lambda t: t) -> Tensor:
    r""":math:`\alpha^{ref}` of the module docstring.

    ``logits`` ``[..., H]`` (one entry per edge or per dense pair), ``g`` broadcastable to it;
    ``group_softmax`` is the softmax over each receiver's entries, ``group_sum`` / ``spread`` as
    in :func:`~magicgnn.nn.diff_gat_conv.weighted_softmax`.
    """
    s = group_softmax(logits * g)
    a = s * g + _EPS
    return g * (a / spread(group_sum(a)))


def with_reference_grad(alpha_eq8: Tensor, alpha_ref: Tensor) -> Tensor:
    """Eq. 8's value in the forward pass, the original formula's gradient in the backward one."""
    return alpha_eq8.detach() + (alpha_ref - alpha_ref.detach())
