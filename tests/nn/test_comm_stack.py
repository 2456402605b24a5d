import pytest
import torch
from hypothesis import given, settings, strategies as st

from magicgnn.nn import (CommStack, CompleteScheduler, DenseDiffGATConv, DiffGATConv,
                         FixedScheduler, Scheduler)

from graph_inputs import inputs  # tests/nn/graph_inputs.py

torch.set_num_threads(1)


def test_paper_setting():
    stack = CommStack(128, 128)
    assert str(stack) == ("CommStack(128, 128, rounds=2, heads=(4, 1), "
                          "graphs=('learned', 'learned'), form='dense')")
    c0, c1 = stack.convs
    assert isinstance(c0, DenseDiffGATConv)
    assert (c0.in_channels, c0.out_channels, c0.heads, c0.concat) == (128, 32, 4, True)
    assert (c1.in_channels, c1.out_channels, c1.heads, c1.concat) == (128, 128, 1, False)
    s0, s1 = stack.schedulers["0"], stack.schedulers["1"]
    assert s1.encoder is s0.encoder and s0.encoder.out_channels == 32 and s0.encoder.heads == 8
    x = torch.randn(2, 5, 128)
    out, graphs = stack(x)
    assert out.shape == (2, 5, 128) and graphs.shape == (2, 2, 5, 5)


@pytest.mark.parametrize("form", ["dense", "sparse"])
def test_every_scheduler_parameter_gets_gradient(form):
    torch.manual_seed(0)
    stack = CommStack(16, 8, hidden_channels=4, scheduler_encoder_heads=2, form=form).train()
    x, mask = inputs()
    out, graphs = stack(x, mask)
    assert torch.all((graphs == 0) | (graphs == 1))
    out.square().sum().backward()
    names = [n for n, _ in stack.named_parameters()]
    assert any(n.startswith("schedulers.1.mlp") for n in names)
    for name, p in stack.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("attention", ["gat", "gatv2"])
def test_dense_equals_sparse(attention):
    x, mask = inputs(b=4, n=6)
    dense = CommStack(16, 8, hidden_channels=4, heads=(3, 2), attention=attention).train()
    sparse = CommStack(16, 8, hidden_channels=4, heads=(3, 2), form="sparse",
                       attention=attention).train()
    sparse.load_state_dict(dense.state_dict(), strict=True)
    assert isinstance(sparse.convs[0], DiffGATConv)
    torch.manual_seed(1)
    a, ga = dense(x, mask)
    torch.manual_seed(1)
    b, gb = sparse(x, mask)
    assert torch.equal(ga, gb)
    assert torch.allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("form", ["dense", "sparse"])
def test_gradcheck_through_stack(form):
    torch.manual_seed(0)
    soft = torch.rand(3, 3, dtype=torch.double) * 0.8 + 0.1
    stack = CommStack(3, 2, hidden_channels=2, heads=(2, 1), graphs=(soft, "shared"),
                      form=form).double()
    x = torch.randn(2, 3, 3, dtype=torch.double, requires_grad=True)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    assert torch.autograd.gradcheck(lambda x: stack(x, mask)[0], (x,))


def test_graph_kinds_shared_complete_fixed():
    ring = torch.roll(torch.eye(5), 1, dims=1)
    stack = CommStack(16, 8, rounds=3, heads=(2, 2, 1), graphs=("learned", "shared", ring))
    stack.train()
    x, mask = inputs()
    _, graphs = stack(x, mask)
    assert graphs.shape == (3, 3, 5, 5)
    assert torch.equal(graphs[0], graphs[1])
    assert torch.equal(graphs[2], ring * mask[:, :, None] * mask[:, None, :])
    assert isinstance(stack.schedulers["2"], FixedScheduler) and "1" not in stack.schedulers
    complete = CommStack(16, 8, graphs=("complete", "complete"))
    assert isinstance(complete.schedulers["0"], CompleteScheduler)
    assert not any(isinstance(m, Scheduler) for m in complete.modules())
    _, graphs = complete(x, mask)
    assert torch.equal(graphs[1], (mask[:, :, None] & mask[:, None, :]).float())
    # complete first, learned second: the learned one owns its encoder
    mixed = CommStack(16, 8, graphs=("complete", "learned"))
    assert mixed.schedulers["1"].encoder is not None
    assert mixed(x, mask)[0].shape == (3, 5, 8)


def test_default_heads_and_graphs_follow_rounds():
    stack = CommStack(16, 8, rounds=3, hidden_channels=4)
    assert stack.heads == (4, 4, 1) and stack.graph_kinds == ["learned"] * 3
    assert [c.concat for c in stack.convs] == [True, True, False]
    x, mask = inputs()
    out, graphs = stack(x, mask)
    assert out.shape == (3, 5, 8) and graphs.shape == (3, 3, 5, 5)


def test_one_round_and_no_encoder():
    stack = CommStack(16, 8, rounds=1, heads=(2,), graphs=("learned",), scheduler_encoder=False)
    assert stack.schedulers["0"].encoder is None and not stack.convs[0].concat
    x, mask = inputs()
    out, graphs = stack(x, mask)
    assert out.shape == (3, 5, 8) and graphs.shape == (1, 3, 5, 5)
    stack = CommStack(16, 8, heads=2, scheduler_encoder=False)  # int heads broadcast
    assert stack.heads == (2, 2)
    assert stack(x, mask)[0].shape == (3, 5, 8)


def test_scheduler_input_is_used():
    stack = CommStack(16, 8, scheduler_in_channels=6).train()
    x, mask = inputs(b=8, n=8)
    s1, s2 = torch.randn(8, 8, 6), torch.randn(8, 8, 6)
    torch.manual_seed(0)
    _, g1 = stack(x, mask, scheduler_input=s1)
    torch.manual_seed(0)
    _, g2 = stack(x, mask, scheduler_input=s2)
    assert not torch.equal(g1, g2)  # same noise, different scheduler input
    torch.manual_seed(0)
    assert torch.equal(stack(x + 1, mask, scheduler_input=s1)[1], g1)  # graphs ignore x
    with pytest.raises(ValueError, match="scheduler_input"):
        stack(x, mask)  # x has 16 channels, the scheduler expects 6


def test_masked_agents_isolated():
    stack = CommStack(16, 8).train()
    x, mask = inputs()
    torch.manual_seed(0)
    out, graphs = stack(x, mask)
    dead = ~mask
    assert torch.all(out[dead] == 0)
    assert torch.all(graphs[:, dead] == 0)  # rows: receive nothing
    assert torch.all(graphs.transpose(2, 3)[:, dead] == 0)  # columns: send nothing
    x2 = x.clone()
    x2[dead] = 50 * torch.randn(int(dead.sum()), 16)
    torch.manual_seed(0)
    out2, graphs2 = stack(x2, mask)
    assert torch.equal(graphs, graphs2) and torch.allclose(out, out2, atol=1e-6)


def test_deterministic_repeats_and_permutation_equivariance():
    stack = CommStack(16, 8, hidden_channels=4)
    x, mask = inputs(n=6)
    out, graphs = stack(x, mask, deterministic=True)
    out2, graphs2 = stack(x, mask, deterministic=True)
    assert torch.equal(out, out2) and torch.equal(graphs, graphs2)
    p = torch.randperm(6)
    out_p, graphs_p = stack(x[:, p], mask[:, p], deterministic=True)
    assert torch.equal(graphs_p, graphs[:, :, p][:, :, :, p])
    assert torch.allclose(out_p, out[:, p], atol=1e-5)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_k_hop_locality(k):
    n = 7
    path = torch.zeros(n, n)
    idx = torch.arange(n - 1)
    path[idx + 1, idx] = 1  # j -> j + 1 (row = receiver)
    path[idx, idx + 1] = 1
    path += torch.eye(n)
    stack = CommStack(4, 3, rounds=k, hidden_channels=3, heads=(1,) * k, graphs=(path,) * k)
    x = torch.randn(1, n, 4)
    x2 = x.clone()
    x2[0, 0] += 1.0  # perturb agent 0
    changed = (stack(x2)[0] - stack(x)[0]).abs().amax(-1)[0] > 1e-7
    assert changed[: k + 1].all()  # agents within k hops change ...
    assert not changed[k + 1:].any()  # ... and no others


@settings(max_examples=15, deadline=None)
@given(b=st.integers(1, 2), n=st.integers(1, 5), seed=st.integers(0, 10_000),
       form=st.sampled_from(["dense", "sparse"]))
def test_no_nan_any_size(b, n, seed, form):
    torch.manual_seed(seed)
    stack = CommStack(4, 3, hidden_channels=2, heads=(2, 1), scheduler_encoder_heads=2,
                      form=form).train()
    x = torch.randn(b, n, 4, requires_grad=True)
    mask = torch.rand(b, n) < 0.6
    out, graphs = stack(x, mask)
    assert torch.isfinite(out).all()
    out.square().sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("kwargs,match", [
    (dict(rounds=0), "rounds"),
    (dict(rounds=3, heads=(4, 1)), r"heads must have length rounds=3"),
    (dict(heads=(4, 1, 1)), r"heads must have length rounds=2"),
    (dict(graphs=("learned",)), r"graphs must have length rounds=2"),
    (dict(graphs="learned"), "graphs must be a sequence"),
    (dict(graphs=("shared", "learned")), r"graphs\[0\]"),
    (dict(graphs=("learned", "sometimes")), r"graphs\[1\]"),
    (dict(form="csr"), "form"),
    (dict(activation="gelu6"), "activation"),
    (dict(self_loops="yes"), "self_loops"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CommStack(16, 8, **kwargs)


def test_bad_input():
    stack = CommStack(16, 8)
    with pytest.raises(ValueError, match=r"x must have shape \[B, N, 16\]"):
        stack(torch.randn(2, 3, 5))
    with pytest.raises(ValueError, match=r"x must have shape \[B, N, C\]"):
        stack(torch.randn(3, 16))
    with pytest.raises(ValueError, match="mask"):
        stack(torch.randn(2, 3, 16), torch.ones(3, 2, dtype=torch.bool))
    fixed = CommStack(16, 8, graphs=(torch.ones(4, 4), "shared"))
    with pytest.raises(ValueError, match="N = 4"):
        fixed(torch.randn(2, 3, 16))


def test_a_bad_fixed_graph_is_named_by_the_stacks_argument():
    """The error names ``graphs[l]``, what the user passed, not the layer's ``adj``."""
    x = torch.randn(2, 4, 8)
    for g, match in ((torch.ones(3, 3), r"fixed graphs\[0\] of shape \(3, 3\)"),
                     (torch.ones(5, 4, 4), r"graphs\[0\] must have batch size B = 2"),
                     (torch.full((4, 4), 2.0), r"graphs\[0\] must have all values in \[0, 1\]")):
        with pytest.raises(ValueError, match=match):
            CommStack(8, 8, rounds=1, heads=[1], graphs=[g])(x)
