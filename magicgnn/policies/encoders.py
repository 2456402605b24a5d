"""Building blocks shared by the policies: the per-agent recurrent encoder and the action heads.

Every policy of the paper (MAGIC and its baselines) starts the same way: an observation encoder
:math:`e(o_i)` (one ``Linear``) feeding an ``LSTMCell`` whose parameters are shared by all agents.
These helpers run that core on ``[B, N, ...]`` tensors by folding agents into the batch.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn

# Observations denser than this go through the dense GEMM (see ``sparse_linear``).
_SPARSE_MAX_DENSITY = 0.05


class _SparseInputLinear(torch.autograd.Function):
    """``x @ W^T + b`` for a mostly-zero ``x`` without gradient, as a sparse (COO) matmul.

    The predator-prey observations are ~1% ones (one-hot grids of ~900 entries): the dense GEMM
    and its weight-gradient GEMM spend ~99% of their FLOPs on zeros; the sparse products cost a
    small fraction of that (the nonzero scan dominates). Same function up to float32
    summation order; no gradient w.r.t. ``x``.
    """

    @staticmethod
    def forward(ctx, rows: Tensor, cols: Tensor, vals: Tensor, n: int, weight: Tensor,
                bias: Optional[Tensor]) -> Tensor:
        d = weight.size(1)
        # nonzero() lists entries in row-major order: the indices are sorted and unique
        x = torch.sparse_coo_tensor(torch.stack([rows, cols]), vals, (n, d), is_coalesced=True,
                                    check_invariants=False)  # valid by construction
        # a contiguous W^T: the COO product with the transposed view is ~3x slower
        out = torch.sparse.mm(x, weight.t().contiguous())  # [n, out]
        if bias is not None:
            out = out + bias
        ctx.save_for_backward(rows, cols, vals)
        ctx.shape = (n, d)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        rows, cols, vals = ctx.saved_tensors
        n, d = ctx.shape
        grad_w = grad_b = None
        if ctx.needs_input_grad[4]:
            # dW = grad^T x = (x^T grad)^T, with x^T as a sparse [d, n] matrix
            xt = torch.sparse_coo_tensor(torch.stack([cols, rows]), vals, (d, n),
                                         check_invariants=False)
            grad_w = torch.sparse.mm(xt, grad).t().contiguous()
        if ctx.needs_input_grad[5]:
            grad_b = grad.sum(0)
        return None, None, None, None, grad_w, grad_b


def sparse_linear(lin: nn.Linear, x: Tensor) -> Optional[Tensor]:
    """``lin(x)`` computed from the nonzeros of ``x`` (see :class:`_SparseInputLinear`) when
    ``x`` is on CPU, has the weight's float dtype, no gradient, and at most
    ``_SPARSE_MAX_DENSITY`` nonzeros; ``None`` when ``x`` has more nonzeros (the caller then uses
    the dense ``lin(x)``); ``lin(x)`` itself in the other cases."""
    w = lin.weight
    if (x.device.type != "cpu" or w.device.type != "cpu" or x.dtype != w.dtype
            or x.requires_grad or x.layout != torch.strided or x.numel() == 0
            or torch.is_autocast_enabled("cpu")):
        return lin(x)
    flat = x.reshape(-1)
    idx = flat.nonzero().squeeze(1)  # one scan; on CPU no device sync is involved
    if idx.numel() > _SPARSE_MAX_DENSITY * flat.numel():
        return None
    d = x.size(-1)
    n = flat.numel() // d
    rows, cols = idx // d, idx % d
    out = _SparseInputLinear.apply(rows, cols, flat.index_select(0, idx), n, w, lin.bias)
    return out.view(*x.shape[:-1], w.size(0))


def check_state(state, batch_size: int, num_agents: int, shapes, name: str = "state") -> None:
    """Raise ``ValueError`` unless ``state`` is a tuple whose tensors start with ``[B, N]`` and
    have the trailing ``shapes`` (one tuple per entry)."""
    if not isinstance(state, (tuple, list)) or len(state) != len(shapes):
        raise ValueError(f"{name}: expected a tuple of {len(shapes)} tensors, got {type(state).__name__}"
                         f" of length {len(state) if isinstance(state, (tuple, list)) else '?'}")
    for k, (s, tail) in enumerate(zip(state, shapes)):
        want = [batch_size, num_agents, *tail]
        if not isinstance(s, Tensor) or list(s.shape) != want:
            got = list(s.shape) if isinstance(s, Tensor) else type(s).__name__
            raise ValueError(f"{name}[{k}]: expected shape {want}, got {got}")


class RecurrentEncoder(nn.Module):
    r"""Observation encoder followed by an LSTM cell, shared across agents (paper eq. 3):

    .. math::
        x_i = W_e o_i + b_e, \qquad h_i^t, c_i^t = \mathrm{LSTMCell}(x_i + u_i, (h_i^{t-1}, c_i^{t-1}))

    where :math:`u_i` is an optional extra input (CommNet's communication vector).

    Args:
        obs_dim (int): observation size :math:`D`.
        hidden_size (int): size of :math:`x`, :math:`h` and :math:`c`.

    Shapes:
        - **encode:** obs :math:`(B, N, D)` -> :math:`(B, N, H)`
        - **step:** x :math:`(B, N, H)`, h, c :math:`(B, N, H)` -> h, c :math:`(B, N, H)`
    """

    def __init__(self, obs_dim: int, hidden_size: int):
        super().__init__()
        self.obs_encoder = nn.Linear(obs_dim, hidden_size)
        self.lstm_cell = nn.LSTMCell(hidden_size, hidden_size)
        # Grid observations are mostly zeros: encode them from their nonzeros (sparse_linear).
        # Once an observation batch turns out dense, stop scanning for nonzeros (not saved).
        self._sparse_obs = True

    def initial_state(self, batch_size: int, num_agents: int) -> Tuple[Tensor, Tensor]:
        """Zero ``(h, c)``, each [B, N, H], with the parameters' dtype and device."""
        p = self.obs_encoder.weight
        z = torch.zeros(batch_size, num_agents, self.lstm_cell.hidden_size, dtype=p.dtype,
                        device=p.device)
        return (z, z.clone())

    def encode(self, obs: Tensor) -> Tensor:
        if self._sparse_obs:
            out = sparse_linear(self.obs_encoder, obs)
            if out is not None:
                return out
            self._sparse_obs = False
        return self.obs_encoder(obs)

    def step(self, x: Tensor, h: Tensor, c: Tensor) -> Tuple[Tensor, Tensor]:
        B, N, H = x.shape
        h, c = self.lstm_cell(x.reshape(B * N, H), (h.reshape(B * N, H), c.reshape(B * N, H)))
        return h.view(B, N, H), c.view(B, N, H)


class ActorCriticHeads(nn.Module):
    r"""Policy and value heads on a per-agent feature :math:`z_i`:
    :math:`\text{logits}_i = W_\pi z_i + b_\pi`, :math:`V_i = w_V^\top z_i + b_V`.

    Shapes:
        z :math:`(B, N, F)` -> logits :math:`(B, N, A)`, value :math:`(B, N)`
    """

    def __init__(self, in_features: int, num_actions: int):
        super().__init__()
        self.policy_head = nn.Linear(in_features, num_actions)
        self.value_head = nn.Linear(in_features, 1)

    def forward(self, z: Tensor) -> Tuple[Tensor, Tensor]:
        return self.policy_head(z), self.value_head(z).squeeze(-1)


def check_bool(value, name: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected a bool, got {value!r}")
    return value


def positive_int(value, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return value
