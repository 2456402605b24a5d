"""Returns, advantages and the policy-gradient losses (the paper's eq. 10, A2C and PPO).

All tensors are time-major and batched: ``[T, B, N]`` (steps, environments, agent slots), with
``mask`` [T, B, N] the alive agents (those that acted). Every sum runs over alive agent-steps only.

Credit is per agent, not per slot. A slot changes hands inside an episode where ``arrived[t]``
([T, B, N], ``info["arrived"]`` of step t) is true: the agent that acted at t left and a new
one acts from t + 1. Returns, advantages and bootstraps stop there, and the step's reward in
that slot (the new agent's entry reward; the leaving one earns nothing, ``magicgnn.envs.base``)
is credited to no one, so an agent's return is the sum of its own rewards only.

The paper's loss (MAGIC §4.4, eq. 10), with ``A = R - V`` and V detached in A:

.. math::
    \\mathcal{L} = \\frac{1}{t_{max}} \\sum_{t, i \\text{ alive}} \\Big[
        -A_i^t \\big(\\log \\pi(a_i^t \\mid o_i^t) + \\log p(\\text{aux}_i^t)\\big)
        + \\beta \\big(V(o_i^t) - R_i^t\\big)^2 - c_H\\, H_i^t \\Big]

where ``t_max`` is the number of env steps in the batch (over all processes), ``aux`` the policy's
own discrete decisions (IC3Net's gate), and ``c_H = 0`` in the paper. An optional exploration
floor (not in the paper) adds :math:`c_f \\sum_a \\max(0, \\log p_{min} - \\log \\pi(a \\mid o_i^t))^2`
inside the sum. PPO replaces the first term
by the clipped surrogate ``-min(rho A, clip(rho, 1 - eps, 1 + eps) A)`` with
``rho = pi_new(a) / pi_old(a)``; with a value clip ``c`` (MAPPO) the value error becomes
``max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from torch import Tensor


def _own_rewards(rewards: Tensor, dones: Tensor, arrived: Optional[Tensor]):
    """(rewards of the agent that acted, continuation mask ``(1 - d^t)(1 - arrived^t)``)."""
    notdone = (~dones.bool()).to(rewards.dtype).unsqueeze(-1)  # [T, B, 1]
    if arrived is None:
        return rewards, notdone
    stay = (~arrived.bool()).to(rewards.dtype)  # [T, B, N]
    return rewards * stay, notdone * stay


def discounted_returns(rewards: Tensor, dones: Tensor, next_value: Tensor, gamma: float,
                       arrived: Optional[Tensor] = None) -> Tensor:
    """Monte-Carlo returns per agent within each episode, bootstrapped at the batch end.

    .. math::
        R^t = (1 - a^t)\\, r^t + \\gamma (1 - d^t)(1 - a^t) R^{t+1}, \\qquad
        R^{T} = \\text{next\\_value}

    with :math:`a^t` = ``arrived[t]``: the slot's agent left in step t and a new one took it.

    Args:
        rewards: [T, B, N] rewards of the step's actions.
        dones: [T, B] bool, the episode of that environment ended at step t.
        next_value: [B, N] value of the observation after the last step (zeros: no bootstrap).
        gamma: discount factor.
        arrived: [T, B, N] bool, a new agent took the slot in step t (``None``: never).

    Returns:
        [T, B, N] returns (no gradient).
    """
    own, cont = _own_rewards(rewards, dones, arrived)
    cont = cont.expand_as(rewards)
    out = torch.empty_like(rewards)
    running = next_value.to(rewards.dtype)
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = own[t] + gamma * cont[t] * running
        out[t] = running
    return out


def gae_advantages(rewards: Tensor, values: Tensor, dones: Tensor, alive: Tensor,
                   next_value: Tensor, next_alive: Tensor, gamma: float, lam: float,
                   arrived: Optional[Tensor] = None) -> Tensor:
    """Generalised advantage estimation (Schulman et al., 2016) per agent.

    .. math::
        \\delta^t = (1 - a^t)\\, r^t + \\gamma\\, m^{t+1} V^{t+1} - V^t, \\qquad
        A^t = \\delta^t + \\gamma \\lambda\\, m^{t+1} A^{t+1}

    with ``m^{t+1} = (1 - d^t)(1 - a^t) alive^{t+1}``: the chain stops at an episode end, where
    the agent slot is empty next step (a car that left the junction) and where a new agent took
    the slot in step t (:math:`a^t` = ``arrived[t]``).

    Args:
        rewards, values: [T, B, N] (values detached).
        dones: [T, B] bool; alive: [T, B, N] bool.
        next_value, next_alive: [B, N] after the last step.
        arrived: [T, B, N] bool (``None``: no agent ever takes over a slot).
    """
    T = rewards.shape[0]
    own, cont = _own_rewards(rewards, dones, arrived)
    alive_next = torch.cat([alive[1:], next_alive.unsqueeze(0)], 0).to(rewards.dtype)
    value_next = torch.cat([values[1:], next_value.unsqueeze(0)], 0)
    m = cont * alive_next  # [T, B, N]
    delta = own + gamma * m * value_next - values
    out = torch.empty_like(rewards)
    running = torch.zeros_like(next_value, dtype=rewards.dtype)
    for t in range(T - 1, -1, -1):
        running = delta[t] + gamma * lam * m[t] * running
        out[t] = running
    return out


def team_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Replace each agent's entry by the mean over the alive agents of its environment-step."""
    m = mask.to(x.dtype)
    mean = (x * m).sum(-1, keepdim=True) / m.sum(-1, keepdim=True).clamp_min(1.0)
    return mean.expand_as(x)


def masked_normalize(x: Tensor, mask: Tensor, eps: float = 1e-8) -> Tensor:
    """Standardise ``x`` over the entries where ``mask`` is true."""
    m = mask.to(x.dtype)
    n = m.sum().clamp_min(1.0)
    mean = (x * m).sum() / n
    var = (((x - mean) * m) ** 2).sum() / n
    return (x - mean) / (var.sqrt() + eps)


@dataclass
class LossTerms:
    """``loss`` is what is differentiated; the rest are per-alive-agent-step means, for logs."""

    loss: Tensor
    policy_loss: Tensor
    value_loss: Tensor
    entropy: Tensor
    approx_kl: Optional[Tensor] = None
    clip_fraction: Optional[Tensor] = None
    floor_penalty: Optional[Tensor] = None


def policy_gradient_loss(log_prob: Tensor, value: Tensor, entropy: Tensor, advantages: Tensor,
                         returns: Tensor, mask: Tensor, normalizer: float, value_coef: float,
                         entropy_coef: float, old_log_prob: Optional[Tensor] = None,
                         clip: float = 0.2, floor_penalty: Optional[Tensor] = None,
                         floor_coef: float = 0.0, old_value: Optional[Tensor] = None,
                         value_clip: Optional[float] = None) -> LossTerms:
    """The summed loss over alive agent-steps divided by ``normalizer``.

    Args:
        log_prob: [T, B, N] log-probability of the taken actions (env action plus the policy's
            internal decisions), with gradient.
        value: [T, B, N] value estimates, with gradient.
        entropy: [T, B, N] entropy of the policy's distributions, with gradient.
        advantages, returns: [T, B, N] targets, without gradient.
        mask: [T, B, N] bool, alive agents.
        normalizer: the divisor (env steps of the batch over all processes for the paper).
        value_coef: beta; entropy_coef: weight of the entropy bonus.
        old_log_prob: ``None`` for REINFORCE / A2C; the behaviour policy's log-probabilities
            [T, B, N] for PPO's clipped surrogate.
        clip: PPO's epsilon.
        floor_penalty: [T, B, N] exploration-floor penalty with gradient (``None``: none),
            added with weight ``floor_coef`` (``TrainConfig.min_action_prob``).
        old_value, value_clip: the values at collection [T, B, N] and the clip range of the
            value error (``TrainConfig.value_clip``; both or neither).
    """
    if (old_value is None) != (value_clip is None):
        raise ValueError("policy_gradient_loss: old_value and value_clip go together")
    m = mask.to(value.dtype)
    n_alive = m.sum().clamp_min(1.0)
    adv = advantages.detach()
    if old_log_prob is None:
        pg = -adv * log_prob
        approx_kl = clip_fraction = None
    else:
        log_ratio = log_prob - old_log_prob.detach()
        ratio = log_ratio.exp()
        pg = -torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
        with torch.no_grad():
            approx_kl = (((ratio - 1.0) - log_ratio) * m).sum() / n_alive
            clip_fraction = (((ratio - 1.0).abs() > clip).to(m.dtype) * m).sum() / n_alive
    target = returns.detach()
    vf = (value - target) ** 2
    if value_clip is not None:
        old = old_value.detach()
        clipped = old + (value - old).clamp(-value_clip, value_clip)
        vf = torch.maximum(vf, (clipped - target) ** 2)
    pg_sum, vf_sum, ent_sum = (pg * m).sum(), (vf * m).sum(), (entropy * m).sum()
    total = pg_sum + value_coef * vf_sum - entropy_coef * ent_sum
    floor_mean = None
    if floor_penalty is not None:
        floor_sum = (floor_penalty * m).sum()
        total = total + floor_coef * floor_sum
        floor_mean = floor_sum.detach() / n_alive
    return LossTerms(loss=total / normalizer, policy_loss=pg_sum.detach() / n_alive,
                     value_loss=vf_sum.detach() / n_alive, entropy=ent_sum.detach() / n_alive,
                     approx_kl=approx_kl, clip_fraction=clip_fraction, floor_penalty=floor_mean)
