"""Graph attention whose adjacency is a differentiable weight (sparse, PyG ``MessagePassing``)."""
from __future__ import annotations

from typing import Callable, Optional

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.nn import Parameter
from torch_geometric.nn import MessagePassing
from torch_geometric.nn.dense.linear import Linear
from torch_geometric.nn.inits import glorot, zeros
from torch_geometric.utils import add_self_loops, remove_self_loops, scatter
from torch_geometric.utils import softmax as group_softmax

from .._checks import MUST_BE, positive_int
from ._validation import (check_adjacency_grad, check_attention, check_features, check_rank,
                          check_self_loops, check_unit_interval)
from .reference_attention import reference_attention, with_reference_grad

# Exponents above this are clamped. They only occur on zero-weight edges whose logit exceeds every
# weighted one by > 60 nats; their forward value is 0 either way, only their gradient is capped.
_MAX_EXPONENT = 60.0


def weighted_softmax_sparse(logits: Tensor, weight: Tensor, index: Tensor,
                            num_nodes: int, adjacency_grad: str = "eq8") -> Tensor:
    r"""Per-receiver weighted softmax :math:`g_e e^{s_e} / \sum_{e' \to i} g_{e'} e^{s_{e'}}`.

    ``logits`` ``[E, H]``, ``weight`` ``[E]``, ``index`` ``[E]`` (receiver of each edge); the
    shift and the empty receivers as in :func:`weighted_softmax`. ``adjacency_grad="reference"``:
    the same value, the original code's gradient (``magicgnn.nn.reference_attention``).
    """
    g = weight.unsqueeze(-1)  # [E, 1]
    group_sum = lambda t: scatter(t, index, dim=0, dim_size=num_nodes, reduce="sum")  # [N, H]
    spread = lambda t: t[index]  # [E, H]
    alpha = weighted_softmax(
        logits, g,
        group_max=lambda t: scatter(t, index, dim=0, dim_size=num_nodes, reduce="max"),  # [N, H]
        group_sum=group_sum, spread=spread)
    if adjacency_grad == "eq8":
        return alpha
    ref = reference_attention(logits, g, lambda t: group_softmax(t, index, num_nodes=num_nodes),
                              group_sum, spread)
    return with_reference_grad(alpha, ref)


def weighted_softmax(logits: Tensor, g: Tensor, group_max: Callable[[Tensor], Tensor],
                     group_sum: Callable[[Tensor], Tensor],
                     spread: Callable[[Tensor], Tensor] = lambda t: t) -> Tensor:
    r"""The core of both forms (MAGIC eq. 8): :math:`\alpha_e = g_e e^{s_e - c_i} / \sum_{e' \to i}
    g_{e'} e^{s_{e'} - c_i}` per receiver :math:`i`, with the shift
    :math:`c_i = \max_{e \to i,\, g_e > 0} (s_e + \log g_e)` (detached: it cancels exactly, so the
    gradient is unchanged), which makes the largest weighted term exactly 1.

    A receiver without a positive weight is shifted by its plain maximum logit (so every
    exponent is <= 0 there) and gets all-zero coefficients (0 / 1); exponents are clamped at
    ``_MAX_EXPONENT``. ``group_max`` / ``group_sum`` reduce a per-entry tensor to one per
    receiver, ``spread`` maps that back onto the entries (the sparse form's ``t[index]``; the
    dense form keeps a size-1 sender dimension, which broadcasts).
    """
    positive = g > 0
    # log g only where g > 0, so no -inf / NaN enters the graph.
    shifted = torch.where(positive, logits + torch.log(torch.where(positive, g, 1.0)),
                          torch.full_like(logits, float("-inf"))).detach()
    shift = group_max(shifted)
    # Receivers without a positive weight: shift by the plain max so exp(.) <= 1 there.
    shift = torch.where(torch.isfinite(shift), shift, group_max(logits.detach()))
    shift = torch.nan_to_num(shift, neginf=0.0, posinf=0.0)
    num = g * torch.exp((logits - spread(shift)).clamp(max=_MAX_EXPONENT))
    den = group_sum(num)
    den = torch.where(den > 0, den, torch.ones_like(den))  # empty receiver: 0 / 1 = 0
    return num / spread(den)


class GATParameters:
    r"""What :class:`DiffGATConv` and :class:`~magicgnn.nn.DenseDiffGATConv` share: the
    hyperparameters, the parameters, their initialisation, the repr and the attention scores.

    ``attention="gat"``: ``lin`` (:math:`\mathbf{W}`), ``att_src``, ``att_dst`` and ``bias``,
    names and shapes of PyG 2.8's ``GATConv``, so its state dict loads with ``strict=True``.
    ``attention="gatv2"``: ``lin`` (:math:`\mathbf{W}`, the senders' values), ``lin_dst``
    (:math:`\mathbf{W}_{dst}`), ``att`` (:math:`\mathbf{a}`) and ``bias``, PyG's ``GATv2Conv``
    (``share_weights=False``) with ``lin_l`` renamed ``lin`` and ``lin_r`` renamed ``lin_dst``.
    A mixin for ``torch.nn.Module`` subclasses: call :meth:`_init_gat` in ``__init__`` and
    :meth:`_reset_gat` in ``reset_parameters``."""

    def _init_gat(self, in_channels: int, out_channels: int, heads: int, concat: bool,
                  negative_slope: float, dropout: float, bias: bool, self_loops: str,
                  attention: str = "gat", adjacency_grad: str = "eq8") -> None:
        in_channels = positive_int("in_channels", in_channels, message=MUST_BE)
        out_channels = positive_int("out_channels", out_channels, message=MUST_BE)
        heads = positive_int("heads", heads, message=MUST_BE)
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.heads = heads
        self.concat = concat
        self.negative_slope = negative_slope
        self.dropout = dropout
        self.self_loops = check_self_loops(self_loops)
        self.attention = check_attention(attention)
        self.adjacency_grad = check_adjacency_grad(adjacency_grad)
        # (registration order = state-dict order, as in GATConv / GATv2Conv)
        self.lin = Linear(in_channels, heads * out_channels, bias=False,
                          weight_initializer="glorot")
        if attention == "gat":
            self.att_src = Parameter(torch.empty(1, heads, out_channels))
            self.att_dst = Parameter(torch.empty(1, heads, out_channels))
        else:
            self.lin_dst = Linear(in_channels, heads * out_channels, bias=False,
                                  weight_initializer="glorot")
            self.att = Parameter(torch.empty(1, heads, out_channels))
        if bias:
            self.bias = Parameter(torch.empty(heads * out_channels if concat else out_channels))
        else:
            self.register_parameter("bias", None)

    def _reset_gat(self) -> None:
        """Xavier (Glorot) weights, zero bias."""
        self.lin.reset_parameters()
        if self.attention == "gat":
            glorot(self.att_src)
            glorot(self.att_dst)
        else:
            self.lin_dst.reset_parameters()
            glorot(self.att)
        zeros(self.bias)

    def _v2_scores(self, h_src: Tensor, h_dst: Tensor) -> Tensor:
        r"""GATv2 scores :math:`\mathbf{a}^\top \mathrm{LeakyReLU}(\mathbf{W}_{dst} \mathbf{x}_i
        + \mathbf{W} \mathbf{x}_j)` from broadcastable ``h_src`` (:math:`\mathbf{W} \mathbf{x}_j`)
        and ``h_dst`` (:math:`\mathbf{W}_{dst} \mathbf{x}_i`), each ``[..., H, C]``: ``[..., H]``."""
        return (F.leaky_relu(h_dst + h_src, self.negative_slope) * self.att).sum(-1)

    def __repr__(self) -> str:
        extra = ", attention='gatv2'" if self.attention == "gatv2" else ""
        if self.adjacency_grad != "eq8":
            extra += f", adjacency_grad={self.adjacency_grad!r}"
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"heads={self.heads}{extra})")


class DiffGATConv(GATParameters, MessagePassing):
    r"""Graph attention with a differentiable adjacency, from `"Multi-Agent Graph-Attention
    Communication and Teaming" <https://dl.acm.org/doi/10.5555/3463952.3464065>`_ (MAGIC, eq. 8-9).

    Each edge :math:`j \to i` carries a weight :math:`g_{ij} \in [0, 1]` (for example a
    straight-through Gumbel sample) that scales its attention inside the softmax:

    .. math::
        e_{ij} = \mathrm{LeakyReLU}\left(\mathbf{a}_{dst}^{\top} \mathbf{W} \mathbf{x}_i
        + \mathbf{a}_{src}^{\top} \mathbf{W} \mathbf{x}_j\right), \qquad
        \alpha_{ij} = \frac{g_{ij} \exp(e_{ij})}{\sum_{k \in \mathcal{N}(i)} g_{ik} \exp(e_{ik})},

    .. math::
        \mathbf{x}_i' = \sum_{j \in \mathcal{N}(i)} \alpha_{ij} \mathbf{W} \mathbf{x}_j + \mathbf{b},

    per head, heads concatenated or averaged. With ``attention="gatv2"`` the score is GATv2's
    (`Brody et al., 2022 <https://arxiv.org/abs/2105.14491>`_)
    :math:`e_{ij} = \mathbf{a}^{\top} \mathrm{LeakyReLU}(\mathbf{W}_{dst} \mathbf{x}_i +
    \mathbf{W} \mathbf{x}_j)`: GAT's score is monotone in a sum of a receiver term and a sender
    term, so every receiver ranks the senders in the same order (on a complete graph all agents
    then receive nearly the same message); GATv2's can rank them differently per receiver.
    Unlike :class:`~torch_geometric.nn.conv.GATConv`
    (which uses the graph only to mask), :math:`\partial \mathbf{x}'/\partial g_{ij}` is exact and
    non-zero also for :math:`g_{ij} = 0`, so a loss on the output trains whatever produced
    :math:`g`. The softmax is max-subtracted; a node whose incoming weights are all zero gets zero
    attention, so its output is the bias (never NaN). With unit weights the layer equals
    :class:`~torch_geometric.nn.conv.GATConv` and loads its state dict (``strict=True``); PyG's
    default ``add_self_loops=True`` corresponds to ``self_loops="add"`` here.

    Args:
        in_channels (int): size of each input sample.
        out_channels (int): size of each output sample per head.
        heads (int, optional): number of attention heads. (default: :obj:`1`)
        concat (bool, optional): concatenate the heads (else average them). (default: :obj:`True`)
        negative_slope (float, optional): LeakyReLU slope. (default: :obj:`0.2`)
        dropout (float, optional): dropout on the attention coefficients in training.
            (default: :obj:`0.0`)
        bias (bool, optional): learn an additive bias. (default: :obj:`True`)
        self_loops (str, optional): ``"keep"`` uses the graph as given, ``"add"`` replaces any
            self-loop by one of weight 1 on every node, ``"remove"`` drops self-loops.
            (default: :obj:`"keep"`)
        attention (str, optional): ``"gat"`` (the paper's scores) or ``"gatv2"`` (dynamic
            attention, above). (default: :obj:`"gat"`)
        adjacency_grad (str, optional): ``"eq8"``, the exact derivative of eq. 8, or
            ``"reference"``: the same forward value with the gradient of the original code's
            formula ``g * renorm(softmax(e * g) * g)`` (``magicgnn.nn.reference_attention``),
            which differs from eq. 8's in :math:`g` (labelled, for reproducing the original).
            (default: :obj:`"eq8"`)
        **kwargs (optional): additional arguments of
            :class:`torch_geometric.nn.conv.MessagePassing`.

    Shapes:
        - **input:** node features :math:`(|\mathcal{V}|, F_{in})`, edge indices
          :math:`(2, |\mathcal{E}|)` with ``edge_index[:, e] = (j, i)`` for :math:`j \to i`, edge
          weights :math:`(|\mathcal{E}|)` in [0, 1] or ``None`` (all 1)
        - **output:** :math:`(|\mathcal{V}|, H \cdot F_{out})` if ``concat`` else
          :math:`(|\mathcal{V}|, F_{out})`
    """

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1, concat: bool = True,
                 negative_slope: float = 0.2, dropout: float = 0.0, bias: bool = True,
                 self_loops: str = "keep", attention: str = "gat", adjacency_grad: str = "eq8",
                 **kwargs):
        kwargs.setdefault("aggr", "add")
        super().__init__(node_dim=0, **kwargs)
        self._init_gat(in_channels, out_channels, heads, concat, negative_slope, dropout, bias,
                       self_loops, attention, adjacency_grad)
        self.reset_parameters()

    def reset_parameters(self):
        """Xavier (Glorot) weights, zero bias."""
        super().reset_parameters()
        self._reset_gat()

    def forward(self, x: Tensor, edge_index: Tensor,
                edge_weight: Optional[Tensor] = None, *, _trusted: bool = False) -> Tensor:
        """Messages over the edges ``edge_index`` ``[2, E]`` (row 0 = sender ``j``, row 1 =
        receiver ``i``) of the node features ``x`` ``[N, F_in]``, each edge's attention scaled by
        its weight ``edge_weight`` ``[E]`` in [0, 1] (``None``: all 1), as in the class
        docstring. Returns ``[N, H * F_out]`` (``concat``) or ``[N, F_out]``. Gradients reach
        ``edge_weight``, also where a weight is 0."""
        # ``_trusted`` is private (CommStack passes it for inputs it built): skips the value
        # checks (finite x, edge weights in [0, 1]), which cost a host sync each
        edge_weight = self._check_graph(x, edge_index, edge_weight, _trusted)
        num_nodes = x.size(0)
        if self.self_loops != "keep":
            edge_index, edge_weight = remove_self_loops(edge_index, edge_weight)
            if self.self_loops == "add":
                edge_index, edge_weight = add_self_loops(edge_index, edge_weight, fill_value=1.0,
                                                         num_nodes=num_nodes)

        H, C = self.heads, self.out_channels
        h = self.lin(x).view(-1, H, C)  # [N, H, C]
        src, dst = edge_index[0], edge_index[1]
        if self.attention == "gat":
            alpha_src = (h * self.att_src).sum(-1)  # [N, H]
            alpha_dst = (h * self.att_dst).sum(-1)  # [N, H]
            logits = F.leaky_relu(alpha_src[src] + alpha_dst[dst], self.negative_slope)  # [E, H]
        else:
            h_dst = self.lin_dst(x).view(-1, H, C)  # [N, H, C]
            logits = self._v2_scores(h[src], h_dst[dst])  # [E, H]
        alpha = weighted_softmax_sparse(logits, edge_weight, dst, num_nodes,
                                        self.adjacency_grad)  # [E, H]
        alpha = F.dropout(alpha, p=self.dropout, training=self.training)

        out = self.propagate(edge_index, x=h, alpha=alpha, size=(num_nodes, num_nodes))  # [N, H, C]
        out = out.reshape(-1, H * C) if self.concat else out.mean(dim=1)
        if self.bias is not None:
            out = out + self.bias
        return out

    def _check_graph(self, x: Tensor, edge_index: Tensor, edge_weight: Optional[Tensor],
                     trusted: bool) -> Tensor:
        """Checks ``forward``'s inputs; returns the edge weights ``[E]`` in ``x``'s dtype (all
        1 when ``None``)."""
        check_rank("x", x, 2, "[N, F]")
        if x.size(-1) != self.in_channels:
            raise ValueError(
                f"x must have shape [N, {self.in_channels}] (in_channels), got {tuple(x.shape)}")
        check_features("x", x, self, trusted=trusted)
        num_nodes = x.size(0)
        check_rank("edge_index", edge_index, 2, "[2, E]")
        if edge_index.size(0) != 2 or edge_index.dtype != torch.long:
            raise ValueError(
                f"edge_index must be a long tensor of shape [2, E], got shape "
                f"{tuple(edge_index.shape)} and dtype {edge_index.dtype}")
        if edge_index.numel() > 0:
            lo, hi = int(edge_index.min()), int(edge_index.max())
            if lo < 0 or hi >= num_nodes:
                raise ValueError(
                    f"edge_index must index nodes in [0, N) with N = {num_nodes} (from x of shape "
                    f"{tuple(x.shape)}), got values in [{lo}, {hi}]")
        if edge_weight is None:
            return x.new_ones(edge_index.size(1))
        check_rank("edge_weight", edge_weight, 1, "[E]")
        if edge_weight.size(0) != edge_index.size(1):
            raise ValueError(
                f"edge_weight must have shape [E] = [{edge_index.size(1)}] (from edge_index "
                f"of shape {tuple(edge_index.shape)}), got {tuple(edge_weight.shape)}")
        if not trusted:
            check_unit_interval("edge_weight", edge_weight)
        return edge_weight.to(x.dtype)

    def message(self, x_j: Tensor, alpha: Tensor) -> Tensor:
        return alpha.unsqueeze(-1) * x_j  # [E, H, C]
