"""Small communication operations shared by the baselines: masked softmax and IC3Net's learned
send gate (the graph masks are the layers' ``magicgnn.nn.pair_mask``, the straight-through binary
Gumbel sample is ``magicgnn.nn.gumbel_edge``).

Graphs follow the package convention: ``g[b, i, j] = 1`` means agent ``j`` sends to agent ``i``
(row = receiver, column = sender).
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn


def masked_softmax(scores: Tensor, mask: Tensor, dim: int = -1) -> Tensor:
    r"""Softmax over the entries where ``mask > 0``:
    :math:`a_{ij} = 1[g_{ij}>0]\, e^{s_{ij}} / \sum_k 1[g_{ik}>0]\, e^{s_{ik}}`.

    A row with no unmasked entry is all zero (not uniform), so an agent without senders
    receives nothing.
    """
    keep = mask > 0
    scores = scores.masked_fill(~keep, float("-inf"))
    m = scores.amax(dim=dim, keepdim=True).detach()
    m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    e = torch.exp(scores - m) * keep.to(scores.dtype)  # exp(-inf) = 0 on masked entries
    return e / e.sum(dim=dim, keepdim=True).clamp_min(torch.finfo(scores.dtype).tiny)


class BinaryGate(nn.Module):
    r"""IC3Net's communication gate: a per-agent binary action ``1 = send, 0 = stay silent``,
    :math:`\pi_g(\cdot \mid h_i) = \mathrm{softmax}(W_g h_i + b_g)`.

    Sampled in training, argmax in eval (``deterministic``); given ``actions`` it re-evaluates
    them instead (PPO). Trained by the policy-gradient loss through ``log_prob``.

    Shapes:
        h :math:`(B, N, H)` -> gate :math:`(B, N)` float, actions :math:`(B, N)` long,
        log_prob :math:`(B, N)`, entropy :math:`(B, N)`
    """

    def __init__(self, hidden_size: int):
        super().__init__()
        self.head = nn.Linear(hidden_size, 2)

    def forward(self, h: Tensor, deterministic: bool,
                actions: Optional[Tensor] = None) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        log_p = torch.log_softmax(self.head(h), dim=-1)  # [B, N, 2]
        if actions is None:
            if deterministic:
                actions = log_p.argmax(dim=-1)
            else:
                actions = torch.multinomial(log_p.detach().exp().reshape(-1, 2), 1).view(h.shape[:2])
        else:
            if actions.shape != h.shape[:2]:
                raise ValueError(f"aux_actions: expected shape {list(h.shape[:2])}, got {list(actions.shape)}")
            actions = actions.long()
            if ((actions < 0) | (actions > 1)).any():
                raise ValueError("aux_actions: expected gate decisions in {0, 1}")
        log_prob = log_p.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        entropy = -(log_p.exp() * log_p).sum(-1)
        return actions.to(h.dtype), actions, log_prob, entropy
