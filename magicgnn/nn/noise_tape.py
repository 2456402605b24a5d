"""Record the Gumbel noise of a forward pass and play it back, sliced to a subset of the batch.

PPO re-evaluates a batch after collecting it. A learned scheduler's graph depends on Gumbel
noise, so the re-evaluation must use the noise of the collection, or the "old" and "new"
policies differ before any update. With the whole batch this is done by restoring the torch RNG
(``magicgnn.rl.rollout.replay``); a minibatch of environments draws noise of another shape,
so instead every draw of :func:`magicgnn.nn.sample_gumbel` is recorded during collection and
the minibatch's rows of each draw are played back in the same order.

Usage::

    with NoiseTape() as tape:          # record: every draw is appended to tape.draws
        policy(obs, state, alive)
    with NoiseTape.playback([d[rows] for d in tape.draws]):
        policy(obs[rows], ...)         # the same draws, rows only

Draws have the batch as their first dimension (the dense schedulers' ``[B, N, N, 2]``), or one
row per edge of a candidate graph (the sparse scheduler's ``[E, 2]``). The latter are recorded
with the flattened receiver node ``b N + i`` of each row (``row_nodes``, nondecreasing, as the
candidate-graph builders order their edges), and :func:`select_rows` takes an environment's rows
by that::

    draws = [select_rows(d, nodes, rows, num_agents=N) for d, nodes in zip(tape.draws, tape.row_nodes)]

A minibatch's candidate graph, rebuilt from its environments' positions, has the same edges per
environment in the same order, so the rows line up.
"""
from __future__ import annotations

from typing import List, Optional

import torch
from torch import Tensor

_ACTIVE: Optional["NoiseTape"] = None


class NoiseTape:
    """A context that records (``draws=None``) or plays back (``draws`` given) Gumbel draws."""

    def __init__(self, draws: Optional[List[Tensor]] = None):
        self.recording = draws is None
        self.draws: List[Tensor] = [] if draws is None else list(draws)
        # per draw: None (batch-first) or the receiver node of each row (draws per edge)
        self.row_nodes: List[Optional[Tensor]] = []
        self._next = 0
        self._outer: Optional[NoiseTape] = None

    @classmethod
    def playback(cls, draws: List[Tensor]) -> "NoiseTape":
        return cls(draws)

    def __enter__(self) -> "NoiseTape":
        global _ACTIVE
        self._outer, _ACTIVE = _ACTIVE, self
        return self

    def __exit__(self, *exc) -> None:
        global _ACTIVE
        _ACTIVE = self._outer
        if exc[0] is None and not self.recording and self._next != len(self.draws):
            raise RuntimeError(f"NoiseTape: the forward pass used {self._next} of the "
                               f"{len(self.draws)} recorded Gumbel draws (a different computation "
                               f"than the recorded one)")

    def take(self, shape) -> Tensor:
        """The next recorded draw, which must have ``shape``."""
        if self._next >= len(self.draws):
            raise RuntimeError(f"NoiseTape: the forward pass asked for more Gumbel draws than "
                               f"the {len(self.draws)} recorded")
        draw = self.draws[self._next]
        if tuple(draw.shape) != tuple(shape):
            raise RuntimeError(f"NoiseTape: draw {self._next} was recorded with shape "
                               f"{tuple(draw.shape)}, the forward pass asks for {tuple(shape)}")
        self._next += 1
        return draw


def select_rows(draw: Tensor, row_nodes: Optional[Tensor], envs: Tensor, num_agents: int,
                cache: Optional[dict] = None) -> Tensor:
    """The rows of a recorded ``draw`` that belong to the environments ``envs`` (a long tensor,
    in its order): ``draw[envs]`` for a batch-first draw (``row_nodes`` None); for a draw per
    edge, the rows whose receiver node ``row_nodes`` (nondecreasing) lies in
    ``[e N, (e + 1) N)``, environment by environment. ``cache`` (a dict, optional) keeps the row
    index of each ``row_nodes`` tensor, for several draws over the same edges."""
    if row_nodes is None:
        return draw.index_select(0, envs)
    # the same edges (views of one edge_index) give the same key; all are alive while cached
    key = (row_nodes.data_ptr(), row_nodes.numel(), row_nodes.stride(0))
    if cache is not None and key in cache:
        return draw.index_select(0, cache[key])
    if row_nodes.numel() > 1 and bool((row_nodes[1:] < row_nodes[:-1]).any()):
        raise ValueError("select_rows: row_nodes must be nondecreasing (edges ordered by receiver, "
                         "as the candidate-graph builders give them)")
    lo = torch.searchsorted(row_nodes, envs * num_agents)
    count = torch.searchsorted(row_nodes, (envs + 1) * num_agents) - lo
    first = torch.cumsum(count, 0) - count  # where each environment's rows start in the output
    total = int(count.sum())
    idx = (torch.repeat_interleave(lo - first, count)
           + torch.arange(total, device=draw.device))  # lo[e] + (k - first[e]) for its k-th row
    if cache is not None:
        cache[key] = idx
    return draw.index_select(0, idx)


def active() -> Optional[NoiseTape]:
    """The innermost open tape, if any (read by :func:`magicgnn.nn.sample_gumbel`)."""
    return _ACTIVE
