"""Running normalisation of value targets (the value normalisation of MAPPO).

The value head predicts ``v``, a return in normalised units; the value in return units is

.. math::
    V = \\mu + \\sigma v, \\qquad \\text{target } \\hat R = (R - \\mu) / \\sigma,

with running, debiased estimates (Yu et al. 2022, "The Surprising Effectiveness of PPO in
Cooperative Multi-Agent Games", §4.1, and their code's ``ValueNorm``): after each update's
returns ``R`` (alive agent-steps only),

.. math::
    m_1 \\leftarrow \\beta m_1 + (1 - \\beta)\\, \\overline{R}, \\quad
    m_2 \\leftarrow \\beta m_2 + (1 - \\beta)\\, \\overline{R^2}, \\quad
    d \\leftarrow \\beta d + (1 - \\beta),

and ``mu = m_1 / d``, ``sigma^2 = max(m_2 / d - mu^2, 1e-2)``. Over several processes the
batch means are taken over all of them, so every process holds the same statistics.
"""
from __future__ import annotations

import torch
from torch import Tensor

VAR_FLOOR = 1e-2  # as MAPPO's ValueNorm: early on, a near-constant return would blow up 1 / sigma


class ValueNormalizer:
    """Args:
        beta: decay per update (``TrainConfig.value_norm_beta``).
    """

    def __init__(self, beta: float = 0.99999):
        if not 0.0 < beta < 1.0:
            raise ValueError(f"beta: expected a float in (0, 1), got {beta!r}")
        self.beta = float(beta)
        self.m1 = torch.zeros((), dtype=torch.float64)
        self.m2 = torch.zeros((), dtype=torch.float64)
        self.debias = torch.zeros((), dtype=torch.float64)

    @property
    def ready(self) -> bool:
        """Whether any batch has been seen (before that, ``mu = 0`` and ``sigma = 1``)."""
        return bool(self.debias > 0)

    def mean_std(self) -> tuple[float, float]:
        if not self.ready:
            return 0.0, 1.0
        mu = self.m1 / self.debias
        var = (self.m2 / self.debias - mu * mu).clamp_min(VAR_FLOOR)
        return float(mu), float(var.sqrt())

    def update(self, returns: Tensor, mask: Tensor, all_reduce_sum=None) -> None:
        """Fold in the returns of the alive agent-steps (``mask``) of one update.

        ``all_reduce_sum`` (``DistContext.all_reduce_sum``) sums the batch moments over the
        processes, so each process applies the same update."""
        m = mask.to(torch.float64).cpu()
        r = returns.detach().to(torch.float64).cpu()
        sums = torch.stack([(r * m).sum(), (r * r * m).sum(), m.sum()])
        if all_reduce_sum is not None:
            sums = all_reduce_sum(sums)
        n = float(sums[2])
        if n == 0:
            return
        b = self.beta
        self.m1 = b * self.m1 + (1 - b) * sums[0] / n
        self.m2 = b * self.m2 + (1 - b) * sums[1] / n
        self.debias = b * self.debias + (1 - b)

    def normalize(self, x: Tensor) -> Tensor:
        """``(x - mu) / sigma``, in ``x``'s dtype."""
        mu, sd = self.mean_std()
        return (x - mu) / sd

    def denormalize(self, v: Tensor) -> Tensor:
        """``mu + sigma v``, in ``v``'s dtype."""
        mu, sd = self.mean_std()
        return v * sd + mu

    def state_dict(self) -> dict:
        return {"beta": self.beta, "m1": float(self.m1), "m2": float(self.m2),
                "debias": float(self.debias)}

    def load_state_dict(self, state: dict) -> None:
        if float(state["beta"]) != self.beta:
            raise ValueError(f"value_norm: the checkpoint's beta {state['beta']} differs from "
                             f"the config's {self.beta}")
        self.m1 = torch.tensor(float(state["m1"]), dtype=torch.float64)
        self.m2 = torch.tensor(float(state["m2"]), dtype=torch.float64)
        self.debias = torch.tensor(float(state["debias"]), dtype=torch.float64)
