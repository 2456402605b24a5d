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

Dual ascent needs the Lagrangian to have an interior minimum in the density. Where the task's
gain is about linear in the density of the whole graph (every edge on or every edge off), its
minimiser is bang-bang: below some :math:`\lambda^*` all edges stay on, above it all go off,
and :math:`\lambda` oscillates around :math:`\lambda^*` with the density swinging between 0
and 1 (measured on Table 4's task, docs/results.md). ``control="offset"`` holds the density
without a loss term instead: every learned scheduler's ``edge_offset`` :math:`b` (subtracted
from the edge scores, :class:`~magicgnn.nn.Scheduler`) takes, after every update, a step in
logit space,

.. math::
    b_{k+1} = b_k + \eta\, \delta_k, \qquad
    \frac{1}{|S_k|} \sum_{s \in S_k} \sigma(s - \delta_k) = \rho,

where :math:`S_k` are the edge scores :math:`\mathrm{logit}\, p_{ij}` of update :math:`k`'s
batch (all alive pairs, steps and rounds, as a histogram, :func:`solve_offset`): the shift that
would have given that batch the target density exactly. Without the scores (a model outside the
trainer) the step is :math:`\delta_k = \mathrm{logit}\, \bar p_k - \mathrm{logit}\, \rho`,
exact only when all scores are equal: with scores spread over tens of logits (a decisive
scheduler) it undershoots, and the density lags behind the scheduler's own drift. The offset moves the whole graph's
density directly (no optimiser in between), and the schedulers' gradient loses the common mode
of their scores (:meth:`CommBudget.attach`), so the policy gradient is left to decide only
*which* pairs and steps get the edges. :math:`b` is a buffer of the model: in the weights and
checkpoints.

Where the loss is not ours to write (a BenchMARL algorithm), :func:`add_loss_gradient` adds the
cost's gradient to the backward pass of a model's output instead: the forward value is
unchanged and every backward through the output also back-propagates :math:`\lambda \bar p`.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

from .scheduler import Scheduler

DEFAULT_INITIAL_LAMBDA = 1e-3
# log lambda stays in [log 1e-8, log 1e4]: a controller that ran into a bound recovers in a
# bounded number of updates instead of having to undo an unbounded excursion
LAMBDA_RANGE = (1e-8, 1e4)
OFFSET_RANGE = (-100.0, 100.0)  # a safety bound: the solved step follows scores of any spread
CONTROLS = ("lambda", "offset")


def solve_offset(counts: Tensor, centers: Tensor, target: float, iters: int = 60) -> float:
    r"""The shift :math:`\delta` with :math:`\sum_k c_k \sigma(x_k - \delta) / \sum_k c_k =`
    ``target`` for scores at ``centers`` :math:`x_k` with ``counts`` :math:`c_k` (bisection: the
    mean falls as :math:`\delta` grows)."""
    c = counts.detach().to(torch.float64).cpu()
    x = centers.detach().to(torch.float64).cpu()
    c = c / c.sum()
    lo, hi = float(x.min()) - 40.0, float(x.max()) + 40.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if float((c * torch.sigmoid(x - mid)).sum()) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def edge_offsets(model: Optional[torch.nn.Module]) -> list:
    """The ``edge_offset`` buffers of the learned schedulers in ``model`` (each once)."""
    if model is None:
        return []
    return [m.edge_offset for m in model.modules() if isinstance(m, Scheduler)]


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
        lr (float): the controller's step η. (default: 0.05)
        control (str): how ``target_density`` is held: ``"lambda"`` (dual ascent on λ) or
            ``"offset"`` (the schedulers' edge offset; λ stays ``comm_cost``). (default:
            ``"lambda"``)
    """

    def __init__(self, comm_cost: float = 0.0, target_density: Optional[float] = None,
                 lr: float = 0.05, control: str = "lambda"):
        if control not in CONTROLS:
            raise ValueError(f"density_control: expected one of {CONTROLS}, got {control!r}")
        self.control = control
        if not (isinstance(comm_cost, (int, float)) and comm_cost >= 0):
            raise ValueError(f"comm_cost: expected a float >= 0, got {comm_cost!r}")
        if target_density is not None and not (isinstance(target_density, (int, float))
                                               and 0.0 < target_density <= 1.0):
            raise ValueError(f"target_density: expected None or a float in (0, 1], "
                             f"got {target_density!r}")
        if not (isinstance(lr, (int, float)) and lr > 0):
            raise ValueError(f"comm_cost_lr: expected a positive float, got {lr!r}")
        self.target_density = target_density
        self.lr = float(lr)
        if target_density is not None and control == "lambda" and comm_cost <= 0:
            comm_cost = DEFAULT_INITIAL_LAMBDA
        self.lam = float(comm_cost)

    @property
    def active(self) -> bool:
        """Whether there is a budget at all (λ > 0 or a target)."""
        return self.lam > 0 or self.target_density is not None

    @property
    def holds_offset(self) -> bool:
        """Whether the schedulers' edge offset holds a target density (the offset control)."""
        return self.control == "offset" and self.target_density is not None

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

    def update(self, density: float, model: Optional[torch.nn.Module] = None,
               score_hist: Optional[Tensor] = None, score_centers: Optional[Tensor] = None) -> None:
        """One controller step after an update whose expected density was ``density``: λ's dual
        step, or the edge offset of every learned scheduler in ``model``, solved on the batch's
        edge scores when their histogram ``score_hist`` (counts at ``score_centers``) is given
        (no-op without a target, or when the density is not a number: a batch without alive
        pairs)."""
        if self.target_density is None or not math.isfinite(density):
            return
        if self.control == "lambda":
            log_lam = math.log(self.lam) + self.lr * (density - self.target_density)
            lo, hi = LAMBDA_RANGE
            self.lam = min(max(math.exp(log_lam), lo), hi)
            return
        logit = lambda p: math.log(p / (1 - p))
        eps = 1e-6  # a density of exactly 0 or 1 gives a finite step
        if score_hist is not None and float(score_hist.sum()) > 0:
            step = self.lr * solve_offset(score_hist, score_centers, self.target_density)
        else:
            step = self.lr * (logit(min(max(density, eps), 1 - eps))
                              - logit(min(self.target_density, 1 - eps)))
        with torch.no_grad():
            for off in edge_offsets(model):
                off.add_(step).clamp_(*OFFSET_RANGE)

    def attach(self, model: Optional[torch.nn.Module]) -> None:
        """Before training ``model`` with the offset control: its learned schedulers' gradient
        loses the common mode of their scores (``Scheduler.hold_common_mode``), which the
        offset holds instead. No-op for the λ control."""
        if self.holds_offset and model is not None:
            for m in model.modules():
                if isinstance(m, Scheduler):
                    m.hold_common_mode = True

    def offset(self, model: Optional[torch.nn.Module]) -> float:
        """The mean edge offset of the learned schedulers in ``model`` (``nan`` if none)."""
        offs = [float(o) for o in edge_offsets(model)]
        return sum(offs) / len(offs) if offs else math.nan

    def state_dict(self) -> dict:
        return {"lam": self.lam}

    def load_state_dict(self, state: dict) -> None:
        self.lam = float(state["lam"])


class _AddLossGradient(torch.autograd.Function):
    """Identity on ``out``; its backward also sends a gradient of 1 to ``loss``."""

    @staticmethod
    def forward(ctx, out: Tensor, loss: Tensor) -> Tensor:
        ctx.loss_shape = loss.shape
        return out.view_as(out)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        return grad_out, grad_out.new_ones(ctx.loss_shape)


def add_loss_gradient(out: Tensor, loss: Tensor) -> Tensor:
    """``out`` unchanged, but a backward pass through it also back-propagates the scalar
    ``loss``, as if it had been added to the loss being differentiated: how a model adds a term
    to a loss it does not compute (once per backward pass that reaches ``out``)."""
    if loss.dim() != 0:
        raise ValueError(f"loss: expected a scalar tensor, got shape {tuple(loss.shape)}")
    if not (torch.is_grad_enabled() and loss.requires_grad):
        return out
    return _AddLossGradient.apply(out, loss)
