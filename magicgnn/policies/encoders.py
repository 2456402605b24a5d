"""The per-agent recurrent encoder shared by the policies (:class:`RecurrentEncoder`).

Every policy of the paper (MAGIC and its baselines) starts the same way: an observation encoder
:math:`e(o_i)` (one ``Linear``) feeding an ``LSTMCell`` whose parameters are shared by all agents.
:class:`RecurrentEncoder` runs that core on ``[B, N, ...]`` tensors by folding agents into the
batch, mostly-zero observations through the sparse products of ``sparse_input.py``. The action
and value heads are in ``heads.py``.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from .sparse_input import _SparseInputLinear, _sparse_eligible, _sparse_parts, sparse_linear


class _InputSequence:
    """The input products of a whole observation sequence ``obs_seq`` [T, B, N, D], computed by
    one :class:`_SparseInputLinear` over its ``T B N`` rows the first time a step asks for one
    (``kind``: ``"encode"``, :math:`W_e o + b_e`, or ``"folded"``, the folded LSTM input of
    :meth:`RecurrentEncoder.encode_step`), then handed out step by step.

    Why: PPO re-evaluates a stored batch step by step. Per step, the sparse product's backward
    writes a dense ``[D, out]`` weight gradient (about 2 MB for Predator-Prey's 936 inputs) and
    autograd adds it to the others; one product over the sequence writes it once (MAPPO's
    update on PP-5 1.1x faster). Each row's forward value is the per-step one exactly (the
    embedding bag sums a row's nonzeros alone); the weight gradient is the same sum in another
    order. A step is served only when its ``obs`` is the view ``obs_seq[t]`` of the next step
    ``t``, and only when every step would take the sparse path on its own (the density rule
    of :func:`sparse_linear`); otherwise the caller computes the step as usual."""

    def __init__(self, obs_seq: Tensor):
        self.obs_seq = obs_seq
        self.next = 0
        self.kind = None
        self.steps = None  # the per-step products, [B N, out] each
        self.off = False  # some step is too dense: serve nothing

    def take(self, obs: Tensor, kind: str, encoder: "RecurrentEncoder") -> Optional[Tensor]:
        """The product of kind ``kind`` for ``obs``, or ``None`` (compute it as usual)."""
        if self.off or self.next >= self.obs_seq.shape[0]:
            return None
        expected = self.obs_seq[self.next]
        if (obs.data_ptr() != expected.data_ptr() or obs.shape != expected.shape
                or obs.stride() != expected.stride()):
            return None
        if self.steps is None:
            self._compute(kind, encoder)
            if self.off:
                return None
        elif kind != self.kind:
            return None
        out = self.steps[self.next]
        self.next += 1
        return out

    def _compute(self, kind: str, encoder: "RecurrentEncoder") -> None:
        T = self.obs_seq.shape[0]
        parts = _sparse_parts(self.obs_seq, steps=T)
        if parts is None:
            self.off = True  # a step would take the dense product on its own
            return
        rows, cols, vals, n = parts
        if kind == "folded":
            wt, b = encoder._folded_input()
        else:
            lin = encoder.obs_encoder
            wt, b = lin.weight.t().contiguous(), lin.bias
        out = _SparseInputLinear.apply(rows, cols, vals, n, wt, b)
        # split, not indexing: its backward assembles the T gradients in one node
        self.steps = out.split(n // T)
        self.kind = kind


@contextmanager
def input_sequence(module: nn.Module, obs_seq: Tensor):
    """While open, every :class:`RecurrentEncoder` in ``module`` computes the input products of
    ``obs_seq[0], obs_seq[1], ...`` (passed to it in that order, as views of ``obs_seq``) in one
    sparse product (:class:`_InputSequence`). Used by :func:`magicgnn.rl.rollout.replay`; any
    other call is computed as usual."""
    encoders = [m for m in module.modules() if isinstance(m, RecurrentEncoder)]
    for e in encoders:
        e._sequence = _InputSequence(obs_seq)
    try:
        yield
    finally:
        for e in encoders:
            e._sequence = None


class _FoldCache:
    """Holds the folded input weights of a :class:`RecurrentEncoder` between calls. Not part of
    the module's state: a copy or an unpickled module starts empty."""

    def __init__(self):
        self.key = None
        self.value = None

    def clear(self, *_):
        self.key = self.value = None

    def __deepcopy__(self, memo):
        return _FoldCache()

    def __getstate__(self):
        return {}

    def __setstate__(self, state):
        self.clear()


class RecurrentEncoder(nn.Module):
    r"""Observation encoder followed by an LSTM cell, shared across agents (paper eq. 3):

    .. math::
        x_i = W_e o_i + b_e, \qquad h_i^t, c_i^t = \mathrm{LSTMCell}(x_i + u_i, (h_i^{t-1}, c_i^{t-1}))

    where :math:`u_i` is an optional extra input (CommNet's communication vector).

    :meth:`encode_step` computes ``step(encode(obs), h, c)`` (no :math:`u`). For a mostly-zero
    observation batch (see :func:`sparse_linear`) it folds the encoder into the cell's input
    product, :math:`W_{ih}(W_e o + b_e) + b_{ih} = (W_{ih} W_e)\, o + (W_{ih} b_e + b_{ih})`,
    so that the step costs one sparse product with the nonzeros of :math:`o` instead of the
    sparse one plus a dense ``[B N, H] x [H, 4H]`` GEMM (and the two GEMMs of its backward). The
    folded weight :math:`(W_{ih} W_e)^\top` is computed once and reused while the parameters
    stay the same (the cache key holds their identity, storage, version counter and sums, and
    grad mode; a backward pass through it also clears it), so the rollout's steps share one
    node of the autograd graph and its gradient is back-propagated to :math:`W_{ih}, W_e` once
    per backward instead of once per step. Same function as ``step(encode(obs), h, c)`` up to
    float32 rounding.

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
        # The choice is made per call from the batch itself, never remembered: the same
        # observation must give the same result whatever came before it (PPO's replay of a batch,
        # a resumed run), and the sparse and dense products round differently.
        self._fold = _FoldCache()
        self._sequence: Optional[_InputSequence] = None  # set by input_sequence()

    def initial_state(self, batch_size: int, num_agents: int) -> Tuple[Tensor, Tensor]:
        """Zero ``(h, c)``, each [B, N, H], with the parameters' dtype and device."""
        p = self.obs_encoder.weight
        z = torch.zeros(batch_size, num_agents, self.lstm_cell.hidden_size, dtype=p.dtype,
                        device=p.device)
        return (z, z.clone())

    def encode(self, obs: Tensor) -> Tensor:
        if self._sequence is not None and _sparse_eligible(obs, self.obs_encoder.weight):
            out = self._sequence.take(obs, "encode", self)
            if out is not None:
                return out.view(*obs.shape[:-1], out.shape[-1])
        out = sparse_linear(self.obs_encoder, obs)
        return out if out is not None else self.obs_encoder(obs)

    def step(self, x: Tensor, h: Tensor, c: Tensor) -> Tuple[Tensor, Tensor]:
        B, N, H = x.shape
        h, c = self.lstm_cell(x.reshape(B * N, H), (h.reshape(B * N, H), c.reshape(B * N, H)))
        return h.view(B, N, H), c.view(B, N, H)

    def encode_step(self, obs: Tensor, h: Tensor, c: Tensor) -> Tuple[Tensor, Tensor]:
        """``step(encode(obs), h, c)``, with the encoder folded into the cell's input product for
        a mostly-zero ``obs`` (see the class docstring)."""
        cell = self.lstm_cell
        if cell.bias and _sparse_eligible(obs, cell.weight_ih):
            gates = None if self._sequence is None else self._sequence.take(obs, "folded", self)
            if gates is None:
                parts = _sparse_parts(obs)
                if parts is not None:
                    rows, cols, vals, n = parts
                    wt, b = self._folded_input()  # [D, 4H], [4H]
                    gates = _SparseInputLinear.apply(rows, cols, vals, n, wt, b)  # [B N, 4H]
            if gates is not None:
                B, N = obs.shape[:2]
                n, H = B * N, cell.hidden_size
                gates = torch.addmm(gates, h.reshape(n, H), cell.weight_hh.t())
                i, f, g, o = gates.chunk(4, dim=1)  # LSTMCell's gate order
                c = torch.sigmoid(f) * c.reshape(n, H) + torch.sigmoid(i) * torch.tanh(g)
                h = torch.sigmoid(o) * torch.tanh(c)
                return h.view(B, N, H), c.view(B, N, H)
            return self.step(self.obs_encoder(obs), h, c)  # dense: no second scan
        return self.step(self.encode(obs), h, c)

    def _folded_input(self) -> Tuple[Tensor, Tensor]:
        """``((W_ih W_e)^T, W_ih b_e + b_ih + b_hh)``, cached while the parameters are unchanged."""
        cell, enc = self.lstm_cell, self.obs_encoder
        params = (enc.weight, enc.bias, cell.weight_ih, cell.bias_ih, cell.bias_hh)
        grad = torch.is_grad_enabled()
        key = (grad, torch.is_inference_mode_enabled(),
               tuple((id(p), p.data_ptr(), p._version, p.dtype, p.device) for p in params))
        cache = self._fold
        if cache.key == key:
            # the version counter misses writes through ``p.data`` (e.g. a broadcast): compare
            # the parameters' sums too (five reductions, far cheaper than the fold)
            sums = torch.stack([p.detach().sum() for p in params]).tolist()
            if sums == cache.value[2]:
                return cache.value[0], cache.value[1]
        w_e, b_e, w_ih, b_ih, b_hh = params
        wt = torch.mm(w_e.t(), w_ih.t())  # [D, 4H] = (W_ih W_e)^T
        b = torch.addmv(b_ih + b_hh, w_ih, b_e)  # [4H]
        sums = torch.stack([p.detach().sum() for p in params]).tolist()
        cache.key, cache.value = key, (wt, b, sums)
        if wt.requires_grad:
            # once a backward pass went through the folded weight, its graph is freed: fold anew
            wt.register_hook(cache.clear)
        return wt, b
