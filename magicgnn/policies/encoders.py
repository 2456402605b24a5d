"""Building blocks shared by the policies: the per-agent recurrent encoder and the action heads.

Every policy of the paper (MAGIC and its baselines) starts the same way: an observation encoder
:math:`e(o_i)` (one ``Linear``) feeding an ``LSTMCell`` whose parameters are shared by all agents.
These helpers run that core on ``[B, N, ...]`` tensors by folding agents into the batch.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Optional, Tuple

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
        self.value_hidden = positive_int(value_hidden, "value_hidden")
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


def check_bool(value, name: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected a bool, got {value!r}")
    return value


def positive_int(value, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return value
