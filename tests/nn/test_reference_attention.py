"""adjacency_grad="reference": eq. 8's forward value, the original code's gradient in the graph."""
import pytest
import torch

from magicgnn.nn import CommStack, DenseDiffGATConv, DiffGATConv
from magicgnn.nn.comm_stack import alive_edges

torch.set_num_threads(1)


def original_layer(conv, x, adj):
    """An independent re-implementation of the original ``GraphAttention.forward`` (normalize
    on, self-loops kept) for one graph, head by head, with ``conv``'s parameters: softmax of
    ``e * adj`` over the senders, times ``adj``, + 1e-15, renormalised, times ``adj``."""
    N = x.size(0)
    H, C = conv.heads, conv.out_channels
    h = conv.lin(x).view(N, H, C)
    outs = []
    for k in range(H):
        ci = h[:, k] @ conv.att_dst[0, k]  # receiver term [N]
        cj = h[:, k] @ conv.att_src[0, k]  # sender term [N]
        e = torch.nn.functional.leaky_relu(ci[:, None] + cj[None, :], conv.negative_slope)
        att = torch.softmax(e * adj, dim=1) * adj
        att = att + 1e-15
        att = att / att.sum(dim=1, keepdim=True) * adj
        outs.append(att @ h[:, k])
    out = torch.stack(outs, 1)
    out = out.reshape(N, H * C) if conv.concat else out.mean(1)
    return out + conv.bias


def random_graph(B, N, seed):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, N, N, generator=g) < 0.6).double()


@pytest.mark.parametrize("concat,heads", [(True, 3), (False, 2)])
def test_dense_reference_matches_the_original_formula_in_value_and_gradient(concat, heads):
    torch.manual_seed(0)
    B, N, F = 3, 5, 6
    conv = DenseDiffGATConv(F, 4, heads=heads, concat=concat, adjacency_grad="reference").double()
    eq8 = DenseDiffGATConv(F, 4, heads=heads, concat=concat).double()
    eq8.load_state_dict(conv.state_dict())
    x = torch.randn(B, N, F, dtype=torch.float64)
    adj = random_graph(B, N, 1).requires_grad_()
    w = torch.randn(B, N, conv.heads * 4 if concat else 4, dtype=torch.float64)

    out = conv(x, adj)
    out_eq8 = eq8(x, adj)
    assert torch.equal(out, out_eq8)  # the forward pass is eq. 8's, bit for bit
    grad_ref, = torch.autograd.grad((out * w).sum(), adj)
    grad_eq8, = torch.autograd.grad((out_eq8 * w).sum(), adj)

    adj_o = adj.detach().clone().requires_grad_()
    out_o = torch.stack([original_layer(conv, x[b], adj_o[b]) for b in range(B)])
    torch.testing.assert_close(out_o, out, rtol=1e-10, atol=1e-10)
    grad_o, = torch.autograd.grad((out_o * w).sum(), adj_o)
    torch.testing.assert_close(grad_ref, grad_o, rtol=1e-8, atol=1e-10)
    # and the two gradients really differ (the original's extra e_ij term)
    assert (grad_ref - grad_eq8).abs().max() > 1e-3


def test_reference_gradient_in_the_parameters_is_eq8s_on_a_01_graph():
    # in the logits the two formulas agree for a 0/1 graph: only the adjacency's gradient changes
    torch.manual_seed(1)
    conv = DenseDiffGATConv(6, 4, heads=2, adjacency_grad="reference").double()
    eq8 = DenseDiffGATConv(6, 4, heads=2).double()
    eq8.load_state_dict(conv.state_dict())
    x = torch.randn(2, 4, 6, dtype=torch.float64)
    adj = random_graph(2, 4, 3)
    for a, b in zip(torch.autograd.grad(conv(x, adj).square().sum(), list(conv.parameters())),
                    torch.autograd.grad(eq8(x, adj).square().sum(), list(eq8.parameters()))):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


def test_sparse_reference_equals_dense_reference():
    torch.manual_seed(2)
    B, N, F = 2, 4, 5
    dense = DenseDiffGATConv(F, 3, heads=2, adjacency_grad="reference").double()
    sparse = DiffGATConv(F, 3, heads=2, adjacency_grad="reference").double()
    sparse.load_state_dict(dense.state_dict())
    x = torch.randn(B, N, F, dtype=torch.float64)
    adj = random_graph(B, N, 4).requires_grad_()
    pairs, edge_index = alive_edges(None, B, N)
    out_s = sparse(x.reshape(B * N, F), edge_index, adj[pairs]).view(B, N, -1)
    out_d = dense(x, adj)
    torch.testing.assert_close(out_s, out_d, rtol=1e-10, atol=1e-10)
    g_s, = torch.autograd.grad(out_s.sin().sum(), adj)
    g_d, = torch.autograd.grad(out_d.sin().sum(), adj)
    torch.testing.assert_close(g_s, g_d, rtol=1e-8, atol=1e-10)


def test_comm_stack_passes_the_option_to_its_processors_and_keeps_the_forward():
    torch.manual_seed(3)
    ref = CommStack(8, 8, adjacency_grad="reference")
    eq8 = CommStack(8, 8)
    eq8.load_state_dict(ref.state_dict())
    assert all(c.adjacency_grad == "reference" for c in ref.convs)
    assert "adjacency_grad='reference'" in repr(ref)
    x = torch.randn(2, 3, 8)
    torch.manual_seed(4)
    out_r, g_r = ref(x)
    torch.manual_seed(4)
    out_e, g_e = eq8(x)
    assert torch.equal(g_r, g_e) and torch.allclose(out_r, out_e, atol=1e-6)


def test_bad_adjacency_grad_is_named():
    with pytest.raises(ValueError, match="adjacency_grad must be one of"):
        DenseDiffGATConv(4, 4, adjacency_grad="orig")
    with pytest.raises(ValueError, match="adjacency_grad must be one of"):
        CommStack(4, 4, adjacency_grad=None)
