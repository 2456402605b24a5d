"""Tensor checks shared by the layers and the policies (features, masks, graphs, recurrent
states) and the layers' option checks: each raises a ``ValueError`` naming the argument and
shapes. Sizes and switches are checked by ``magicgnn._checks`` (the layers in its ``MUST_BE``
wording), which the simulators share.

Value checks (finite features, graph weights in [0, 1]) cost a host sync each; the private
``_trusted=True`` of the layers' ``forward`` skips them for inputs the library built itself (the
policies' hot path), as it skips the range check of the graphs they built.
Dtype and shape checks are free and always run.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

SELF_LOOP_MODES = ("keep", "add", "remove")
ATTENTION_KINDS = ("gat", "gatv2")
ADJACENCY_GRADS = ("eq8", "reference")


def check_self_loops(self_loops: str) -> str:
    if self_loops not in SELF_LOOP_MODES:
        raise ValueError(
            f"self_loops must be one of {SELF_LOOP_MODES}, got {self_loops!r}")
    return self_loops


def check_attention(attention: str) -> str:
    if attention not in ATTENTION_KINDS:
        raise ValueError(f"attention must be one of {ATTENTION_KINDS}, got {attention!r}")
    return attention


EDGE_GRADIENTS = ("straight_through", "reinforce")


def check_edge_gradient(edge_gradient: str) -> str:
    if edge_gradient not in EDGE_GRADIENTS:
        raise ValueError(f"edge_gradient must be one of {EDGE_GRADIENTS}, got {edge_gradient!r}")
    return edge_gradient


def check_adjacency_grad(adjacency_grad: str) -> str:
    if adjacency_grad not in ADJACENCY_GRADS:
        raise ValueError(f"adjacency_grad must be one of {ADJACENCY_GRADS}, got {adjacency_grad!r}")
    return adjacency_grad


def check_features(name: str, x: Tensor, module: torch.nn.Module, trusted: bool = False) -> None:
    """``x`` must be floating point, of the dtype of ``module``'s parameters (otherwise the
    first matmul fails with "expected m1 and m2 to have the same dtype", naming neither), and
    finite unless ``trusted`` (NaN or inf features give NaN 0/1 graphs without an error)."""
    if not torch.is_floating_point(x):
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype} "
                         f"(convert it with {name}.float())")
    param = next(module.parameters(), None)
    if param is not None and x.dtype != param.dtype:
        raise ValueError(f"{name} has dtype {x.dtype} but the layer's parameters are {param.dtype}; "
                         f"convert one of them ({name}.to({param.dtype}) or layer.to({x.dtype}))")
    if not trusted and x.numel() and not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} must be finite, got {bad} NaN or inf value(s) in shape "
                         f"{tuple(x.shape)}")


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
    """Returns the mask as bool [B, N] (or None). A non-bool mask must hold only 0 and 1: a
    value such as 0.5 has no meaning as present or absent, so it is refused, not rounded."""
    if mask is None:
        return None
    check_rank("mask", mask, 2, "[B, N]")
    if tuple(mask.shape) != (batch, num_nodes):
        raise ValueError(
            f"mask must have shape [B, N] = {(batch, num_nodes)}, got {tuple(mask.shape)}")
    if mask.dtype == torch.bool:
        return mask
    if mask.numel() and not bool(((mask == 0) | (mask == 1)).all()):
        odd = mask[(mask != 0) & (mask != 1)].flatten()[:3].tolist()
        raise ValueError(f"mask must be bool or hold only 0 and 1, got values such as {odd}")
    return mask != 0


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


def check_state(state, batch_size: int, num_agents: int, shapes, name: str = "state") -> None:
    """Raise ``ValueError`` unless ``state`` (a policy's recurrent state) is a tuple whose
    tensors start with ``[B, N]`` and have the trailing ``shapes`` (one tuple per entry)."""
    if not isinstance(state, (tuple, list)) or len(state) != len(shapes):
        raise ValueError(f"{name}: expected a tuple of {len(shapes)} tensors, got {type(state).__name__}"
                         f" of length {len(state) if isinstance(state, (tuple, list)) else '?'}")
    for k, (s, tail) in enumerate(zip(state, shapes)):
        want = [batch_size, num_agents, *tail]
        if not isinstance(s, Tensor) or list(s.shape) != want:
            got = list(s.shape) if isinstance(s, Tensor) else type(s).__name__
            raise ValueError(f"{name}[{k}]: expected shape {want}, got {got}")
