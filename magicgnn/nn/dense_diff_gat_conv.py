"""Dense (batched [B, N, N]) twin of :class:`DiffGATConv`."""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor

from ._validation import check_dense_graph, check_features, check_mask, check_rank
from .diff_gat_conv import GATParameters, weighted_softmax
from .masks import pair_mask
from .reference_attention import reference_attention, with_reference_grad


def weighted_softmax_dense(logits: Tensor, g: Tensor, adjacency_grad: str = "eq8") -> Tensor:
    r"""Row-wise weighted softmax :math:`g_{ij} e^{s_{ij}} / \sum_k g_{ik} e^{s_{ik}}` over ``j``.

    ``logits`` ``[B, N, N, H]``, ``g`` ``[B, N, N, 1]``. Shift and all-zero rows (zero rows out)
    as in :func:`~magicgnn.nn.diff_gat_conv.weighted_softmax`, the core both forms share.
    ``adjacency_grad="reference"``: the same value, the original code's gradient
    (``magicgnn.nn.reference_attention``).
    """
    group_sum = lambda t: t.sum(dim=2, keepdim=True)  # [B, N, 1, H]
    alpha = weighted_softmax(logits, g, group_max=lambda t: t.amax(dim=2, keepdim=True),
                             group_sum=group_sum)
    if adjacency_grad == "eq8":
        return alpha
    ref = reference_attention(logits, g, lambda t: torch.softmax(t, dim=2), group_sum)
    return with_reference_grad(alpha, ref)


class DenseDiffGATConv(GATParameters, torch.nn.Module):
    r"""Dense, batched version of :class:`~magicgnn.nn.DiffGATConv` (MAGIC eq. 8-9) for
    ``B`` graphs of ``N`` agents given as weighted adjacency matrices.

    .. math::
        e_{bij} = \mathrm{LeakyReLU}\left(\mathbf{a}_{dst}^{\top} \mathbf{W} \mathbf{x}_{bi}
        + \mathbf{a}_{src}^{\top} \mathbf{W} \mathbf{x}_{bj}\right), \qquad
        \alpha_{bij} = \frac{g_{bij} \exp(e_{bij})}{\sum_{k} g_{bik} \exp(e_{bik})},

    .. math::
        \mathbf{x}_{bi}' = m_{bi} \left( \sum_{j} \alpha_{bij} \mathbf{W} \mathbf{x}_{bj}
        + \mathbf{b} \right),

    (``attention="gatv2"``: :math:`e_{bij} = \mathbf{a}^{\top} \mathrm{LeakyReLU}(\mathbf{W}_{dst}
    \mathbf{x}_{bi} + \mathbf{W} \mathbf{x}_{bj})`, see :class:`~magicgnn.nn.DiffGATConv`),
    where ``adj[b, i, j]`` :math:`= g_{bij} \in [0, 1]` is the weight of the edge
    :math:`j \to i` (row = receiver, column = sender) and :math:`m_{bi}` the agent mask. Masked
    agents send and receive nothing: their rows and columns of :math:`g` are zeroed and their
    output rows are **zero** (not the bias), so they contribute nothing downstream. An alive agent
    with no incoming weight outputs the bias. Heads are computed in one batched operation.
    The parameters have the same names and shapes as :class:`DiffGATConv` (and PyG's
    ``GATConv``), so state dicts are interchangeable.

    Args:
        in_channels, out_channels, heads, concat: as in :class:`~magicgnn.nn.DiffGATConv`,
            with the same defaults.
        negative_slope, dropout, bias, attention, adjacency_grad: as in
            :class:`~magicgnn.nn.DiffGATConv`, with the same defaults.
        self_loops (str, optional): ``"keep"`` uses ``adj`` as given, ``"add"`` sets the
            diagonal to 1, ``"remove"`` sets it to 0 (for alive agents). (default: :obj:`"keep"`)

    Shapes:
        - **input:** ``x`` :math:`(B, N, F_{in})`, ``adj`` :math:`(B, N, N)` (or :math:`(N, N)`,
          shared by the batch) with values in [0, 1], ``mask`` :math:`(B, N)` bool or ``None``
        - **output:** :math:`(B, N, H \cdot F_{out})` if ``concat`` else :math:`(B, N, F_{out})`
    """

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1, concat: bool = True,
                 negative_slope: float = 0.2, dropout: float = 0.0, bias: bool = True,
                 self_loops: str = "keep", attention: str = "gat", adjacency_grad: str = "eq8"):
        super().__init__()
        self._init_gat(in_channels, out_channels, heads, concat, negative_slope, dropout, bias,
                       self_loops, attention, adjacency_grad)
        self.reset_parameters()

    def reset_parameters(self):
        """Xavier (Glorot) weights, zero bias."""
        self._reset_gat()

    def attention_weights(self, x: Tensor, adj: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        r"""The attention :math:`\alpha_{bij}` per head, ``[B, N(i), N(j), H]``, that
        :meth:`forward` would use (without dropout); ``adj`` as there."""
        B, N, _ = x.shape
        adj = check_dense_graph("adj", adj, B, N, check_range=False).to(x.dtype)
        g = self._weights(adj, check_mask(mask, B, N), N, x)
        h = self.lin(x).view(B, N, self.heads, self.out_channels)
        logits = self._gat_logits(x, h) if self.attention == "gat" else self._v2_scores(
            h.unsqueeze(1), self.lin_dst(x).view(B, N, 1, self.heads, self.out_channels))
        return weighted_softmax_dense(logits, g.unsqueeze(-1), self.adjacency_grad)

    def _weights(self, adj: Tensor, mask: Optional[Tensor], N: int, x: Tensor) -> Tensor:
        """``adj`` with the self-loop option and the mask applied: the :math:`g` of the softmax."""
        g = adj  # [B, N, N]
        if self.self_loops != "keep":
            eye = torch.eye(N, dtype=x.dtype, device=x.device)  # [N, N]
            g = g * (1 - eye)  # [B, N, N]
            if self.self_loops == "add":
                g = g + eye  # [B, N, N]
        if mask is not None:
            g = g * pair_mask(mask.to(x.dtype))  # zero rows (receivers) and columns (senders)
        return g

    def forward(self, x: Tensor, adj: Tensor, mask: Optional[Tensor] = None, *,
                _trusted: bool = False, _complete: bool = False) -> Tensor:
        # ``_trusted`` is private: only CommStack / Scheduler internals pass True, for inputs they
        # built themselves; it skips the value checks (``adj`` in [0, 1], finite ``x``).
        # ``_complete`` (private, the Scheduler's encoder): ``adj`` is all ones; without a mask
        # the weighted softmax is then a plain softmax over the senders (one fused op).
        check_rank("x", x, 3, "[B, N, F]")
        B, N, Fin = x.shape
        if Fin != self.in_channels:
            raise ValueError(
                f"x must have shape [B, N, {self.in_channels}] (in_channels), got {tuple(x.shape)}")
        check_features("x", x, self, trusted=_trusted)
        adj = check_dense_graph("adj", adj, B, N, check_range=not _trusted).to(x.dtype)
        mask = check_mask(mask, B, N)

        g = self._weights(adj, mask, N, x)
        H, C = self.heads, self.out_channels
        h = self.lin(x).view(B, N, H, C)  # [B, N, H, C]
        logits = self._gat_logits(x, h) if self.attention == "gat" else self._v2_scores(
            h.unsqueeze(1), self.lin_dst(x).view(B, N, 1, H, C))  # [B, N(i), N(j), H]
        if _complete and mask is None and self.self_loops != "remove":
            # g = 1 everywhere: g e^s / sum_k g e^s is softmax(s) (same value up to rounding)
            alpha = torch.softmax(logits, dim=2)  # [B, N, N, H]
        else:
            alpha = weighted_softmax_dense(logits, g.unsqueeze(-1),
                                           self.adjacency_grad)  # [B, N, N, H]
        alpha = F.dropout(alpha, p=self.dropout, training=self.training)

        if self.concat:
            # sum_j alpha_bijh h_bjhc as one bmm over B * H on contiguous copies (einsum's own
            # permutes and a broadcast product over [B, N, N, H, C] measured slower at pp5 sizes)
            a = alpha.permute(0, 3, 1, 2).reshape(B * H, N, N)  # [B * H, N(i), N(j)]
            v = h.permute(0, 2, 1, 3).reshape(B * H, N, C)  # [B * H, N(j), C]
            out = torch.bmm(a, v).view(B, H, N, C).transpose(1, 2)  # [B, N, H, C]
            out = out.reshape(B, N, H * C)  # [B, N, H * C]
        else:
            # the head mean commutes with the sum over j: fold (j, h) into one contraction, a
            # single bmm over B on contiguous views, then divide by H.
            out = torch.bmm(alpha.reshape(B, N, N * H), h.reshape(B, N * H, C))  # [B, N, C]
            out = out / H  # [B, N, C]
        if self.bias is not None:
            out = out + self.bias  # [B, N, out]
        if mask is not None:
            out = out * mask.unsqueeze(-1).to(out.dtype)  # masked agents: zero rows
        return out

    def _gat_logits(self, x: Tensor, h: Tensor) -> Tensor:
        """GAT scores ``[B, N(i), N(j), H]`` of ``x`` ``[B, N, F]`` (``h`` = its ``[B, N, H, C]``
        projection, only for its shape)."""
        B, N, H, C = h.shape
        # a^T (W x) = (W^T a)^T x: fold both attention vectors into the weight ([2H, F], rebuilt
        # each call so gradients reach lin.weight and att_*), one small matmul instead of two
        # elementwise passes over [B, N, H, C] (and their backward).
        att = torch.cat([self.att_src, self.att_dst], dim=0).transpose(0, 1)  # [H, 2, C]
        folded = torch.bmm(att, self.lin.weight.view(H, C, -1))  # [H, 2, F]: W_h^T a_src, W_h^T a_dst
        folded = folded.transpose(0, 1).reshape(2 * H, -1)  # [2H, F]: all src rows, then dst
        scores = F.linear(x, folded)  # [B, N, 2H]
        alpha_src, alpha_dst = scores[..., :H], scores[..., H:]  # [B, N, H] each
        logits = alpha_dst.unsqueeze(2) + alpha_src.unsqueeze(1)  # [B, N(i), N(j), H]
        return F.leaky_relu(logits, self.negative_slope)
