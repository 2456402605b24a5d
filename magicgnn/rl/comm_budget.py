r"""A communication budget: a cost on the expected density of the learned graphs (not in the paper).

MAGIC's scheduler is trained only by the policy loss, and nothing in the paper or its code pushes
the other way, so the policy gradient may keep every edge. The budget adds

.. math::
    \mathcal{L}_{comm} = \lambda\, \bar p, \qquad
    \bar p = \frac{1}{R \sum_t |\mathcal{P}_t|} \sum_{r, t} \sum_{(i, j) \in \mathcal{P}_t}
    p^{(r)}_{t, ij}

to the loss, where :math:`p_{ij} = P(g_{ij} = 1)` is the scheduler's edge probability before the
Gumbel noise (``PolicyOutput.edge_probs``) and :math:`\mathcal{P}_t` the alive (receiver,
sender) pairs of step :math:`t`, the diagonal included (the paper's density convention). Since
:math:`P(g_{ij} = 1) = p_{ij}` exactly for a straight-through Gumbel sample, :math:`\bar p` is
the expected density of the sampled graphs, and its gradient reaches the pair logits directly,
not only through the straight-through estimator.

``comm_cost`` fixes :math:`\lambda` (Vijay et al. 2021 put such a penalty on Gumbel-softmax
communication). ``target_density`` adapts it instead by dual ascent, in log space as SAC tunes
its temperature, after every update :math:`k`:

.. math::
    \log \lambda_{k+1} = \log \lambda_k + \eta\, (\bar p_k - \rho),

so :math:`\lambda` grows while the density is above the target :math:`\rho` and shrinks below it
(``comm_cost_lr`` = :math:`\eta`; :math:`\lambda_0` = ``comm_cost``, or ``1e-3`` if that is 0).
:math:`\lambda` is part of the checkpoint, so a resumed run continues it exactly.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

DEFAULT_INITIAL_LAMBDA = 1e-3
# log lambda stays in [log 1e-8, log 1e4]: a controller that ran into a bound recovers in a
# bounded number of updates instead of having to undo an unbounded excursion
LAMBDA_RANGE = (1e-8, 1e4)


def alive_pairs(alive: Tensor) -> Tensor:
    """The number of alive (receiver, sender) pairs, diagonal included, summed over every
    leading dimension of ``alive`` ``[..., N]``: ``sum n_alive^2`` (a float tensor)."""
    n = alive.to(torch.float32).sum(-1)
    return (n * n).sum()


class CommBudget:
    """λ of the communication cost and its dual ascent (see the module docstring).

    Args:
        comm_cost (float): λ (fixed), or its start with ``target_density``. (default: 0)
        target_density (float, optional): adapt λ so that the expected density settles here.
        lr (float): the dual step η. (default: 0.05)
    """

    def __init__(self, comm_cost: float = 0.0, target_density: Optional[float] = None,
                 lr: float = 0.05):
        self.target_density = target_density
        self.lr = float(lr)
        if target_density is not None and comm_cost <= 0:
            comm_cost = DEFAULT_INITIAL_LAMBDA
        self.lam = float(comm_cost)

    @property
    def active(self) -> bool:
        """Whether the loss has a communication term (λ > 0 or a target)."""
        return self.lam > 0 or self.target_density is not None

    def cost(self, prob_sum: Optional[Tensor], pairs: float, policy_name: str = "the policy") -> Tensor:
        """:math:`\\lambda \\bar p` from the summed edge probabilities ``prob_sum`` ``[R]`` (with
        gradient) over ``pairs`` alive pairs (over all processes: each process passes its own
        sum, and the summed gradients are then λ times the gradient of the global mean)."""
        if prob_sum is None:
            raise ValueError(f"comm_cost / target_density: {policy_name} returns no edge_probs "
                             f"(a communication budget needs a policy with a learned graph, "
                             f"e.g. magic)")
        R = max(prob_sum.numel(), 1)
        return self.lam * prob_sum.sum() / (R * max(float(pairs), 1.0))

    def update(self, density: float) -> None:
        """One dual step after an update whose expected density was ``density`` (no-op without
        a target, or when the density is not a number: a batch without alive pairs)."""
        if self.target_density is None or not math.isfinite(density):
            return
        log_lam = math.log(self.lam) + self.lr * (density - self.target_density)
        lo, hi = LAMBDA_RANGE
        self.lam = min(max(math.exp(log_lam), lo), hi)

    def state_dict(self) -> dict:
        return {"lam": self.lam}

    def load_state_dict(self, state: dict) -> None:
        self.lam = float(state["lam"])
