"""MAGIC's Scheduler + Message Processor as a stack of L communication rounds."""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from .._checks import MUST_BE, positive_int
from ._validation import (check_adjacency_grad, check_attention, check_edge_gradient, check_features,
                          check_mask, check_per_round, check_rank, check_self_loops)
from .dense_diff_gat_conv import DenseDiffGATConv
from .diff_gat_conv import DiffGATConv
from .graph_schedulers import CompleteScheduler, FixedScheduler
from .masks import pair_mask
from .scheduler import Scheduler
from .sparse_scheduler import SparseScheduler

_ACTIVATIONS = {"elu": F.elu, "relu": F.relu, "tanh": torch.tanh, "none": lambda x: x}
_GRAPH_KINDS = ("learned", "shared", "complete")
# The paper's two-round defaults. Left at these objects with rounds != 2, they extend to
# (4, ..., 4, 1) heads and all-learned graphs instead of failing the length check.
_DEFAULT_HEADS = (4, 1)
_DEFAULT_GRAPHS = ("learned", "learned")


def round_defaults(rounds: int, heads=None, graphs=None) -> Tuple[Sequence, Sequence]:
    """The paper's per-round settings extended to ``rounds``: ``heads`` ``None`` gives
    ``(4, ..., 4, 1)``, ``graphs`` ``None`` gives ``("learned",) * rounds``; given ones are
    returned as they are, except that a single graph kind (a str or a tensor) is refused with a
    ``ValueError`` (a sequence of ``rounds`` kinds is expected)."""
    if heads is None:
        heads = (4,) * (rounds - 1) + (1,)
    if graphs is None:
        graphs = ("learned",) * rounds
    if isinstance(graphs, (str, Tensor)):
        raise ValueError(f"graphs must be a sequence of {rounds} graph kinds, got {graphs!r}")
    return heads, graphs


def alive_edges(mask: Optional[Tensor], batch: int, num_nodes: int,
                device=None) -> Tuple[Tuple[Tensor, Tensor, Tensor], Tensor]:
    """The sparse graph over ``B * N`` nodes that stands for ``B`` dense ``[N, N]`` graphs.

    Every (alive receiver, alive sender) pair becomes an edge, including those where a graph
    is 0: a zero weight still has a gradient, which the learned scheduler needs. Returns
    ``pairs = (b, i, j)`` (so a dense graph's edge weights ``[E]`` are ``adj[pairs]``) and
    ``edge_index`` ``[2, E]`` (row 0 = sender ``b * N + j``, row 1 = receiver ``b * N + i``).
    """
    N = num_nodes
    if mask is None:
        valid = torch.ones(batch, N, N, dtype=torch.bool, device=device)
    else:
        valid = pair_mask(mask)
    pairs = valid.nonzero(as_tuple=True)  # (b, i, j)
    b, i, j = pairs
    return pairs, torch.stack([b * N + j, b * N + i])


def _activation(activation: Union[str, Callable, None]) -> Callable:
    """The activation between rounds: a name of ``_ACTIVATIONS`` (``None``: none) or a callable."""
    if activation is None:
        activation = "none"
    if isinstance(activation, str):
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(_ACTIVATIONS)} or a callable, "
                             f"got {activation!r}")
        return _ACTIVATIONS[activation]
    if callable(activation):
        return activation
    raise ValueError(f"activation must be a str or callable, got {activation!r}")


def _as_graph(l: int, kind):
    """``graphs[l]`` with a matrix given as nested lists (JSON: CLI, run.json) made a tensor."""
    if not isinstance(kind, (list, tuple)):
        return kind
    try:
        return torch.tensor(kind, dtype=torch.float32)
    except (TypeError, ValueError):
        raise ValueError(f"graphs[{l}] must be one of {_GRAPH_KINDS}, a tensor or an "
                         f"[N, N] matrix of numbers (nested lists), got {kind!r}") from None


class CommStack(torch.nn.Module):
    r"""``rounds`` rounds of MAGIC communication (paper §4.1-4.3): in round :math:`l` a graph
    source produces :math:`G^{(l)}` and a graph-attention layer processes the messages over it,

    .. math::
        G^{(l)} = \mathrm{Sched}^{(l)}(\mathbf{s}, \mathbf{m}), \qquad
        \mathbf{m}^{(l)} = \sigma\left(\mathrm{DiffGAT}^{(l)}(\mathbf{m}^{(l-1)}, G^{(l)})\right),

    with :math:`\mathbf{m}^{(0)} = \mathbf{x}`, :math:`\mathbf{s}` the scheduler input (default
    :math:`\mathbf{x}`; MAGIC passes the LSTM state), :math:`\sigma` the activation on every round
    but the last. Intermediate rounds output ``hidden_channels`` per head, heads concatenated;
    the last outputs ``out_channels``, heads averaged. The paper's setting is the default:
    ``CommStack(128, 128)`` = 2 rounds, 4 heads x 32 then 1 head, both graphs learned, the second
    scheduler head sharing the first one's GAT encoder (computed once).

    ``graphs[l]`` is ``"learned"`` (a :class:`Scheduler` head of its own; every learned head
    after the first reads the first one's encoder output), ``"shared"`` (round :math:`l-1`'s
    graph), ``"complete"`` (:class:`CompleteScheduler`) or a fixed ``[N, N]`` / ``[B, N, N]``
    tensor (:class:`FixedScheduler`; also given as nested lists, as JSON holds it). Gradients of a loss on the output reach every learned
    scheduler through the straight-through graphs. Masked agents' output rows are zero.

    Args:
        in_channels (int): message size :math:`C_{in}`.
        out_channels (int): output size :math:`C_{out}`.
        rounds (int, optional): number of rounds :math:`L \ge 1`. (default: :obj:`2`)
        hidden_channels (int, optional): per-head size of intermediate rounds.
            (default: :obj:`32`)
        heads (int or Sequence[int], optional): heads per round (length ``rounds``); the
            default extends to ``(4,) * (rounds - 1) + (1,)``. (default: :obj:`(4, 1)`)
        graphs (Sequence, optional): graph source per round (length ``rounds``); the default
            extends to ``("learned",) * rounds``. (default: :obj:`("learned", "learned")`)
        scheduler_encoder (bool, optional): learned schedulers use a GAT encoder.
            (default: :obj:`True`)
        scheduler_encoder_channels (int, optional): encoder output size. (default: :obj:`32`)
        scheduler_encoder_heads (int, optional): encoder heads. (default: :obj:`8`)
        directed (bool, optional): learned graphs directed (else symmetric).
            (default: :obj:`True`)
        self_loops (str, optional): self-loop option of the learned and complete schedulers
            (``"keep"``, ``"add"``, ``"remove"``). (default: :obj:`"keep"`)
        tau (float, optional): Gumbel-softmax temperature. (default: :obj:`1.0`)
        activation (str or callable, optional): ``"elu"``, ``"relu"``, ``"tanh"``, ``"none"``
            or a callable, after every round but the last. (default: :obj:`"elu"`)
        dropout (float, optional): attention dropout of the processor layers.
            (default: :obj:`0.0`)
        form (str, optional): ``"dense"`` (:class:`DenseDiffGATConv`, batched ``[B, N, N]``) or
            ``"sparse"`` (:class:`DiffGATConv` over the flattened batch, every alive pair an
            edge). Both compute the same function; dense is faster at the paper's sizes
            (``benchmarks/bench_comm_stack.py``). (default: :obj:`"dense"`)
        scheduler_in_channels (int, optional): size of the scheduler input; ``None`` means
            ``in_channels``. (default: :obj:`None`)
        attention (str, optional): score of the processor layers, ``"gat"`` (the paper's) or
            ``"gatv2"`` (per-receiver ranking of the senders, see :class:`DiffGATConv`); the
            scheduler's encoder keeps GAT. (default: :obj:`"gat"`)
        adjacency_grad (str, optional): gradient of the processor layers in the graph:
            ``"eq8"`` (exact) or ``"reference"`` (the original code's formula, same forward
            value; see :class:`DiffGATConv`). (default: :obj:`"eq8"`)
        edge_gradient (str, optional): how the learned schedulers' scores are trained,
            ``"straight_through"`` (the paper) or ``"reinforce"`` (graphs returned without
            gradient; the caller adds :func:`~magicgnn.nn.gumbel.edge_log_prob` of ``graphs``
            and ``probs`` to its policy-gradient loss; see :class:`Scheduler`).
            (default: :obj:`"straight_through"`)

    ``forward(..., return_probs=True)`` also returns the edge probabilities ``probs``
    :math:`(L, B, N, N)`: a learned round's :math:`p_{ij} = P(g_{ij} = 1)` with gradient
    (:meth:`Scheduler.forward_from_encoding`), a shared round's those of the round it shares, a
    complete or fixed round's graph itself (constant).

    ``forward(..., sender_gate=gamma)`` (``gamma`` :math:`(B, N)`, values in [0, 1], a per-agent
    send decision, for example ``magicgnn.policies.comm_ops.BinaryGate``'s) keeps sender
    :math:`j`'s column of every learned and complete round's graph only where it is open,
    :math:`G_{ij} \gamma_j` (a shared round reuses the gated graph; a fixed graph is left as
    given). ``probs`` are returned before the gate.

    **Candidate graphs** bound who may talk to whom at this step (a communication range, see
    :class:`~magicgnn.nn.CandidateGraph`): every round, the learned schedulers' GAT encoder
    included, sees only the candidate pairs, so nothing crosses the candidate graph (an agent's
    output depends on agents within ``rounds + 1`` candidate hops with a scheduler encoder).
    The sparse form takes them as ``edge_index`` :math:`(2, E)` over the flattened agents
    :math:`bN + i` (row 0 = sender), costs :math:`O(E)` and returns the graphs and ``probs`` as
    edge weights :math:`(L, E)` on those edges (0 on edges touching a masked agent); the dense
    form takes ``candidates`` :math:`(B, N, N)` bool (row = receiver) and multiplies every
    round's graph by it. On the same candidates both compute the same function (tested).

    Shapes:
        - **input:** ``x`` :math:`(B, N, C_{in})`, ``mask`` :math:`(B, N)` bool or ``None``,
          ``scheduler_input`` :math:`(B, N, C_s)` or ``None``
        - **output:** ``(out, graphs)``: ``out`` :math:`(B, N, C_{out})`, ``graphs``
          :math:`(L, B, N, N)` (round :math:`l`'s graph, row = receiver, column = sender)
    """

    def __init__(self, in_channels: int, out_channels: int, rounds: int = 2,
                 hidden_channels: int = 32, heads: Union[int, Sequence[int]] = _DEFAULT_HEADS,
                 graphs: Sequence = _DEFAULT_GRAPHS, scheduler_encoder: bool = True,
                 scheduler_encoder_channels: int = 32, scheduler_encoder_heads: int = 8,
                 directed: bool = True, self_loops: str = "keep", tau: float = 1.0,
                 activation: Union[str, Callable, None] = "elu", dropout: float = 0.0,
                 form: str = "dense", scheduler_in_channels: Optional[int] = None,
                 attention: str = "gat", adjacency_grad: str = "eq8",
                 edge_gradient: str = "straight_through"):
        super().__init__()
        in_channels = positive_int("in_channels", in_channels, message=MUST_BE)
        out_channels = positive_int("out_channels", out_channels, message=MUST_BE)
        hidden_channels = positive_int("hidden_channels", hidden_channels, message=MUST_BE)
        if not isinstance(rounds, int) or rounds < 1:
            raise ValueError(f"rounds must be an int >= 1, got {rounds!r}")
        if form not in ("dense", "sparse"):
            raise ValueError(f"form must be 'dense' or 'sparse', got {form!r}")
        heads, graphs = round_defaults(rounds, None if heads is _DEFAULT_HEADS else heads,
                                       None if graphs is _DEFAULT_GRAPHS else graphs)
        if isinstance(heads, int):
            heads = (heads,) * rounds
        heads = tuple(check_per_round("heads", heads, rounds))
        graphs = tuple(check_per_round("graphs", graphs, rounds))
        check_self_loops(self_loops)
        self.attention = check_attention(attention)
        self.adjacency_grad = check_adjacency_grad(adjacency_grad)
        self.edge_gradient = check_edge_gradient(edge_gradient)
        self._act = _activation(activation)
        self.in_channels, self.out_channels, self.rounds = in_channels, out_channels, rounds
        self.hidden_channels, self.heads, self.form = hidden_channels, heads, form
        self.scheduler_in_channels = scheduler_in_channels or in_channels
        # attention pruning (not in the paper; dense form): an edge whose attention is below
        # this in every head is dropped and the round's attention renormalised without it
        self.prune_attention = 0.0
        self.prune_topk = 0  # or: each receiver keeps its k most attended senders
        self._build_graph_sources(graphs, self_loops, dict(
            use_encoder=scheduler_encoder, encoder_channels=scheduler_encoder_channels,
            encoder_heads=scheduler_encoder_heads, directed=directed, self_loops=self_loops,
            tau=tau, edge_gradient=edge_gradient))
        conv_cls = DenseDiffGATConv if form == "dense" else DiffGATConv
        self.convs = torch.nn.ModuleList()  # the processors
        dim = in_channels
        for l in range(rounds):
            last = l == rounds - 1
            out = out_channels if last else hidden_channels
            self.convs.append(conv_cls(dim, out, heads=heads[l], concat=not last,
                                       dropout=dropout, attention=attention,
                                       adjacency_grad=adjacency_grad))
            dim = out if last else out * heads[l]

    def _build_graph_sources(self, graphs: Sequence, self_loops: str, scheduler_options: dict):
        """``self.schedulers``, a ``ModuleDict`` keyed by round (``"shared"`` rounds have no
        module), and ``self.graph_kinds``; every learned head after the first is given the
        first one's encoder."""
        self.graph_kinds = []
        self.schedulers = torch.nn.ModuleDict()
        self._first_learned: Optional[str] = None  # key of the scheduler owning the encoder
        for l, kind in enumerate(graphs):
            kind = _as_graph(l, kind)
            if isinstance(kind, torch.Tensor):
                self.graph_kinds.append("fixed")
                self.schedulers[str(l)] = FixedScheduler(kind, name=f"graphs[{l}]")
            elif kind == "shared":
                if l == 0:
                    raise ValueError("graphs[0] cannot be 'shared' (there is no previous round)")
                self.graph_kinds.append("shared")
            elif kind == "complete":
                self.graph_kinds.append("complete")
                self.schedulers[str(l)] = CompleteScheduler(self_loops=self_loops)
            elif kind == "learned":
                self.graph_kinds.append("learned")
                first = self._first_learned
                shared_enc = self.schedulers[first].encoder if first is not None else None
                # the sparse form's schedulers encode and score on edges (same parameters)
                sched_cls = Scheduler if self.form == "dense" else SparseScheduler
                self.schedulers[str(l)] = sched_cls(self.scheduler_in_channels, encoder=shared_enc,
                                                    **scheduler_options)
                if first is None:
                    self._first_learned = str(l)
            else:
                raise ValueError(f"graphs[{l}] must be one of {_GRAPH_KINDS} or a tensor, "
                                 f"got {kind!r}")

    def reset_parameters(self):
        for conv in self.convs:
            conv.reset_parameters()
        for sched in self.schedulers.values():
            if hasattr(sched, "reset_parameters"):
                sched.reset_parameters()

    def forward(self, x: Tensor, mask: Optional[Tensor] = None,
                scheduler_input: Optional[Tensor] = None,
                deterministic: Optional[bool] = None, *, edge_index: Optional[Tensor] = None,
                candidates: Optional[Tensor] = None, return_probs: bool = False, sender_gate: Optional[Tensor] = None,
                _trusted: bool = False):
        """The rounds on ``x`` (see the class docstring): ``(out, graphs)``, or
        ``(out, graphs, probs)`` with ``return_probs``."""
        # ``_trusted`` is private (the policies pass it for inputs they built): skips the
        # finiteness checks of ``x`` and ``scheduler_input`` (a host sync each)
        mask, s, sender_gate = self._check_inputs(x, mask, scheduler_input, sender_gate, _trusted)
        if edge_index is not None:
            return self._forward_candidates(x, s, mask, edge_index, deterministic, return_probs,
                                            sender_gate, _trusted)
        if sender_gate is not None:
            sender_gate = sender_gate.unsqueeze(1)  # [B, 1(i), N(j)]
        if candidates is not None:
            candidates = self._check_candidates(candidates, x)
        B, N, _ = x.shape
        pairs = edge_index = None
        if self.form == "sparse":
            # every alive (receiver, sender) pair is an edge, also where g = 0 (it has a gradient)
            pairs, edge_index = alive_edges(mask, B, N, x.device)
        z = self._encode(s, mask, candidates, edge_index)
        graphs, probs = [], []
        h = x
        trusted = False  # graph built by our own schedulers (already in [0, 1]), not user-given
        for l, kind in enumerate(self.graph_kinds):
            if kind != "shared":
                trusted = kind in ("learned", "complete")
            adj, p = self._round_graph(l, kind, z, s, mask, deterministic, return_probs,
                                       graphs, probs)
            adj = adj.to(x.dtype)
            if candidates is not None and kind != "shared":  # nothing off the candidate pairs
                adj = adj * candidates
                p = None if p is None else p * candidates
            if sender_gate is not None and kind in ("learned", "complete"):
                adj = adj * sender_gate  # closed senders' columns zeroed (values stay in [0, 1])
            graphs.append(adj)
            if return_probs:
                probs.append(p.to(x.dtype))
            if (self.prune_attention > 0.0 or self.prune_topk) and kind != "fixed":
                if self.form != "dense":
                    raise ValueError("prune_attention: needs CommStack(form='dense')")
                adj = self._pruned(l, h, adj, mask)
                graphs[-1] = adj
            h = self._process(l, h, adj, mask, trusted, pairs, edge_index)
            if l < self.rounds - 1:
                h = self._act(h)
        if return_probs:
            return h, torch.stack(graphs), torch.stack(probs)
        return h, torch.stack(graphs)

    def _check_inputs(self, x: Tensor, mask: Optional[Tensor], scheduler_input: Optional[Tensor],
                      sender_gate: Optional[Tensor], trusted: bool):
        """The checked ``mask``, the scheduler input ``s`` (``x`` by default) and ``sender_gate``
        in ``x``'s dtype."""
        check_rank("x", x, 3, "[B, N, C]")
        B, N, C = x.shape
        if C != self.in_channels:
            raise ValueError(f"x must have shape [B, N, {self.in_channels}] (in_channels), "
                             f"got {tuple(x.shape)}")
        check_features("x", x, self, trusted=trusted)
        mask = check_mask(mask, B, N)
        s = x if scheduler_input is None else scheduler_input
        check_rank("scheduler_input", s, 3, "[B, N, C_s]")
        if s.shape[:2] != (B, N) or s.size(-1) != self.scheduler_in_channels:
            raise ValueError(f"scheduler_input must have shape [B, N, C_s] = "
                             f"{(B, N, self.scheduler_in_channels)} (from x {tuple(x.shape)}), "
                             f"got {tuple(s.shape)}")
        if scheduler_input is not None:
            check_features("scheduler_input", s, self, trusted=trusted)
        if sender_gate is not None:
            if tuple(sender_gate.shape) != (B, N):
                raise ValueError(f"sender_gate must have shape [B, N] = {(B, N)} (from x), "
                                 f"got {tuple(sender_gate.shape)}")
            sender_gate = sender_gate.to(x.dtype)
        return mask, s, sender_gate

    def _check_candidates(self, candidates: Tensor, x: Tensor) -> Tensor:
        """The dense candidate mask ``[B, N, N]`` (bool) checked, in ``x``'s dtype."""
        B, N, _ = x.shape
        if self.form != "dense":
            raise ValueError("candidates: a dense candidate mask needs CommStack(form='dense'); "
                             "the sparse form takes the candidate edges as edge_index")
        if tuple(candidates.shape) != (B, N, N) or candidates.dtype != torch.bool:
            raise ValueError(f"candidates must be a bool tensor of shape [B, N, N] = "
                             f"{(B, N, N)} (from x), got {tuple(candidates.shape)} of dtype "
                             f"{candidates.dtype}")
        return candidates.to(x.dtype)

    def _encode(self, s: Tensor, mask: Optional[Tensor], candidates: Optional[Tensor],
                edge_index: Optional[Tensor]) -> Optional[Tensor]:
        """The shared scheduler encoder's output ``[B, N, C_enc]``, computed once for all
        learned heads (``None`` without a learned round)."""
        if self._first_learned is None:
            return None
        enc = self.schedulers[self._first_learned]
        if self.form == "sparse":
            B, N, _ = s.shape
            return enc.encode_sparse(s.reshape(B * N, -1), edge_index, _trusted=True).view(B, N, -1)
        return enc.encode(s, mask, graph=candidates, _trusted=True)

    def _round_graph(self, l: int, kind: str, z: Optional[Tensor], s: Tensor,
                     mask: Optional[Tensor], deterministic: Optional[bool], return_probs: bool,
                     graphs: list, probs: list):
        """Round ``l``'s dense graph and its edge probabilities (``None`` without
        ``return_probs``); a shared round's are the previous round's."""
        if kind == "shared":
            return graphs[-1], probs[-1] if return_probs else None
        if kind == "learned":
            adj = self.schedulers[str(l)].forward_from_encoding(
                z, mask, deterministic, return_probs=return_probs, _trusted=True)
            return adj if return_probs else (adj, None)
        adj = self.schedulers[str(l)](s, mask)
        return adj, adj.detach() if return_probs else None

    def _process(self, l: int, h: Tensor, adj: Tensor, mask: Optional[Tensor], trusted: bool,
                 pairs, edge_index: Optional[Tensor]) -> Tensor:
        """Round ``l``'s GAT layer on the messages ``h`` ``[B, N, C]`` over ``adj``."""
        if self.form == "dense":
            # private flag: skips only the conv's range check of adj (a host sync per call)
            return self.convs[l](h, adj, mask, _trusted=trusted)
        B, N, _ = h.shape
        h = self.convs[l](h.reshape(B * N, -1), edge_index, adj[pairs],
                          _trusted=trusted).view(B, N, -1)
        if mask is not None:
            h = h * mask.unsqueeze(-1).to(h.dtype)  # as dense: masked rows are zero
        return h

    def _pruned(self, l: int, h: Tensor, adj: Tensor, mask: Optional[Tensor]) -> Tensor:
        """Round ``l``'s graph with the edges of low attention dropped (``prune_attention``:
        below the threshold in every head; ``prune_topk``: outside each receiver's ``k`` most
        attended senders), as a constant mask, so the kept edges' gradients are unchanged."""
        score = self.convs[l].attention_weights(h, adj, mask).detach().amax(-1)  # [B, N, N]
        keep = torch.ones_like(adj, dtype=torch.bool)
        if self.prune_attention > 0.0:
            keep &= score >= self.prune_attention
        if self.prune_topk:
            k = min(self.prune_topk, adj.size(-1))
            top = score.topk(k, dim=-1).indices
            keep &= torch.zeros_like(keep).scatter_(-1, top, True)
        return adj * keep.to(adj.dtype)

    def _forward_candidates(self, x: Tensor, s: Tensor, mask: Optional[Tensor], edge_index: Tensor,
                            deterministic: Optional[bool], return_probs: bool,
                            sender_gate: Optional[Tensor], trusted: bool):
        """The rounds on a candidate graph: every scheduler, encoder and processor sees only
        its edges (among alive agents); graphs are returned as edge weights ``[L, E]``."""
        B, N, _ = x.shape
        if self.prune_attention > 0.0 or self.prune_topk:
            raise ValueError("prune_attention / prune_topk: need the dense form; a candidate graph "
                             "(edge_index) runs the sparse one")
        self._check_edge_index(edge_index, B * N, trusted)
        E = edge_index.size(1)
        keep = None
        ei = edge_index
        if mask is not None:  # absent agents neither send nor receive, the encoder included
            alive = mask.reshape(-1)
            keep = alive[edge_index[0]] & alive[edge_index[1]]
            ei = edge_index[:, keep]
        z = None
        if self._first_learned is not None:
            z = self.schedulers[self._first_learned].encode_sparse(
                s.reshape(B * N, -1), ei, _trusted=True)
        h = x.reshape(B * N, -1)
        live = None if mask is None else mask.reshape(-1, 1).to(x.dtype)
        weights, probs = [], []
        for l, kind in enumerate(self.graph_kinds):
            if kind == "shared":
                w, p = weights[-1], probs[-1]
            else:
                w, p = self._edge_weights(l, kind, z, ei, h, deterministic, B, N, x.dtype)
                if sender_gate is not None and kind in ("learned", "complete"):
                    w = w * sender_gate.reshape(-1)[ei[0]]  # closed senders' edges zeroed
            weights.append(w)
            probs.append(p.to(x.dtype))
            h = self.convs[l](h, ei, w, _trusted=True)
            if live is not None:
                h = h * live  # as dense: absent agents' rows are zero
            if l < self.rounds - 1:
                h = self._act(h)
        out = h.view(B, N, -1)
        graphs, probs = torch.stack(weights), torch.stack(probs)  # [L, E'] over the kept edges
        if keep is not None:  # back to the given edge list: dropped edges weigh 0
            graphs = graphs.new_zeros(self.rounds, E).index_copy(1, keep.nonzero().view(-1), graphs)
            probs = probs.new_zeros(self.rounds, E).index_copy(1, keep.nonzero().view(-1), probs)
        return (out, graphs, probs) if return_probs else (out, graphs)

    def _check_edge_index(self, edge_index, num_nodes: int, trusted: bool) -> None:
        """``edge_index`` is a long ``[2, E]`` over the ``num_nodes = B * N`` flattened agents."""
        if self.form != "sparse":
            raise ValueError("edge_index: a candidate graph needs CommStack(form='sparse')")
        if (not isinstance(edge_index, Tensor) or edge_index.dim() != 2 or edge_index.size(0) != 2
                or edge_index.dtype != torch.long):
            shape = tuple(edge_index.shape) if isinstance(edge_index, Tensor) else type(edge_index).__name__
            raise ValueError(f"edge_index must be a long tensor of shape [2, E], got {shape}"
                             + (f" of dtype {edge_index.dtype}" if isinstance(edge_index, Tensor) else ""))
        if not trusted and edge_index.numel() and (int(edge_index.min()) < 0
                                                   or int(edge_index.max()) >= num_nodes):
            raise ValueError(f"edge_index must index the B * N = {num_nodes} flattened agents "
                             f"(node b * N + i), got values in [{int(edge_index.min())}, "
                             f"{int(edge_index.max())}]")

    def _edge_weights(self, l: int, kind: str, z: Optional[Tensor], ei: Tensor, h: Tensor,
                      deterministic: Optional[bool], B: int, N: int, dtype: torch.dtype):
        """Round ``l``'s graph (not shared) as weights ``[E']`` on the edges ``ei`` (row 0 =
        sender ``bN + j``), in ``dtype``, and its edge probabilities (``h``: the messages, whose
        dtype and device a complete graph's unit weights take)."""
        src, dst = ei
        if kind == "learned":
            w, p = self.schedulers[str(l)].sample_edges(z, ei, deterministic, return_probs=True)
        elif kind == "complete":
            w = h.new_ones(ei.size(1))
            if self.schedulers[str(l)].self_loops == "remove":
                w = w.masked_fill(src == dst, 0.0)
            p = w
        else:  # fixed [N, N] or [B, N, N]: its entry (receiver i, sender j) per edge
            adj = self.schedulers[str(l)].adj.to(dtype)
            if adj.size(-1) != N:
                raise ValueError(f"x must have N = {adj.size(-1)} agents (from the fixed "
                                 f"graphs[{l}] of shape {tuple(adj.shape)}), got {N}")
            if adj.dim() == 3 and adj.size(0) not in (1, B):
                raise ValueError(f"graphs[{l}] must have batch size 1 or B = {B} (from "
                                 f"x), got {tuple(adj.shape)}")
            b = dst // N if adj.dim() == 3 and adj.size(0) == B else torch.zeros_like(dst)
            w = adj.reshape(-1, N, N)[b, dst % N, src % N]
            p = w
        return w.to(dtype), p

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"rounds={self.rounds}, heads={self.heads}, graphs={tuple(self.graph_kinds)}, "
                f"form={self.form!r}" + (", attention='gatv2'" if self.attention == "gatv2" else "")
                + (f", adjacency_grad={self.adjacency_grad!r}" if self.adjacency_grad != "eq8" else "")
                + (f", edge_gradient={self.edge_gradient!r})" if self.edge_gradient != "straight_through"
                   else ")"))
