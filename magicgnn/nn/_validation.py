"""Input checks shared by the layers: each raises a ``ValueError`` naming the argument and shapes."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

SELF_LOOP_MODES = ("keep", "add", "remove")
ATTENTION_KINDS = ("gat", "gatv2")


def check_self_loops(self_loops: str) -> str:
    if self_loops not in SELF_LOOP_MODES:
        raise ValueError(
            f"self_loops must be one of {SELF_LOOP_MODES}, got {self_loops!r}")
    return self_loops


def check_attention(attention: str) -> str:
    if attention not in ATTENTION_KINDS:
        raise ValueError(f"attention must be one of {ATTENTION_KINDS}, got {attention!r}")
    return attention


def check_rank(name: str, t: Tensor, rank: int, layout: str) -> None:
    if not isinstance(t, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape {layout}, got {type(t).__name__}")
    if t.dim() != rank:
        raise ValueError(
            f"{name} must have shape {layout} ({rank} dims), got shape {tuple(t.shape)}")


def check_unit_interval(name: str, t: Tensor) -> None:
    """Weights must lie in [0, 1] (NaN also fails). One host sync; skipped for empty tensors."""
    if t.numel() == 0:
        return
    if not torch.is_floating_point(t):
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {t.dtype}")
    t = t.detach()
    # one fused test and one host sync; min/max are computed only for the error message
    if not bool(((t >= 0) & (t <= 1)).all()):  # also False for NaN
        lo, hi = torch.aminmax(t)
        raise ValueError(
            f"{name} must have all values in [0, 1], got min {lo.item():.4g}, max {hi.item():.4g} "
            f"(shape {tuple(t.shape)})")


def check_mask(mask: Optional[Tensor], batch: int, num_nodes: int) -> Optional[Tensor]:
    """Returns the mask as bool [B, N] (or None)."""
    if mask is None:
        return None
    check_rank("mask", mask, 2, "[B, N]")
    if tuple(mask.shape) != (batch, num_nodes):
        raise ValueError(
            f"mask must have shape [B, N] = {(batch, num_nodes)}, got {tuple(mask.shape)}")
    return mask if mask.dtype == torch.bool else mask != 0


def check_dense_graph(name: str, adj: Tensor, batch: int, num_nodes: int,
                      x_name: str = "x", check_range: bool = True) -> Tensor:
    """Accepts [N, N] (shared by the batch) or [B, N, N]; returns [B, N, N], range-checked
    unless ``check_range`` is False (for graphs the library built itself)."""
    if not isinstance(adj, Tensor) or adj.dim() not in (2, 3):
        shape = tuple(adj.shape) if isinstance(adj, Tensor) else type(adj).__name__
        raise ValueError(f"{name} must have shape [B, N, N] or [N, N], got {shape}")
    if adj.dim() == 2:
        adj = adj.unsqueeze(0).expand(batch, -1, -1)
    if adj.size(-1) != num_nodes or adj.size(-2) != num_nodes:
        raise ValueError(
            f"{name} must have shape [B, N, N] with N = {num_nodes} (from {x_name}), "
            f"got {tuple(adj.shape)}")
    if adj.size(0) != batch:
        raise ValueError(
            f"{name} must have batch size B = {batch} (from {x_name}), got {tuple(adj.shape)}")
    if check_range:
        check_unit_interval(name, adj)
    return adj


def check_per_round(name: str, value, rounds: int) -> Sequence:
    if isinstance(value, (str, Tensor)) or not isinstance(value, Sequence):
        raise ValueError(f"{name} must be a sequence of length rounds={rounds}, got {value!r}")
    if len(value) != rounds:
        raise ValueError(
            f"{name} must have length rounds={rounds}, got length {len(value)}: {value!r}")
    return value
