"""The pair mask of a batch of agent masks, the one place it is built (layers and policies)."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor


def pair_mask(receivers: Tensor, senders: Optional[Tensor] = None, *,
              self_loops: bool = True) -> Tensor:
    r"""Pair mask :math:`p_{ij} = r_i\, s_j` of ``[..., N]`` masks: ``[..., N, N]``, row = receiver
    :math:`i`, column = sender :math:`j`; ``senders`` defaults to ``receivers`` (alive x alive).
    With ``self_loops=False`` the diagonal is 0 as well (no agent sends to itself).

    Bool masks give a bool mask (``&``), float ones the product, in the dtype they share. Every
    value is 0 or 1 for 0/1 masks, so ``adj * pair_mask(m)`` equals ``adj * m_i * m_j`` exactly
    (value and gradient) with one multiply on ``adj``'s autograd path.
    """
    if senders is None:
        senders = receivers
    pairs = receivers.unsqueeze(-1) * senders.unsqueeze(-2)
    if self_loops:
        return pairs
    n = pairs.shape[-1]
    if pairs.dtype == torch.bool:
        return pairs & ~torch.eye(n, dtype=torch.bool, device=pairs.device)
    return pairs * (1.0 - torch.eye(n, dtype=pairs.dtype, device=pairs.device))
