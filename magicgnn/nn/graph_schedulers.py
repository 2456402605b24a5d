"""Non-learned graph sources with the :class:`Scheduler` interface."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._validation import check_dense_graph, check_mask, check_rank, check_self_loops
from .scheduler import apply_mask, apply_self_loops


class CompleteScheduler(torch.nn.Module):
    r"""Everyone talks to everyone alive: :math:`g_{ij} = m_i m_j` (the paper's Traffic Junction
    setting, Scheduler off).

    Args:
        self_loops (str, optional): ``"keep"`` / ``"add"`` (diagonal 1) or ``"remove"``
            (diagonal 0). The complete graph has self-loops, so ``"keep"`` equals ``"add"``.
            (default: :obj:`"keep"`)

    Shapes:
        - **input:** ``x`` :math:`(B, N, C)` (only its shape is used), ``mask`` :math:`(B, N)`
        - **output:** :math:`(B, N, N)`
    """

    def __init__(self, self_loops: str = "keep"):
        super().__init__()
        self.self_loops = check_self_loops(self_loops)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None,
                deterministic: Optional[bool] = None) -> Tensor:
        check_rank("x", x, 3, "[B, N, C]")
        B, N, _ = x.shape
        mask = check_mask(mask, B, N)
        adj = torch.ones(B, N, N, dtype=x.dtype if x.is_floating_point() else torch.float32,
                         device=x.device)
        return apply_mask(apply_self_loops(adj, self.self_loops), mask)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(self_loops={self.self_loops!r})"


class FixedScheduler(torch.nn.Module):
    r"""A fixed graph :math:`g` (``[N, N]`` shared by the batch, or ``[B, N, N]``), masked:
    :math:`g_{ij} m_i m_j`. Row = receiver, column = sender; values in [0, 1].

    Args:
        adj (Tensor): the graph, stored as a buffer.
        name (str, optional): what error messages call it (:class:`CommStack` passes
            ``"graphs[l]"``, its own argument). (default: :obj:`"adj"`)

    Shapes:
        - **input:** ``x`` :math:`(B, N, C)` (only its shape is used), ``mask`` :math:`(B, N)`
        - **output:** :math:`(B, N, N)`
    """

    def __init__(self, adj: Tensor, name: str = "adj"):
        super().__init__()
        self.name = name
        if not isinstance(adj, Tensor) or adj.dim() not in (2, 3) or adj.size(-1) != adj.size(-2):
            shape = tuple(adj.shape) if isinstance(adj, Tensor) else type(adj).__name__
            raise ValueError(f"{name} must have shape [N, N] or [B, N, N], got {shape}")
        adj = adj.float() if not adj.is_floating_point() else adj
        check_dense_graph(name, adj, adj.size(0) if adj.dim() == 3 else 1, adj.size(-1))
        self.register_buffer("adj", adj.detach().clone())

    def forward(self, x: Tensor, mask: Optional[Tensor] = None,
                deterministic: Optional[bool] = None) -> Tensor:
        check_rank("x", x, 3, "[B, N, C]")
        B, N, _ = x.shape
        if self.adj.size(-1) != N:
            raise ValueError(f"x must have N = {self.adj.size(-1)} agents (from the fixed "
                             f"{self.name} of shape {tuple(self.adj.shape)}), got x of shape "
                             f"{tuple(x.shape)}")
        adj = check_dense_graph(self.name, self.adj, B, N)
        mask = check_mask(mask, B, N)
        dtype = x.dtype if x.is_floating_point() else adj.dtype
        return apply_mask(adj.to(dtype), mask)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(N={self.adj.size(-1)})"
