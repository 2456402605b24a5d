"""Linear products of mostly-zero inputs computed from their nonzeros, with their own backward.

The predator-prey observations are one-hot grids, ~1% ones: the encoders of the policies
(``encoders.py``) take this path for such batches. :func:`sparse_linear` is ``lin(x)`` for one
batch; :class:`_SparseInputLinear` is the autograd function behind it, which the encoders also
apply to their folded input weights and to whole observation sequences.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Observations denser than this go through the dense GEMM (see ``sparse_linear``).
_SPARSE_MAX_DENSITY = 0.05


def _nonzeros(flat: Tensor) -> Tensor:
    """Indices of the nonzero entries of a contiguous 1-D float tensor, in increasing order
    (``flat.nonzero().squeeze(1)``), found in two passes: first the nonzero 64-bit words (two
    float32 or one float64 per word, so half the entries for float32; a scan that is ~2x faster
    than the float one at PP's sizes), then the entries of those words. A word with bits set
    but values equal to zero (``-0.0``) is dropped by the second pass, so the result is exactly
    that of ``flat.nonzero()``."""
    per_word = 8 // flat.element_size()
    if (per_word < 1 or flat.numel() % per_word or flat.storage_offset() % per_word
            or not flat.is_contiguous()):
        return flat.nonzero().squeeze(1)
    words = flat.view(torch.int64).nonzero().squeeze(1)  # words holding a nonzero bit pattern
    if per_word == 1:
        sub = flat.index_select(0, words).nonzero().squeeze(1)
        return words.index_select(0, sub)
    pairs = flat.view(-1, per_word).index_select(0, words)  # [k, per_word]
    k, j = pairs.nonzero(as_tuple=True)  # row-major: increasing word, then position
    return words.index_select(0, k) * per_word + j


class _SparseInputLinear(torch.autograd.Function):
    """``x @ W^T + b`` for a mostly-zero ``x`` without gradient, from its nonzeros.

    The predator-prey observations are ~1% ones (one-hot grids of ~900 entries): the dense GEMM
    and its weight-gradient GEMM spend ~99% of their FLOPs on zeros. The forward product is an
    ``embedding_bag`` (per row, the sum of ``vals * W^T[cols]``; ~5x faster than a COO matmul
    here), the weight gradient a COO matmul ``x^T grad``. Same function up to float32 summation
    order; no gradient w.r.t. ``x``. ``weight_t`` is ``W^T`` ``[d, out]``, contiguous.
    """

    @staticmethod
    def forward(ctx, rows: Tensor, cols: Tensor, vals: Tensor, n: int, weight_t: Tensor,
                bias: Optional[Tensor]) -> Tensor:
        d = weight_t.size(0)
        # bag b = the nonzeros of row b (``rows`` is sorted: nonzero() lists them row-major)
        counts = torch.bincount(rows, minlength=n)
        offsets = torch.cumsum(counts, 0) - counts
        out = F.embedding_bag(cols, weight_t, offsets, mode="sum", per_sample_weights=vals)
        if bias is not None:
            out.add_(bias)  # in place: a second output-sized tensor costs its page faults
        ctx.save_for_backward(rows, cols, vals)
        ctx.shape = (n, d)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        rows, cols, vals = ctx.saved_tensors
        n, d = ctx.shape
        grad_w = grad_b = None
        if ctx.needs_input_grad[4]:
            # d(W^T) = x^T grad, with x^T as a sparse [d, n] matrix
            xt = torch.sparse_coo_tensor(torch.stack([cols, rows]), vals, (d, n),
                                         check_invariants=False)
            grad_w = torch.sparse.mm(xt, grad)
        if ctx.needs_input_grad[5]:
            grad_b = grad.sum(0)
        return None, None, None, None, grad_w, grad_b


def _sparse_eligible(x: Tensor, w: Tensor) -> bool:
    """Whether ``x @ w^T`` may take the sparse path: CPU, ``w``'s float dtype, no gradient
    wanted for ``x``, strided, not empty, no autocast."""
    return not (x.device.type != "cpu" or w.device.type != "cpu" or x.dtype != w.dtype
                or x.requires_grad or x.layout != torch.strided or x.numel() == 0
                or torch.is_autocast_enabled("cpu"))


def _sparse_parts(x: Tensor, steps: int = 1):
    """``(rows, cols, vals, n)`` of ``x`` viewed as ``[n, d]``, or ``None`` when more than
    ``_SPARSE_MAX_DENSITY`` of its entries are nonzero; with ``steps > 1`` (``x`` a sequence
    ``[steps, ...]``), when more than that share of some step's entries are."""
    flat = x.reshape(-1)
    idx = _nonzeros(flat)  # on CPU no device sync is involved
    per_step = flat.numel() // steps
    most = idx.numel() if steps == 1 else int(torch.bincount(idx // per_step, minlength=steps).max())
    if most > _SPARSE_MAX_DENSITY * per_step:
        return None
    d = x.size(-1)
    return idx // d, idx % d, flat.index_select(0, idx), flat.numel() // d


def sparse_linear(lin: nn.Linear, x: Tensor) -> Optional[Tensor]:
    """``lin(x)`` computed from the nonzeros of ``x`` (see :class:`_SparseInputLinear`) when
    ``x`` is on CPU, has the weight's float dtype, no gradient, and at most
    ``_SPARSE_MAX_DENSITY`` nonzeros; ``None`` when ``x`` has more nonzeros (the caller then uses
    the dense ``lin(x)``); ``lin(x)`` itself in the other cases."""
    w = lin.weight
    if not _sparse_eligible(x, w):
        return lin(x)
    parts = _sparse_parts(x)
    if parts is None:
        return None
    rows, cols, vals, n = parts
    # a contiguous W^T (a copy that is part of the graph, so the gradient reaches W)
    out = _SparseInputLinear.apply(rows, cols, vals, n, w.t().contiguous(), lin.bias)
    return out.view(*x.shape[:-1], w.size(0))
