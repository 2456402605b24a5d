"""CommNet, IC3Net, TarMAC-IC3Net and GA-Comm against small hand-written (looped) references of
the original code's semantics, and IC3Net's gate protocol."""
import math

import pytest
import torch

from .conftest import OBS, build, random_state


def lstm_ref(p, obs, h, c, extra=None):
    x = p.core.encode(obs)
    if extra is not None:
        x = x + extra
    return p.core.step(x, h, c)


def test_commnet_is_mean_of_other_alive_hidden_states():
    p = build("commnet")
    B, N = 2, 4
    obs = torch.randn(B, N, OBS)
    h, c = random_state(p, B, N)
    alive = torch.tensor([[1, 1, 1, 1], [1, 0, 1, 1]], dtype=torch.bool)
    out = p(obs, (h, c), alive)
    comm = torch.zeros(B, N, h.shape[-1])
    for b in range(B):
        n_alive = int(alive[b].sum())
        for i in range(N):
            if alive[b, i]:
                others = [h[b, j] for j in range(N) if j != i and alive[b, j]]
                comm[b, i] = torch.stack(others).sum(0) / max(n_alive - 1, 1)
    h_ref, c_ref = lstm_ref(p, obs, h, c, p.comm_proj[0](comm))
    torch.testing.assert_close(out.state[0], h_ref)
    torch.testing.assert_close(out.logits, p.heads.policy_head(h_ref))
    expected_g = (alive.unsqueeze(2) & alive.unsqueeze(1)).float() * (1 - torch.eye(N))
    torch.testing.assert_close(out.graphs[0], expected_g)


def test_commnet_comm_passes_report_one_graph_each():
    p = build("commnet", comm_passes=3)
    out = p(torch.randn(2, 3, OBS), p.initial_state(2, 3))
    assert out.graphs.shape == (3, 2, 3, 3) and len(p.comm_proj) == 3


@pytest.mark.parametrize("name", ["ic3net", "tarmac_ic3net"])
def test_gate_protocol(name):
    """Step t's gate decision (from h_t) is stored in the state and decides who sends at t+1;
    a fresh (or reset) state has every gate closed."""
    p = build(name)
    p.train()
    B, N = 3, 5
    state = p.initial_state(B, N)
    assert torch.all(state[2] == 0)
    out0 = p(torch.randn(B, N, OBS), state)
    assert torch.all(out0.graphs == 0)  # nobody sends on the first step
    torch.testing.assert_close(out0.state[2], out0.aux_actions.float())
    out1 = p(torch.randn(B, N, OBS), out0.state)
    sent = out0.aux_actions.bool()
    self_loops = name == "tarmac_ic3net"
    expected = sent.unsqueeze(1).expand(B, N, N).float()
    if not self_loops:
        expected = expected * (1 - torch.eye(N))
    torch.testing.assert_close(out1.graphs[0], expected)
    assert 0 < sent.float().mean() < 1  # the check above saw both decisions
    # re-evaluation: given decisions are scored, not resampled
    forced = torch.ones(B, N, dtype=torch.long)
    out2 = p(torch.randn(B, N, OBS), out1.state, aux_actions=forced)
    assert torch.equal(out2.aux_actions, forced) and torch.all(out2.state[2] == 1)
    logp = torch.log_softmax(p.gate.head(out2.state[0]), -1)[..., 1]
    torch.testing.assert_close(out2.aux_log_prob, logp)
    with pytest.raises(ValueError, match="aux_actions"):
        p(torch.randn(B, N, OBS), out1.state, aux_actions=torch.full((B, N), 2))


@pytest.mark.parametrize("name", ["ic3net", "tarmac_ic3net"])
def test_gate_is_argmax_in_eval(name):
    p = build(name)
    p.eval()
    B, N = 4, 5
    out = p(torch.randn(B, N, OBS), random_state(p, B, N))
    want = p.gate.head(out.state[0]).argmax(-1)
    assert torch.equal(out.aux_actions, want)


@pytest.mark.parametrize("name", ["ic3net", "tarmac_ic3net"])
def test_forced_gate_always_sends(name):
    p = build(name, force_gate=True)
    assert p.gate is None
    B, N = 2, 4
    alive = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 1]], dtype=torch.bool)
    out = p(torch.randn(B, N, OBS), p.initial_state(B, N), alive)
    pair = (alive.unsqueeze(2) & alive.unsqueeze(1)).float()
    if name == "ic3net":
        pair = pair * (1 - torch.eye(N))
    torch.testing.assert_close(out.graphs[0], pair)
    assert out.aux_log_prob is None and out.aux_actions is None


def test_tarmac_attention_matches_loop_reference():
    p = build("tarmac_ic3net")
    B, N = 2, 4
    obs = torch.randn(B, N, OBS)
    h, c, gate = random_state(p, B, N)
    gate[0] = torch.tensor([1.0, 0.0, 1.0, 1.0])
    gate[1] = 0.0  # nobody sends in env 1: every alive agent receives zero
    alive = torch.tensor([[1, 1, 0, 1], [1, 1, 1, 1]], dtype=torch.bool)
    out = p(obs, (h, c, gate), alive)
    comm = torch.zeros(B, N, h.shape[-1])
    for b in range(B):
        for i in range(N):
            senders = [j for j in range(N) if alive[b, j] and gate[b, j] > 0]
            if not alive[b, i] or not senders:
                continue
            q = p.query(h[b, i])
            s = torch.stack([q @ p.key(h[b, j]) for j in senders]) / math.sqrt(p.key_channels)
            w = torch.softmax(s, 0)
            comm[b, i] = sum(w[k] * p.value(h[b, j]) for k, j in enumerate(senders))
    h_ref, _ = lstm_ref(p, obs, h, c, p.comm_proj[0](comm))
    torch.testing.assert_close(out.state[0], h_ref, rtol=1e-5, atol=1e-6)


def gacomm_reference(p, h, alive):
    """GA-Comm's hard + soft attention, one receiver at a time (the original's loops), over the
    alive other agents in index order; no Gumbel noise (eval)."""
    B, N, H = h.shape
    g = torch.zeros(B, N, N)
    raw = torch.zeros(B, N, N, 2)
    m = torch.zeros(B, N, H)
    for b in range(B):
        for i in range(N):
            others = [j for j in range(N) if j != i and alive[b, j]]
            if not alive[b, i] or not others:
                continue
            seq = torch.stack([torch.cat([h[b, i], h[b, j]]) for j in others]).unsqueeze(1)
            z, _ = p.hard_lstm(seq)
            logits = p.hard_head(z[:, 0])
            raw[b, i, others] = logits
            edges = (logits[:, 1] > logits[:, 0]).float()
            q = p.query(h[b, i])
            s = torch.stack([q @ p.key(h[b, j]) for j in others]) / math.sqrt(p.key_channels)
            kept = edges > 0
            if kept.any():
                w = torch.softmax(s[kept], 0)
                m[b, i] = sum(w[k] * h[b, j] for k, j in enumerate(
                    [j for j, e in zip(others, kept) if e]))
            for j, e in zip(others, edges):
                g[b, i, j] = e
    return g, m, raw


@pytest.mark.parametrize("alive_pattern", ["all", "some"])
def test_gacomm_vectorised_matches_loop_reference(alive_pattern):
    p = build("gacomm")
    p.eval()
    B, N = 3, 5
    obs = torch.randn(B, N, OBS)
    state = random_state(p, B, N)
    alive = torch.ones(B, N, dtype=torch.bool)
    if alive_pattern == "some":
        alive = torch.tensor([[1, 0, 1, 1, 0], [0, 1, 1, 1, 1], [1, 0, 0, 0, 0]], dtype=torch.bool)
    # bias the hard head so that both decisions occur
    with torch.no_grad():
        p.hard_head.bias.copy_(torch.tensor([0.0, 0.05]))
    out = p(obs, state, alive)
    h, _ = p.core.step(p.core.encode(obs), *state)
    g_ref, m_ref, raw_ref = gacomm_reference(p, h, alive)
    pair = (alive.unsqueeze(2) & alive.unsqueeze(1)) & ~torch.eye(N, dtype=torch.bool)
    torch.testing.assert_close(p.edge_logits(h, alive.float())[pair], raw_ref[pair],
                               rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.graphs[0], g_ref)
    assert 0 < g_ref.sum() < (alive.sum(-1) * (alive.sum(-1) - 1)).sum()
    logits = p.heads.policy_head(torch.cat([h, m_ref], -1))
    torch.testing.assert_close(out.logits, logits, rtol=1e-5, atol=1e-5)


def test_gacomm_hard_attention_learns_through_the_edges():
    p = build("gacomm")
    p.train()
    B, N = 4, 4
    out = p(torch.randn(B, N, OBS), random_state(p, B, N))
    a = torch.distributions.Categorical(logits=out.logits.detach()).sample()
    logp = torch.log_softmax(out.logits, -1).gather(-1, a.unsqueeze(-1)).squeeze(-1)
    (-(logp * torch.randn(B, N)).sum()).backward()
    for n, q in list(p.hard_lstm.named_parameters()) + list(p.hard_head.named_parameters()):
        assert q.grad is not None and torch.any(q.grad != 0), n
