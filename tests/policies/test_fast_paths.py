"""The speed paths of the policies compute the same function (and gradients) as the plain ones:
the folded sparse encoder + LSTM step (``RecurrentEncoder.encode_step``), its weight cache, the
two-pass nonzero scan, and MAGIC's mask-free stack when every agent is alive."""
import copy
import pickle

import pytest
import torch

from magicgnn import policies
from magicgnn.policies.encoders import RecurrentEncoder
from magicgnn.policies.sparse_input import _nonzeros


def _sparse_obs(*shape, density=0.02, seed=0):
    g = torch.Generator().manual_seed(seed)
    keep = torch.rand(*shape, generator=g) < density
    return keep.float() * torch.randn(*shape, generator=g)


def _grads(loss, params):
    return torch.autograd.grad(loss, params, allow_unused=True)


def _rollout(enc, obs_seq, h, c, fused):
    """Sum of a fixed random functional of every step's (h, c) over a short rollout."""
    g = torch.Generator().manual_seed(1)
    loss = 0.0
    for obs in obs_seq:
        h, c = enc.encode_step(obs, h, c) if fused else enc.step(enc.encode(obs), h, c)
        loss = loss + (h * torch.randn(h.shape, generator=g)).sum() + (c * c).sum()
    return loss


def test_nonzeros_is_nonzero():
    x = _sparse_obs(5, 7, 31)  # odd sizes
    x.view(-1)[[0, 3, 100]] = torch.tensor([-0.0, float("nan"), float("inf")])
    for t in (x.reshape(-1), x.reshape(-1)[1:], x.double().reshape(-1), torch.zeros(0),
              x.reshape(-1)[::2]):
        assert torch.equal(_nonzeros(t), t.nonzero().squeeze(1))


def test_encode_step_matches_encode_then_step_values_and_grads():
    torch.manual_seed(0)
    enc = RecurrentEncoder(200, 8)
    B, N = 4, 3
    obs_seq = [_sparse_obs(B, N, 200, seed=s) for s in range(4)]
    h0 = torch.randn(B, N, 8, requires_grad=True)
    c0 = torch.randn(B, N, 8, requires_grad=True)
    wrt = list(enc.parameters()) + [h0, c0]
    ref = _rollout(enc, obs_seq, h0, c0, fused=False)
    out = _rollout(enc, obs_seq, h0, c0, fused=True)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    for a, b in zip(_grads(out, wrt), _grads(ref, wrt)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    # a dense batch takes the plain path, and nothing is remembered: the same sparse batch
    # gives the same bits before and after it (PPO's replay and a resumed run rely on that)
    with torch.no_grad():
        first = enc.encode_step(obs_seq[0], h0, c0)
        dense = torch.randn(B, N, 200)
        h, c = enc.encode_step(dense, h0, c0)
        h_ref, c_ref = enc.step(enc.encode(dense), h0, c0)
        assert torch.equal(h, h_ref) and torch.equal(c, c_ref)
        again = enc.encode_step(obs_seq[0], h0, c0)
    assert all(torch.equal(a, b) for a, b in zip(first, again))


def test_fold_is_reused_within_a_rollout_and_redone_when_needed():
    torch.manual_seed(0)
    enc = RecurrentEncoder(100, 6)
    obs = _sparse_obs(3, 2, 100)
    h, c = enc.initial_state(3, 2)
    enc.encode_step(obs, h, c)
    first = enc._fold.value[0]
    enc.encode_step(obs, h, c)
    assert enc._fold.value[0] is first  # one node of the graph for the whole rollout
    opt = torch.optim.SGD(enc.parameters(), lr=0.1)

    def check():
        fresh = copy.deepcopy(enc)  # starts with an empty cache
        assert fresh._fold.key is None
        hh, cc = enc.encode_step(obs, h, c)
        h_ref, c_ref = fresh.step(fresh.encode(obs), h, c)
        torch.testing.assert_close(hh, h_ref, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(cc, c_ref, rtol=1e-5, atol=1e-6)
        return hh, cc

    for _ in range(2):  # backward through the fold, then an optimizer step: fold anew
        hh, cc = check()
        opt.zero_grad()
        (hh.sum() + cc.sum()).backward()
        opt.step()
    hh, _ = check()
    hh.sum().backward()  # a second backward after the first one's graph was freed: no error
    with torch.no_grad():  # writes that the version counter does not see
        enc.obs_encoder.weight.data.mul_(0.5)
        enc.lstm_cell.weight_ih.data.add_(0.1)
    check()
    with torch.no_grad():
        check()  # no-grad calls keep their own fold
    assert pickle.loads(pickle.dumps(enc))._fold.key is None


def test_magic_all_alive_skips_masks_with_the_same_result():
    torch.manual_seed(0)
    p = policies.make("magic", 6, 4, hidden_size=8, gat_hidden_size=4,
                      scheduler_encoder_channels=8, scheduler_encoder_heads=2).train()
    x = torch.randn(3, 5, 8, requires_grad=True)
    alive = torch.ones(3, 5, dtype=torch.bool)
    results = []
    for mask in (alive, None):
        torch.manual_seed(1)  # same Gumbel noise
        m, g = p.comm(x, mask=mask, deterministic=False)
        loss = (m * torch.arange(8.0)).sum() + (g * torch.arange(5.0)).sum()
        results.append((m, g, _grads(loss, [x] + list(p.comm.parameters()))))
    (m1, g1, d1), (m2, g2, d2) = results
    torch.testing.assert_close(m1, m2, rtol=1e-6, atol=1e-6)
    assert torch.equal(g1, g2)
    for a, b in zip(d1, d2):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("self_loops", ["keep", "add"])
def test_complete_graph_softmax_matches_weighted_softmax(self_loops):
    from magicgnn.nn import DenseDiffGATConv

    torch.manual_seed(0)
    conv = DenseDiffGATConv(6, 4, heads=3, concat=False, self_loops=self_loops)
    x = torch.randn(2, 5, 6, requires_grad=True)
    ones = torch.ones(2, 5, 5)
    fast = conv(x, ones, _complete=True)
    ref = conv(x, ones)
    torch.testing.assert_close(fast, ref, rtol=1e-6, atol=1e-6)
    g = torch.randn_like(ref)
    wrt = [x] + list(conv.parameters())
    for a, b in zip(torch.autograd.grad(fast, wrt, g), torch.autograd.grad(ref, wrt, g)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
