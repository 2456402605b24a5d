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
