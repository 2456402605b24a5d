"""The sparse observation encoder computes the same function (and gradients) as the dense one."""
import pytest
import torch

from magicgnn.policies.encoders import RecurrentEncoder, sparse_linear


def _sparse_obs(*shape, density=0.02, seed=0):
    g = torch.Generator().manual_seed(seed)
    keep = torch.rand(*shape, generator=g) < density
    return keep.float() * torch.randn(*shape, generator=g)  # mostly zeros, arbitrary values


def test_sparse_linear_matches_dense_value_and_grad():
    torch.manual_seed(0)
    lin = torch.nn.Linear(300, 16)
    x = _sparse_obs(8, 5, 300)
    out = sparse_linear(lin, x)
    assert out is not None and out.shape == (8, 5, 16)
    ref = lin(x)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    g = torch.randn_like(ref)
    got = torch.autograd.grad(out, (lin.weight, lin.bias), g)
    want = torch.autograd.grad(ref, (lin.weight, lin.bias), g)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_sparse_linear_gradcheck_and_no_bias():
    lin = torch.nn.Linear(40, 3, bias=False).double()
    x = _sparse_obs(7, 40, density=0.05, seed=1).double()
    assert torch.autograd.gradcheck(
        lambda w: sparse_linear(type("L", (), {"weight": w, "bias": None})(), x),
        (lin.weight.detach().clone().requires_grad_(),))


def test_sparse_linear_falls_back():
    lin = torch.nn.Linear(30, 4)
    dense = torch.randn(6, 30)
    assert sparse_linear(lin, dense) is None  # too many nonzeros: caller uses lin(x)
    x = _sparse_obs(6, 30).requires_grad_()  # gradient w.r.t. x wanted: dense path
    out = sparse_linear(lin, x)
    out.sum().backward()
    torch.testing.assert_close(x.grad, lin.weight.sum(0).expand(6, 30))
    zeros = torch.zeros(0, 30)
    assert sparse_linear(lin, zeros).shape == (0, 4)


@pytest.mark.parametrize("first", ["sparse", "dense"])
def test_recurrent_encoder_encode_any_density(first):
    enc = RecurrentEncoder(50, 8)
    xs, xd = _sparse_obs(3, 4, 50), torch.randn(3, 4, 50)
    for x in ((xs, xd, xs) if first == "sparse" else (xd, xs)):
        torch.testing.assert_close(enc.encode(x), enc.obs_encoder(x), rtol=1e-5, atol=1e-6)
    assert sorted(enc.state_dict()) == sorted(
        ["obs_encoder.weight", "obs_encoder.bias", "lstm_cell.weight_ih", "lstm_cell.weight_hh",
         "lstm_cell.bias_ih", "lstm_cell.bias_hh"])


# ---------------------------------------------------------------- input_sequence (PPO's replay)
def _steps(policy, xs, use_sequence):
    """Run ``policy.core`` (a RecurrentEncoder) over ``xs`` [T, B, N, D] step by step as the
    policies do: MAGIC's ``encode_step`` and the baselines' ``encode``; returns the outputs
    and, with the sequence, how many steps it served."""
    from contextlib import nullcontext

    from magicgnn.policies.encoders import input_sequence

    enc = policy.core
    T, B, N, _ = xs.shape
    h = c = torch.zeros(B, N, enc.lstm_cell.hidden_size)
    outs, served = [], None
    with (input_sequence(policy, xs) if use_sequence else nullcontext()):
        for t in range(T):
            h, c = enc.encode_step(xs[t], h, c)
            outs += [h, enc.encode(xs[t])]
        if use_sequence:
            served = enc._sequence.next
    return outs, served


@pytest.mark.parametrize("density", [0.02, 0.5])
def test_input_sequence_gives_the_per_step_values_and_gradients(density):
    from magicgnn import policies

    torch.manual_seed(0)
    pol = policies.make("magic", 60, 5, hidden_size=8, heads=[2, 1], gat_hidden_size=4)
    xs = _sparse_obs(5, 3, 4, 60, density=density, seed=2)
    if density > 0.05:  # one sparse step among dense ones: the sequence must stand aside
        xs[1] = _sparse_obs(3, 4, 60, seed=3)
    params = list(pol.core.parameters())
    # one after the other: the folded input weight is cached, and a backward frees its graph
    got, served = _steps(pol, xs, True)
    gs = torch.autograd.grad(sum(o.square().sum() for o in got), params)
    want, _ = _steps(pol, xs, False)
    gw = torch.autograd.grad(sum(o.square().sum() for o in want), params)
    # sparse: every encode_step served (encode's calls, another kind, computed as usual)
    assert served == (5 if density < 0.05 else 0)
    for a, b in zip(got, want):
        assert torch.equal(a, b)  # each row's product is the per-step one exactly
    for a, b in zip(gs, gw):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)  # same sums, another order


def test_input_sequence_serves_the_encode_kind_and_only_views_in_order():
    from magicgnn import policies
    from magicgnn.policies.encoders import input_sequence

    torch.manual_seed(0)
    pol = policies.make("commnet", 60, 5, hidden_size=8)
    xs = _sparse_obs(4, 2, 3, 60, seed=4)
    enc = pol.core
    with input_sequence(pol, xs):
        out0 = enc.encode(xs[0])
        copy = enc.encode(xs[1].clone())  # not the view of step 1: computed as usual
        assert enc._sequence.next == 1
        rest = [enc.encode(xs[t]) for t in (1, 2, 3)]
        assert enc._sequence.next == 4
        extra = enc.encode(xs[0])  # past the end: as usual
    assert enc._sequence is None  # closed
    for got, x in zip([out0, copy, *rest, extra], [xs[0], xs[1], xs[1], xs[2], xs[3], xs[0]]):
        assert torch.equal(got, enc.encode(x))
