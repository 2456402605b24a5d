"""The action and value heads shared by the policies (:class:`ActorCriticHeads`)."""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from .._checks import positive_int

VALUE_INPUTS = ("agent", "mean")  # what ActorCriticHeads' value head reads


class ActorCriticHeads(nn.Module):
    r"""Policy and value heads on a per-agent feature :math:`z_i`:
    :math:`\text{logits}_i = W_\pi z_i + b_\pi` and, with ``value_input="agent"`` (the paper's),
    :math:`V_i = w_V^\top z_i + b_V`. With ``value_input="mean"`` the value is a centralised
    critic (as in MAPPO, Yu et al. 2022; not in the paper) that also reads the mean feature of
    the agents present:

    .. math::
        \bar z = \frac{\sum_j \text{alive}_j z_j}{\max(1, \sum_j \text{alive}_j)}, \qquad
        V_i = w_V^\top \tanh(W_c [z_i \| \bar z] + b_c) + b_V

    with a hidden layer of ``value_hidden`` units, so the value can depend on how agent
    :math:`i`'s state relates to the others' (a linear term in :math:`\bar z` could only add
    the same offset to every agent). The actions never read :math:`\bar z`, so the policy runs
    decentralised; in training the value loss does reach every agent's features through it.

    Shapes:
        z :math:`(B, N, F)`, alive :math:`(B, N)` bool or :obj:`None` (all present)
        -> logits :math:`(B, N, A)`, value :math:`(B, N)`
    """

    def __init__(self, in_features: int, num_actions: int, value_input: str = "agent",
                 value_hidden: int = 128):
        super().__init__()
        if value_input not in VALUE_INPUTS:
            raise ValueError(f"value_input: expected one of {VALUE_INPUTS}, got {value_input!r}")
        self.value_input = value_input
        self.value_hidden = positive_int("value_hidden", value_hidden)
        self.policy_head = nn.Linear(in_features, num_actions)
        self.critic_trunk = None
        if value_input == "mean":
            self.critic_trunk = nn.Sequential(nn.Linear(2 * in_features, value_hidden), nn.Tanh())
            in_features = value_hidden
        self.value_head = nn.Linear(in_features, 1)

    def repr_options(self) -> str:
        """``", value_input='mean', value_hidden=K"`` for the centralised critic, else empty."""
        if self.critic_trunk is None:
            return ""
        return f", value_input='mean', value_hidden={self.value_hidden}"

    def forward(self, z: Tensor, alive: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        logits = self.policy_head(z)
        if self.critic_trunk is None:
            return logits, self.value_head(z).squeeze(-1)
        if alive is None:
            z_bar = z.mean(dim=1, keepdim=True)  # [B, 1, F]
        else:
            a = alive.to(z.dtype).unsqueeze(-1)  # [B, N, 1]
            z_bar = (z * a).sum(dim=1, keepdim=True) / a.sum(dim=1, keepdim=True).clamp_min(1.0)
        u = self.critic_trunk(torch.cat([z, z_bar.expand_as(z)], dim=-1))
        return logits, self.value_head(u).squeeze(-1)
