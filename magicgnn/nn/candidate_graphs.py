r"""Candidate graphs from agent positions, batched over environments, in memory linear in the edges.

A candidate graph bounds who *may* talk to whom (a communication range, a neighbourhood); a
scheduler then picks among the candidates. Each builder takes positions ``pos`` ``[B, N, D]``
(``B`` environments of ``N`` agent slots) and an optional ``alive`` ``[B, N]`` mask, and returns
``edge_index`` ``[2, E]`` over the flattened nodes ``b N + i`` (row 0 = sender :math:`j`, row 1 =
receiver :math:`i`, PyG's ``source_to_target``), sorted by receiver, then sender. Absent agents
have no edges; environments never connect to each other.

* :func:`radius_graph`: :math:`\{(j, i) : \lVert p_i - p_j \rVert \le r\}`, by a grid hash of cell
  size :math:`r` (only the :math:`3^D` neighbouring cells are compared): time and memory
  :math:`O(E + BN)`, never :math:`O(N^2)`.
* :func:`knn_graph`: the :math:`k` nearest alive agents of each receiver, by blocks of
  receivers against their environment (memory :math:`O(S N)` per block of :math:`S`).
* :func:`complete_graph`: every alive pair (what the dense forms use).

:class:`CandidateGraph` names one of them by a string (``"radius:R"``, ``"knn:K"``,
``"complete"``), as policies and configs take it; :func:`to_dense` scatters edge weights back to
``[L, B, N, N]`` graphs.

PyG's own ``radius_graph`` / ``knn_graph`` need pyg-lib or torch-cluster, which have no build for
the torch versions this library pins; these builders need torch only.
"""
from __future__ import annotations

import itertools
from typing import Optional

import torch
from torch import Tensor

from ._validation import check_mask, check_rank


def _nodes(pos: Tensor, alive: Optional[Tensor]):
    check_rank("pos", pos, 3, "[B, N, D]")
    if not pos.is_floating_point():
        raise ValueError(f"pos must be a floating-point tensor, got {pos.dtype}")
    B, N, _ = pos.shape
    mask = check_mask(alive, B, N)
    ids = torch.arange(B * N, device=pos.device)
    if mask is not None:
        ids = ids[mask.reshape(-1)]
    return B, N, ids


def _sorted(send: Tensor, recv: Tensor, num_nodes: int) -> Tensor:
    order = torch.argsort(recv * num_nodes + send)
    return torch.stack([send[order], recv[order]])


def radius_graph(pos: Tensor, r: float, alive: Optional[Tensor] = None,
                 loop: bool = False) -> Tensor:
    r"""Edges between agents of one environment at distance :math:`\le r` (``loop``: and each
    alive agent to itself). See the module docstring for shapes and order."""
    if not (isinstance(r, (int, float)) and r > 0):
        raise ValueError(f"r must be a positive number, got {r!r}")
    B, N, ids = _nodes(pos, alive)
    p = pos.reshape(B * N, -1)[ids]  # [M, D] alive agents
    M, D = p.shape
    if M == 0:
        return torch.zeros(2, 0, dtype=torch.long, device=pos.device)
    env = ids // N
    cell = torch.floor(p / r).long()  # [M, D]
    cell = cell - cell.min(0).values + 1  # >= 1, so the offsets -1 stay >= 0
    span = cell.max(0).values + 2  # room for +1
    strides = torch.ones(D, dtype=torch.long, device=pos.device)
    for d in range(D - 2, -1, -1):
        strides[d] = strides[d + 1] * span[d + 1]
    per_env = int(strides[0] * span[0])

    def key(c: Tensor) -> Tensor:
        return env * per_env + (c * strides).sum(-1)

    own = key(cell)
    order = torch.argsort(own)
    sorted_keys = own[order]
    senders, receivers = [], []
    arange_m = torch.arange(M, device=pos.device)
    for off in itertools.product((-1, 0, 1), repeat=D):
        k = key(cell + torch.tensor(off, device=pos.device))
        start = torch.searchsorted(sorted_keys, k, right=False)
        count = torch.searchsorted(sorted_keys, k, right=True) - start
        total = int(count.sum())
        if total == 0:
            continue
        recv = torch.repeat_interleave(arange_m, count)  # [P] candidate pairs of this offset
        first = torch.repeat_interleave(torch.cumsum(count, 0) - count, count)
        send = order[torch.repeat_interleave(start, count) + torch.arange(total, device=pos.device) - first]
        close = ((p[recv] - p[send]) ** 2).sum(-1) <= r * r
        if not loop:
            close &= recv != send
        senders.append(send[close])
        receivers.append(recv[close])
    if not senders:
        return torch.zeros(2, 0, dtype=torch.long, device=pos.device)
    return _sorted(ids[torch.cat(senders)], ids[torch.cat(receivers)], B * N)


def knn_graph(pos: Tensor, k: int, alive: Optional[Tensor] = None, loop: bool = False,
              block: int = 256) -> Tensor:
    r"""Each alive agent receives from its ``k`` nearest alive agents of its environment (fewer
    where fewer are alive; ``loop``: itself counted among them). Ties go to the lower slot.
    Receivers are processed ``block`` at a time (memory :math:`O(\text{block} \cdot N)`)."""
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"k must be an int >= 1, got {k!r}")
    if not (isinstance(block, int) and block >= 1):
        raise ValueError(f"block must be an int >= 1, got {block!r}")
    B, N, ids = _nodes(pos, alive)
    mask = check_mask(alive, B, N)
    kk = min(k, N)
    senders, receivers = [], []
    for chunk in torch.split(ids, block):
        env, slot = chunk // N, chunk % N
        d2 = ((pos[env] - pos.reshape(B * N, -1)[chunk].unsqueeze(1)) ** 2).sum(-1)  # [S, N]
        invalid = torch.zeros_like(d2, dtype=torch.bool)
        if mask is not None:
            invalid |= ~mask[env]
        if not loop:
            invalid[torch.arange(len(chunk), device=pos.device), slot] = True
        d2 = d2.masked_fill(invalid, float("inf"))
        # stable order: the distance, then the slot (topk alone does not promise one on ties)
        order = torch.argsort(d2, dim=1, stable=True)[:, :kk]  # [S, kk]
        ok = torch.isfinite(torch.gather(d2, 1, order))
        senders.append((env.unsqueeze(1) * N + order)[ok])
        receivers.append(chunk.unsqueeze(1).expand(-1, kk)[ok])
    if not senders:
        return torch.zeros(2, 0, dtype=torch.long, device=pos.device)
    return _sorted(torch.cat(senders), torch.cat(receivers), B * N)


def complete_graph(batch_size: int, num_agents: int, alive: Optional[Tensor] = None,
                   loop: bool = True, device=None) -> Tensor:
    """Every ordered pair of alive agents of one environment (``loop``: with self-pairs, as the
    dense forms' complete graph has them): :math:`O(B N^2)` edges by definition."""
    N = num_agents
    mask = check_mask(alive, batch_size, N)
    pair = torch.ones(batch_size, N, N, dtype=torch.bool, device=device)
    if mask is not None:
        pair &= mask.unsqueeze(-1) & mask.unsqueeze(-2)
    if not loop:
        pair &= ~torch.eye(N, dtype=torch.bool, device=device)
    b, i, j = pair.nonzero(as_tuple=True)  # row-major: by receiver i, then sender j
    return torch.stack([b * N + j, b * N + i])


def add_self_loops(edge_index: Tensor, pos: Tensor, alive: Optional[Tensor] = None) -> Tensor:
    """``edge_index`` with the self-edge of every alive agent that lacks one, in the builders'
    order."""
    B, N, ids = _nodes(pos, alive)
    src, dst = edge_index
    has = torch.zeros(B * N, dtype=torch.bool, device=pos.device)
    has[dst[src == dst]] = True
    new = ids[~has[ids]]
    return _sorted(torch.cat([src, new]), torch.cat([dst, new]), B * N)


class CandidateGraph:
    r"""A candidate-graph rule named by a string, built from positions at every step:

    * ``"radius:R"``: :func:`radius_graph` with range :math:`R` (a communication range);
    * ``"knn:K"``: :func:`knn_graph`, each agent receiving from its :math:`K` nearest others;
    * ``"complete"``: :func:`complete_graph`, every alive pair;
    * ``"empty"``: no pair of distinct agents (BenchMARL's ``topology: empty``), a control.

    Every alive agent also gets its self-edge (the dense forms' diagonal, where an agent's own
    message enters its attention). ``graph(pos [B, N, D], alive [B, N])`` returns
    ``edge_index`` ``[2, E]`` over the flattened agents ``b N + i``; ``graph.mask(pos, alive)``
    the same candidates as a dense ``[B, N, N]`` bool mask (row = receiver), for the dense forms.
    """

    KINDS = ("radius", "knn", "complete", "empty")

    def __init__(self, spec: str):
        if not isinstance(spec, str):
            raise ValueError(f"candidate_graph must be a str ('radius:R', 'knn:K', 'complete' or "
                             f"'empty'), got {spec!r}")
        kind, _, arg = spec.partition(":")
        self.spec, self.kind = spec, kind
        if kind in ("complete", "empty") and not arg:
            self.value = None
        elif kind == "radius" and _number(arg, float) is not None and float(arg) > 0:
            self.value = float(arg)
        elif kind == "knn" and _number(arg, int) is not None and int(arg) >= 1:
            self.value = int(arg)
        else:
            raise ValueError(f"candidate_graph must be 'radius:R' (R > 0), 'knn:K' (K >= 1), "
                             f"'complete' or 'empty', got {spec!r}")

    def __call__(self, pos: Tensor, alive: Optional[Tensor] = None) -> Tensor:
        if self.kind == "complete":
            check_rank("pos", pos, 3, "[B, N, D]")
            return complete_graph(pos.size(0), pos.size(1), alive=alive, loop=True,
                                  device=pos.device)
        if self.kind == "radius":
            return radius_graph(pos, self.value, alive=alive, loop=True)
        if self.kind == "empty":
            return add_self_loops(torch.zeros(2, 0, dtype=torch.long, device=pos.device), pos, alive)
        return add_self_loops(knn_graph(pos, self.value, alive=alive), pos, alive)

    def mask(self, pos: Tensor, alive: Optional[Tensor] = None) -> Tensor:
        """The candidates as a dense ``[B, N, N]`` bool mask (row = receiver, column = sender)."""
        B, N = pos.shape[:2]
        edge_index = self(pos, alive)
        ones = torch.ones(1, edge_index.size(1), dtype=torch.float32, device=pos.device)
        return to_dense(ones, edge_index, B, N)[0].bool()

    def __repr__(self) -> str:
        return f"CandidateGraph({self.spec!r})"


def _number(text: str, kind):
    try:
        return kind(text)
    except ValueError:
        return None


def per_env_sums(weights: Tensor, edge_index: Tensor, batch_size: int, num_agents: int) -> Tensor:
    """Edge weights ``[L, E]`` summed per environment of the receiver: ``[L, B]``, in memory
    linear in the edges (what the dense forms get by summing ``[L, B, N, N]`` graphs)."""
    env = edge_index[1] // num_agents
    out = weights.new_zeros(weights.size(0), batch_size)
    return out.index_add(1, env, weights)


def to_dense(weights: Tensor, edge_index: Tensor, batch_size: int, num_agents: int) -> Tensor:
    """Edge weights ``[L, E]`` on ``edge_index`` as dense graphs ``[L, B, N, N]`` (row =
    receiver, column = sender; 0 off the edges), with gradient into ``weights``."""
    N = num_agents
    src, dst = edge_index
    flat = dst * N + src % N  # b N N + i N + j
    out = weights.new_zeros(weights.size(0), batch_size * N * N)
    return out.index_copy(1, flat, weights).view(-1, batch_size, N, N)


__all__ = ["radius_graph", "knn_graph", "complete_graph", "add_self_loops", "CandidateGraph",
           "to_dense", "per_env_sums"]
