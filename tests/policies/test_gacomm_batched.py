"""GA-Comm's batched BiLSTM recurrence (both directions of all B x N receiver sequences in one
``_BiLSTMRecurrence``) equals the step-by-step computation it replaced, kept here as the slow
reference: same parameters, fixed seeds, outputs and gradients."""
import pytest
import torch

from magicgnn import policies


def reference_pair_lstm(p, h, others, valid):
    """The previous ``GAComm._pair_lstm``: each direction separately, one autograd step per
    sequence position."""
    B, N, H = h.shape
    T, hh = N - 1, p.hard_hidden_size
    lstm = p.hard_lstm
    idx = others.reshape(B, N * T, 1)
    outputs = []
    for suffix, steps in (("", range(T)), ("_reverse", range(T - 1, -1, -1))):
        w_ih = getattr(lstm, "weight_ih_l0" + suffix)
        w_hh = getattr(lstm, "weight_hh_l0" + suffix)
        bias = getattr(lstm, "bias_ih_l0" + suffix) + getattr(lstm, "bias_hh_l0" + suffix)
        recv = h @ w_ih[:, :H].t() + bias
        send = h @ w_ih[:, H:].t()
        send = send.gather(1, idx.expand(-1, -1, 4 * hh)).view(B, N, T, 4 * hh)
        pre = (recv.unsqueeze(2) + send).reshape(B * N, T, 4 * hh).transpose(0, 1).unbind(0)
        z = h.new_zeros(B * N, hh)
        c = h.new_zeros(B * N, hh)
        out = [None] * T
        keep = valid.reshape(B * N, T, 1).to(h.dtype).transpose(0, 1)
        for t in steps:
            gi, gf, gg, go = torch.addmm(pre[t], z, w_hh.t()).chunk(4, dim=-1)
            c = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
            z = torch.sigmoid(go) * torch.tanh(c)
            if suffix:
                c, z = c * keep[t], z * keep[t]
            out[t] = z
        outputs.append(torch.stack(out, dim=1))
    return torch.cat(outputs, dim=-1).view(B, N, T, 2 * hh)


def _sequences(B, N, alive):
    """``others`` and ``valid`` as ``GAComm.edge_logits`` builds them (alive senders first)."""
    k = torch.arange(N - 1)
    others = k.unsqueeze(0) + (k.unsqueeze(0) >= torch.arange(N).unsqueeze(1)).long()
    others = others.unsqueeze(0).expand(B, N, N - 1)
    sender_alive = alive.gather(1, others.reshape(B, -1)).view(B, N, N - 1)
    order = torch.argsort((~sender_alive).long() * N + k, dim=-1, stable=True)
    return others.gather(-1, order), sender_alive.gather(-1, order)


@pytest.mark.parametrize("N", [2, 3, 5])
@pytest.mark.parametrize("dead", [False, True])
def test_batched_pair_lstm_equals_step_by_step_reference(N, dead):
    torch.manual_seed(0)
    p = policies.make("gacomm", 6, 4, hidden_size=8, key_channels=4, hard_hidden_size=6)
    B = 4
    g = torch.Generator().manual_seed(N)
    h = torch.randn(B, N, 8, generator=g, requires_grad=True)
    alive = torch.ones(B, N, dtype=torch.bool)
    if dead:
        alive = torch.rand(B, N, generator=g) > 0.4
        alive[0] = True
        alive[1, :] = False
        alive[1, 0] = True  # one receiver with no valid sender
    others, valid = _sequences(B, N, alive)
    got = p._pair_lstm(h, others, valid)
    want = reference_pair_lstm(p, h, others, valid)
    # the forward direction past a sequence's valid prefix is never used (those senders are
    # masked out of the graph); compare the rest
    use = torch.cat([valid.unsqueeze(-1).expand(-1, -1, -1, 6),
                     valid.unsqueeze(-1).expand(-1, -1, -1, 6)], dim=-1)
    torch.testing.assert_close(got * use, want * use, rtol=1e-5, atol=1e-6)
    weight = torch.randn(got.shape, generator=g) * use
    wrt = [h] + list(p.hard_lstm.parameters())
    for a, b in zip(torch.autograd.grad((got * weight).sum(), wrt),
                    torch.autograd.grad((want * weight).sum(), wrt)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_gacomm_step_outputs_and_gradients_match_the_reference_implementation(monkeypatch):
    torch.manual_seed(0)
    p = policies.make("gacomm", 6, 4, hidden_size=8, key_channels=4, hard_hidden_size=6).train()
    B, N = 3, 4
    obs = torch.randn(B, N, 6)
    state = (torch.randn(B, N, 8), torch.randn(B, N, 8))
    alive = torch.tensor([[1, 1, 1, 1], [1, 0, 1, 1], [0, 1, 0, 1]], dtype=torch.bool)
    results = []
    for impl in ("batched", "reference"):
        if impl == "reference":
            monkeypatch.setattr(type(p), "_pair_lstm", reference_pair_lstm)
        torch.manual_seed(7)  # same Gumbel noise
        out = p(obs, state, alive)
        loss = (out.logits * torch.arange(4.0)).sum() + out.value.sum() + out.graphs.sum()
        results.append((out, torch.autograd.grad(loss, list(p.parameters()), allow_unused=True)))
    (o1, g1), (o2, g2) = results
    assert torch.equal(o1.graphs, o2.graphs)
    torch.testing.assert_close(o1.logits, o2.logits, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(o1.value, o2.value, rtol=1e-5, atol=1e-6)
    for a, b in zip(g1, g2):
        if a is None or b is None:
            assert a is None and b is None
        else:
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
