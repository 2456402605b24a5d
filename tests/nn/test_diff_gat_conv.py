import pytest
import torch
from hypothesis import given, settings, strategies as st
from torch_geometric.nn import GATConv, GATv2Conv

from magicgnn.nn import DiffGATConv

torch.set_num_threads(1)


def random_graph(n, e, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, n, (2, e), generator=g)


def test_repr_and_state_dict_keys():
    conv = DiffGATConv(8, 32, heads=2)
    assert str(conv) == "DiffGATConv(8, 32, heads=2)"
    ours = {k: v.shape for k, v in conv.state_dict().items()}
    theirs = {k: v.shape for k, v in GATConv(8, 32, heads=2).state_dict().items()}
    assert ours == theirs


def test_reset_parameters_zero_bias():
    conv = DiffGATConv(8, 4, heads=3)
    assert torch.all(conv.bias == 0)
    assert conv.lin.weight.abs().sum() > 0 and conv.att_src.abs().sum() > 0


@pytest.mark.parametrize("heads,concat", [(1, True), (3, True), (3, False)])
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("add_self_loops", [True, False])
def test_unit_weights_equal_pyg_gatconv(heads, concat, bias, add_self_loops):
    torch.manual_seed(0)
    pyg = GATConv(6, 5, heads=heads, concat=concat, bias=bias, add_self_loops=add_self_loops)
    torch.nn.init.normal_(pyg.bias) if bias else None  # non-zero bias to compare it too
    ours = DiffGATConv(6, 5, heads=heads, concat=concat, bias=bias,
                       self_loops="add" if add_self_loops else "keep")
    ours.load_state_dict(pyg.state_dict(), strict=True)
    x = torch.randn(9, 6)
    ei = random_graph(9, 30)
    ei = ei[:, ei[0] != ei[1]]  # GATConv(add_self_loops=False) keeps the graph as given
    if not add_self_loops:  # make sure every node has an in-edge so both are well defined
        ei = torch.cat([ei, torch.stack([(torch.arange(9) + 1) % 9, torch.arange(9)])], 1)
    expected = pyg(x, ei)
    assert torch.allclose(ours(x, ei), expected, atol=1e-5)
    assert torch.allclose(ours(x, ei, torch.ones(ei.size(1))), expected, atol=1e-5)


def test_edge_weight_scales_attention():
    # two senders to node 0; g = (1, 0.5): alpha_01 / alpha_02 = 1 * e^{e01} / (0.5 e^{e02})
    conv = DiffGATConv(3, 2, bias=False)
    x = torch.randn(3, 3)
    ei = torch.tensor([[1, 2], [0, 0]])
    w = torch.tensor([1.0, 0.5])
    out = conv(x, ei, w)
    h = conv.lin(x)
    e = torch.nn.functional.leaky_relu(
        (h[[1, 2]] * conv.att_src[0]).sum(-1) + (h[0] * conv.att_dst[0]).sum(-1), 0.2)
    a = w * e.exp() / (w * e.exp()).sum()
    assert torch.allclose(out[0], a[0] * h[1] + a[1] * h[2], atol=1e-6)
    assert torch.all(out[1:] == 0)  # no incoming edges: output = bias = 0


def test_zero_weight_edge_gradient_is_exact():
    # gradcheck needs both sides of g; at g = 0 only g >= 0 is valid, so difference one-sidedly
    conv = DiffGATConv(4, 3).double()
    x = torch.randn(3, 4, dtype=torch.double)
    ei = torch.tensor([[1, 2], [0, 0]])
    w = torch.tensor([0.6, 0.0], dtype=torch.double, requires_grad=True)
    (grad,) = torch.autograd.grad(conv(x, ei, w)[0].sum(), w)
    eps = 1e-7
    fd = (conv(x, ei, torch.tensor([0.6, eps], dtype=torch.double))[0].sum()
          - conv(x, ei, w.detach())[0].sum()) / eps
    assert grad[1] != 0 and torch.allclose(grad[1], fd, rtol=1e-5)


def test_isolated_node_outputs_bias_without_nan():
    conv = DiffGATConv(4, 3, heads=2)
    torch.nn.init.normal_(conv.bias)
    x = torch.randn(4, 4, requires_grad=True)
    ei = torch.tensor([[0, 1, 2], [1, 2, 1]])
    w = torch.tensor([0.0, 0.0, 0.7], requires_grad=True)
    out = conv(x, ei, w)
    assert torch.allclose(out[0], conv.bias) and torch.allclose(out[3], conv.bias)
    out.sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(w.grad).all()


def test_large_logits_stable():
    conv = DiffGATConv(2, 2)
    x = torch.randn(5, 2) * 1e4  # logits of order 1e4: a naive softmax overflows
    ei = random_graph(5, 15)
    w = torch.rand(15)
    out = conv(x, ei, w)
    assert torch.isfinite(out).all()


def test_self_loop_modes():
    torch.manual_seed(0)
    convs = {m: DiffGATConv(3, 2, bias=False, self_loops=m) for m in ("keep", "add", "remove")}
    for c in convs.values():
        c.load_state_dict(convs["keep"].state_dict())
    x = torch.randn(2, 3)
    ei = torch.tensor([[0, 1], [0, 0]])  # self-loop 0 -> 0 with weight 0.5, edge 1 -> 0
    w = torch.tensor([0.5, 1.0])
    h = convs["keep"].lin(x)
    keep, add, remove = (convs[m](x, ei, w) for m in ("keep", "add", "remove"))
    assert torch.allclose(remove[0], h[1], atol=1e-6)  # self-loop dropped
    assert torch.all(keep[1] == 0) and torch.all(remove[1] == 0)  # node 1: no in-edge
    assert torch.allclose(add[1], h[1], atol=1e-6)  # forced self-loop on node 1
    assert not torch.allclose(keep[0], add[0], atol=1e-4)  # 0.5 vs forced 1 on the self-loop
    assert not torch.allclose(keep[0], remove[0], atol=1e-4)


def test_gradcheck_x_and_weight():
    torch.manual_seed(0)
    conv = DiffGATConv(3, 2, heads=2).double()
    x = torch.randn(5, 3, dtype=torch.double, requires_grad=True)
    ei = random_graph(5, 12)
    w = torch.rand(12, dtype=torch.double) * 0.8 + 0.1
    w.requires_grad_()
    assert torch.autograd.gradcheck(lambda x, w: conv(x, ei, w), (x, w))


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 6), e=st.integers(0, 20), seed=st.integers(0, 10_000),
       zero_frac=st.floats(0, 1))
def test_no_nan_any_graph(n, e, seed, zero_frac):
    g = torch.Generator().manual_seed(seed)
    conv = DiffGATConv(3, 2, heads=2)
    x = torch.randn(n, 3, generator=g, requires_grad=True)
    ei = torch.randint(0, n, (2, e), generator=g)
    w = torch.rand(e, generator=g)
    w = torch.where(torch.rand(e, generator=g) < zero_frac, torch.zeros_like(w), w)
    w.requires_grad_()
    out = conv(x, ei, w)
    assert out.shape == (n, 4) and torch.isfinite(out).all()
    out.square().sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(w.grad).all()


@pytest.mark.parametrize("args,match", [
    ((torch.randn(3, 4, 1), torch.zeros(2, 0, dtype=torch.long), None), r"x must have shape \[N, F\]"),
    ((torch.randn(3, 5), torch.zeros(2, 0, dtype=torch.long), None), r"x must have shape \[N, 4\]"),
    ((torch.randn(3, 4), torch.zeros(3, 2, dtype=torch.long), None), "edge_index"),
    ((torch.randn(3, 4), torch.zeros(2, 2), None), "edge_index"),
    ((torch.randn(3, 4), torch.tensor([[0, 3], [1, 1]]), None), r"edge_index .*\[0, 3\]"),
    ((torch.randn(3, 4), torch.tensor([[0, -1], [1, 1]]), None), "edge_index"),
    ((torch.randn(3, 4), torch.tensor([[0], [1]]), torch.ones(2)), r"edge_weight .*\[1\]"),
    ((torch.randn(3, 4), torch.tensor([[0], [1]]), torch.tensor([1.5])), r"edge_weight .*\[0, 1\]"),
    ((torch.randn(3, 4), torch.tensor([[0], [1]]), torch.tensor([-0.1])), "edge_weight"),
    ((torch.randn(3, 4), torch.tensor([[0], [1]]), torch.tensor([float("nan")])), "edge_weight"),
])
def test_bad_input_raises(args, match):
    with pytest.raises(ValueError, match=match):
        DiffGATConv(4, 2)(*args)


def test_bad_option_raises():
    with pytest.raises(ValueError, match="self_loops"):
        DiffGATConv(4, 2, self_loops=1)
    with pytest.raises(ValueError, match="attention must be one of"):
        DiffGATConv(4, 2, attention="gat3")


# ------------------------------------------------------------------------------------- GATv2
def test_gatv2_repr_and_parameters():
    conv = DiffGATConv(8, 32, heads=2, attention="gatv2")
    assert str(conv) == "DiffGATConv(8, 32, heads=2, attention='gatv2')"
    assert {k: tuple(v.shape) for k, v in conv.state_dict().items()} == {
        "lin.weight": (64, 8), "lin_dst.weight": (64, 8), "att": (1, 2, 32), "bias": (64,)}


@pytest.mark.parametrize("heads,concat", [(1, True), (3, True), (3, False)])
@pytest.mark.parametrize("add_self_loops", [True, False])
def test_gatv2_unit_weights_equal_pyg_gatv2conv(heads, concat, add_self_loops):
    torch.manual_seed(0)
    # PyG's lin_l / lin_r carry a bias when bias=True; ours do not, so compare without biases
    pyg = GATv2Conv(6, 5, heads=heads, concat=concat, bias=False, add_self_loops=add_self_loops)
    ours = DiffGATConv(6, 5, heads=heads, concat=concat, bias=False, attention="gatv2",
                       self_loops="add" if add_self_loops else "keep")
    ours.load_state_dict({"lin.weight": pyg.lin_l.weight, "lin_dst.weight": pyg.lin_r.weight,
                          "att": pyg.att}, strict=True)
    x = torch.randn(9, 6)
    ei = random_graph(9, 30)
    ei = ei[:, ei[0] != ei[1]]
    if not add_self_loops:
        ei = torch.cat([ei, torch.stack([(torch.arange(9) + 1) % 9, torch.arange(9)])], 1)
    expected = pyg(x, ei)
    assert torch.allclose(ours(x, ei), expected, atol=1e-5)
    assert torch.allclose(ours(x, ei, torch.ones(ei.size(1))), expected, atol=1e-5)


def test_gatv2_gradients_reach_edge_weights_and_all_parameters():
    conv = DiffGATConv(4, 3, heads=2, attention="gatv2").double()
    x = torch.randn(5, 4, dtype=torch.double)
    ei = random_graph(5, 12, seed=3)
    w = torch.rand(12, dtype=torch.double).clamp(0.05, 0.95).requires_grad_()
    assert torch.autograd.gradcheck(lambda ww: conv(x, ei, ww), (w,))
    conv(x, ei, w).square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in conv.parameters()
               if p is not conv.bias)


def _rankings(conv, x):
    """Each receiver's order of the senders on the complete graph with self-loops."""
    n = x.size(0)
    ei = torch.stack(torch.meshgrid(torch.arange(n), torch.arange(n), indexing="xy")).reshape(2, -1)
    h = conv.lin(x).view(n, conv.heads, -1)
    if conv.attention == "gat":
        s = torch.nn.functional.leaky_relu((h * conv.att_src).sum(-1)[ei[0]]
                                           + (h * conv.att_dst).sum(-1)[ei[1]], 0.2)
    else:
        s = conv._v2_scores(h[ei[0]], conv.lin_dst(x).view(n, conv.heads, -1)[ei[1]])
    return s[:, 0].view(n, n).argsort(dim=1)  # row i: receiver i's senders, lowest score first


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_gat_ranks_senders_alike_for_every_receiver(seed):
    # GAT: e_ij = LeakyReLU(d_i + s_j) is increasing in s_j for every i -> one order for all
    torch.manual_seed(seed)
    ranks = _rankings(DiffGATConv(4, 8), torch.randn(6, 4))
    assert torch.equal(ranks, ranks[:1].expand_as(ranks))


def test_gatv2_ranks_senders_per_receiver():
    torch.manual_seed(0)
    differ = sum(not torch.equal(r, r[:1].expand_as(r)) for r in (
        _rankings(DiffGATConv(4, 8, attention="gatv2"), torch.randn(6, 4)) for _ in range(20)))
    assert differ >= 15  # random GATv2 layers almost always rank per receiver
