import pytest
import torch
from hypothesis import given, settings, strategies as st

from magicgnn.nn import DenseDiffGATConv, Scheduler
from magicgnn.nn.gumbel import sample_gumbel

from graph_inputs import inputs  # tests/nn/graph_inputs.py

torch.set_num_threads(1)


def test_architecture_matches_paper():
    s = Scheduler(128)
    assert isinstance(s.encoder, DenseDiffGATConv) and s.encoder.heads == 8
    assert [(l.in_features, l.out_features) for l in s.mlp] == [(64, 16), (16, 16), (16, 2)]
    s = Scheduler(128, use_encoder=False)
    assert s.encoder is None
    assert [(l.in_features, l.out_features) for l in s.mlp] == [(256, 64), (64, 16), (16, 2)]
    assert [(l.in_features, l.out_features) for l in Scheduler(8, hidden_channels=4).mlp] == [
        (64, 4), (4, 2)]


def test_repr():
    assert str(Scheduler(128)) == "Scheduler(128, encoder=32, directed=True)"
    assert str(Scheduler(16, use_encoder=False, directed=False)) == (
        "Scheduler(16, encoder=None, directed=False)")


def test_pair_logits_equal_mlp_on_concatenation():
    s = Scheduler(6, use_encoder=False, hidden_channels=(5, 4))
    z = torch.randn(2, 3, 6)
    pairs = torch.cat([z.unsqueeze(2).expand(-1, -1, 3, -1), z.unsqueeze(1).expand(-1, 3, -1, -1)],
                      dim=-1)  # [B, i, j, 2C] = [z_i || z_j]
    h = pairs
    for k, lin in enumerate(s.mlp):
        h = lin(h if k == 0 else torch.relu(h))
    assert torch.allclose(s.pair_logits(z), h, atol=1e-6)


@pytest.mark.parametrize("directed", [True, False])
def test_hard_samples_exactly_binary_and_masked(directed):
    s = Scheduler(16, directed=directed).train()
    x, mask = inputs()
    adj = s(x, mask)
    assert adj.shape == (3, 5, 5)
    assert torch.all((adj == 0) | (adj == 1))
    assert 0 < adj.sum() < adj.numel()  # neither empty nor complete for this seed
    dead = ~mask
    assert torch.all(adj[dead] == 0) and torch.all(adj.transpose(1, 2)[dead] == 0)


def test_undirected_exactly_symmetric():
    s = Scheduler(16, directed=False).train()
    x, mask = inputs(b=8, n=7)
    for _ in range(3):
        adj = s(x, mask)
        assert torch.equal(adj, adj.transpose(1, 2))
    assert torch.equal(s(x, mask, deterministic=True), s(x, mask, deterministic=True).mT)


def test_directed_is_not_symmetric():
    s = Scheduler(16, directed=True).train()
    x, _ = inputs(b=8, n=7)
    adj = s(x)
    assert not torch.equal(adj, adj.transpose(1, 2))


def test_deterministic_mode_repeats_and_eval_default():
    s = Scheduler(16)
    x, mask = inputs(b=8, n=6)
    s.train()
    torch.manual_seed(0)
    a, b = s(x, mask), s(x, mask)
    assert not torch.equal(a, b)  # training samples are noisy
    assert torch.equal(s(x, mask, deterministic=True), s(x, mask, deterministic=True))
    s.eval()
    assert torch.equal(s(x, mask), s(x, mask, deterministic=True))
    # deterministic = argmax of the logits
    logits = s.pair_logits(s.encode(x, mask))
    expected = (logits[..., 1] > logits[..., 0]).float() * mask[:, :, None] * mask[:, None, :]
    assert torch.equal(s(x, mask), expected)


def test_same_seed_same_graph():
    s = Scheduler(16).train()
    x, mask = inputs()
    torch.manual_seed(3)
    a = s(x, mask)
    torch.manual_seed(3)
    assert torch.equal(a, s(x, mask))


@pytest.mark.parametrize("directed", [True, False])
def test_straight_through_gradient_equals_soft(directed):
    torch.manual_seed(0)
    hard = Scheduler(16, directed=directed, tau=0.7).train()
    soft = Scheduler(16, directed=directed, tau=0.7, hard=False).train()
    soft.load_state_dict(hard.state_dict())
    x, mask = inputs()
    noise = sample_gumbel((3, 5, 5, 2), x)
    upstream = torch.randn(3, 5, 5)
    a_hard = hard(x, mask, noise=noise)
    a_soft = soft(x, mask, noise=noise)
    assert torch.all((a_hard == 0) | (a_hard == 1))
    assert not torch.all((a_soft == 0) | (a_soft == 1))
    assert torch.equal(a_hard, (a_soft > 0.5).float())  # same noise, same decisions
    (a_hard * upstream).sum().backward()
    (a_soft * upstream).sum().backward()
    for (name, p), q in zip(hard.named_parameters(), soft.parameters()):
        assert p.grad.abs().sum() > 0, name
        assert torch.allclose(p.grad, q.grad, atol=1e-6), name


def test_gradient_reaches_every_parameter_through_a_gat_layer():
    torch.manual_seed(0)
    s = Scheduler(16).train()
    conv = DenseDiffGATConv(16, 4, heads=2)
    x, mask = inputs()
    out = conv(x, s(x, mask), mask)
    out.square().sum().backward()
    for name, p in s.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("mode", ["add", "remove"])
def test_self_loop_options(mode):
    s = Scheduler(16, self_loops=mode).train()
    x, mask = inputs()
    diag = s(x, mask).diagonal(dim1=1, dim2=2)
    assert torch.equal(diag, mask.float() if mode == "add" else torch.zeros_like(diag))


def test_shared_encoder():
    first = Scheduler(16)
    second = Scheduler(16, encoder=first.encoder)
    assert second.encoder is first.encoder
    before = first.encoder.lin.weight.clone()
    second.reset_parameters()  # resets only its own head, not the shared encoder
    assert torch.equal(first.encoder.lin.weight, before)
    head_params = {id(p) for p in second.mlp.parameters()}
    assert not head_params & {id(p) for p in first.mlp.parameters()}
    x, mask = inputs()
    z = first.encode(x, mask)
    assert z.shape == (3, 5, 32)
    assert torch.equal(second.forward_from_encoding(z, mask, deterministic=True),
                       second(x, mask, deterministic=True))


def test_permutation_equivariance():
    s = Scheduler(16).eval()
    x, mask = inputs(n=6)
    p = torch.randperm(6)
    adj = s(x, mask)
    assert torch.equal(s(x[:, p], mask[:, p]), adj[:, p][:, :, p])


def test_density():
    adj = torch.tensor([[[1.0, 0.0, 1.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]]])
    assert Scheduler.density(adj).item() == pytest.approx(7 / 9)
    mask = torch.tensor([[True, True, False]])
    assert Scheduler.density(adj, mask).item() == pytest.approx(3 / 4)
    assert Scheduler.density(adj, torch.zeros(1, 3, dtype=torch.bool)).item() == 0


@settings(max_examples=20, deadline=None)
@given(b=st.integers(1, 3), n=st.integers(1, 6), seed=st.integers(0, 10_000),
       directed=st.booleans())
def test_no_nan_and_binary_any_size(b, n, seed, directed):
    torch.manual_seed(seed)
    s = Scheduler(8, directed=directed, encoder_heads=2).train()
    x = torch.randn(b, n, 8, requires_grad=True)
    mask = torch.rand(b, n) < 0.7
    adj = s(x, mask)
    assert torch.all((adj == 0) | (adj == 1))
    adj.sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("kwargs,match", [
    (dict(self_loops=2), "self_loops"), (dict(tau=0.0), "tau"), (dict(hidden_channels=()), "hidden"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scheduler(8, **kwargs)


def test_bad_input():
    s = Scheduler(8)
    with pytest.raises(ValueError, match=r"x must have shape \[B, N, C\]"):
        s(torch.randn(3, 8))
    with pytest.raises(ValueError, match=r"x must have shape \[B, N, 8\]"):
        s(torch.randn(2, 3, 7))
    with pytest.raises(ValueError, match=r"mask must have shape \[B, N\] = \(2, 3\)"):
        s(torch.randn(2, 3, 8), torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="noise"):
        s.train()(torch.randn(2, 3, 8), noise=torch.zeros(2, 3, 3))


def test_reinforce_scheduler_returns_the_same_graph_without_its_gradient():
    """``edge_gradient="reinforce"``: the sample is the straight-through one (same weights, same
    noise), but ``adj`` has no autograd path; the probabilities keep theirs (for log p(g))."""
    torch.manual_seed(0)
    straight = Scheduler(6)
    rf = Scheduler(6, edge_gradient="reinforce")
    rf.load_state_dict(straight.state_dict())
    x = torch.randn(2, 4, 6)
    noise = -torch.log(-torch.log(torch.rand(2, 4, 4, 2)))
    a, _ = straight.forward_from_encoding(straight.encode(x), noise=noise, return_probs=True)
    b, p = rf.forward_from_encoding(rf.encode(x), noise=noise, return_probs=True)
    assert torch.equal(a.detach(), b) and a.requires_grad and not b.requires_grad
    assert p.requires_grad
    with pytest.raises(ValueError, match="edge_gradient"):
        Scheduler(6, edge_gradient="score")
