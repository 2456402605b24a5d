"""MAGIC: every published switch, the graphs it reports, and the paper's central claim (the
policy-gradient loss trains the scheduler through the graph edges)."""
import pytest
import torch

from magicgnn.policies import make
from magicgnn.policies.magic import MAGIC

from .conftest import ACT, OBS, SMALL, build

# The switches of the published runs (the original code's run scripts; docs/policies.md) and a few more.
VARIANTS = {
    "pp": dict(),
    "grf": dict(graphs=("learned", "shared"), heads=(1, 1), gat_hidden_size=8,
                message_encoder=True, message_decoder=True),
    "tj": dict(graphs=("complete", "complete"), self_loops="add", message_decoder=True),
    "no_encoder": dict(scheduler_encoder=False),
    "undirected": dict(directed=False),
    "first_complete": dict(graphs=("complete", "learned")),
    "three_rounds": dict(rounds=3),
    "one_round": dict(rounds=1),
    "hidden_scheduler_input": dict(message_encoder=True, scheduler_input="hidden"),
    "remove_self_loops": dict(self_loops="remove"),
    "gatv2": dict(attention="gatv2"),
    "head_hidden": dict(head_hidden=16),
    "central_value": dict(value_input="mean", value_hidden=8),
    "tj_gatv2": dict(graphs=("complete", "complete"), self_loops="add", message_decoder=True,
                     attention="gatv2"),
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_variants_run_and_report_their_graphs(variant):
    opts = VARIANTS[variant]
    p = build("magic", **opts)
    B, N = 3, 4
    alive = torch.tensor([[1, 1, 1, 1], [1, 0, 1, 1], [0, 1, 0, 1]], dtype=torch.bool)
    out = p(torch.randn(B, N, OBS), p.initial_state(B, N), alive)
    L = opts.get("rounds", 2)
    assert out.graphs.shape == (L, B, N, N)
    assert out.logits.shape == (B, N, ACT)
    pair = (alive.unsqueeze(2) & alive.unsqueeze(1)).float()
    assert torch.all(out.graphs * (1 - pair) == 0)
    kinds = opts.get("graphs", ("learned",) * L)
    eye = torch.eye(N)
    for l, kind in enumerate(kinds):
        if kind == "complete":
            expected = pair if opts.get("self_loops", "keep") != "remove" else pair * (1 - eye)
            torch.testing.assert_close(out.graphs[l], expected)
        if kind == "shared":
            torch.testing.assert_close(out.graphs[l], out.graphs[l - 1])
    if opts.get("self_loops") == "remove":
        assert torch.all(out.graphs.diagonal(dim1=-2, dim2=-1) == 0)
    if opts.get("directed") is False:
        torch.testing.assert_close(out.graphs, out.graphs.transpose(-1, -2))


def test_options_are_wired():
    p = build("magic", **VARIANTS["grf"])
    assert p.message_encoder is not None and p.message_decoder is not None
    assert p.comm.graph_kinds == ["learned", "shared"] and p.comm.heads == (1, 1)
    assert p.heads.policy_head.in_features == 2 * p.hidden_size  # heads read [h || m]
    v2 = build("magic", **VARIANTS["tj_gatv2"])
    assert all(c.attention == "gatv2" and hasattr(c, "lin_dst") for c in v2.comm.convs)
    assert "attention='gatv2'" in repr(v2) and "attention" not in repr(p)
    t = build("magic", head_hidden=16)
    assert t.heads.policy_head.in_features == 16 and t.head_trunk[0].in_features == 2 * t.hidden_size
    assert "head_hidden=16" in repr(t)
    q = build("magic", scheduler_encoder=False)
    assert all(s.encoder is None for s in q.comm.schedulers.values())
    d = make("magic", 10, 5)
    assert d.hidden_size == 128 and d.comm.heads == (4, 1) and d.comm.convs[0].out_channels == 32
    assert d.comm.schedulers["0"].encoder.heads == 8
    # the second learned head shares the first one's encoder (paper: same encoder output)
    assert d.comm.schedulers["1"].encoder is d.comm.schedulers["0"].encoder


@pytest.mark.parametrize("bad,match", [
    (dict(graphs=("learned", "nope")), "graphs"),
    (dict(graphs="learned"), "graphs"),
    (dict(heads=(4, 1, 1)), "heads"),
    (dict(rounds=0), "rounds"),
    (dict(self_loops="force"), "self_loops"),
    (dict(scheduler_input="obs"), "scheduler_input"),
    (dict(message_encoder="yes"), "message_encoder"),
    (dict(attention="dot"), "attention"),
    (dict(head_hidden=0), "head_hidden"),
    (dict(value_input="global"), "value_input"),
    (dict(value_input="mean", value_hidden=0), "value_hidden"),
    (dict(edge_gradient="gumbel"), "edge_gradient"),
    (dict(send_gate="yes"), "send_gate"),
    (dict(send_gate=True, edge_gradient="reinforce"), "send_gate"),
    (dict(send_gate=True, gate_credit="receiver"), "gate_credit"),
])
def test_bad_options(bad, match):
    with pytest.raises(ValueError, match=match):
        make("magic", OBS, ACT, **{**SMALL["magic"], **bad})


def test_complete_graph_magic_matches_manual_gat():
    """With complete graphs the stack is two GAT rounds over all alive agents: the message an
    agent gets equals a hand-written GAT computation (so ``[h || m]`` feeds the heads)."""
    p = build("magic", graphs=("complete", "complete"), heads=(1, 1))
    p.eval()
    B, N = 1, 3
    obs = torch.randn(B, N, OBS)
    out = p(obs, p.initial_state(B, N))
    h, _ = p.core.step(p.core.encode(obs), *p.initial_state(B, N))

    def gat(conv, x):
        w = conv.lin(x)  # [B, N, C] (one head)
        s = torch.nn.functional.leaky_relu((w * conv.att_dst[0]).sum(-1, keepdim=True)
                                           + (w * conv.att_src[0]).sum(-1).unsqueeze(1), 0.2)
        return torch.softmax(s, dim=-1) @ w + conv.bias

    m = gat(p.comm.convs[1], torch.nn.functional.elu(gat(p.comm.convs[0], h)))
    logits = p.heads.policy_head(torch.cat([h, m], -1))
    torch.testing.assert_close(out.logits, logits, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("variant", ["pp", "no_encoder", "grf", "first_complete", "three_rounds",
                                     "gatv2"])
def test_policy_gradient_reaches_every_scheduler_parameter(variant):
    """The paper's central claim (§4.3): a policy-gradient loss on *sampled actions* gives a
    non-zero gradient to every scheduler parameter. The scheduler's output is used only as the
    graph's edges, so these gradients can only have come through the edges."""
    p = build("magic", **VARIANTS[variant])
    p.train()
    torch.manual_seed(3)
    B, N = 8, 5
    out = p(torch.randn(B, N, OBS), p.initial_state(B, N))
    actions = torch.distributions.Categorical(logits=out.logits.detach()).sample()
    advantage = torch.randn(B, N)
    logp = torch.log_softmax(out.logits, -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    (-(logp * advantage).sum()).backward()
    sched = [(n, q) for n, q in p.named_parameters() if n.startswith("comm.schedulers.")]
    assert sched, "no scheduler parameters"
    missing = [n for n, q in sched if q.grad is None or not torch.any(q.grad != 0)]
    assert not missing, f"no gradient reached {missing}"
    # and the graph itself carries the gradient: d loss / d edges is non-zero
    assert out.graphs.requires_grad


def test_reinforce_edges_train_the_scheduler_only_through_their_log_prob():
    """``edge_gradient="reinforce"``: the graphs carry no gradient (an action loss alone leaves
    the scheduler's pair MLP untouched), and ``aux_log_prob`` is, per receiver, the sum over the
    learned rounds and senders of log p(g_ij), written out here from the sampled graph and
    the edge probabilities; its policy-gradient term reaches every scheduler parameter."""
    p = build("magic", **VARIANTS["grf"], edge_gradient="reinforce")  # learned + shared rounds
    p.train()
    torch.manual_seed(4)
    B, N = 6, 4
    alive = torch.ones(B, N, dtype=torch.bool)
    alive[1, 2] = False
    out = p(torch.randn(B, N, OBS), p.initial_state(B, N), alive)
    assert not out.graphs.requires_grad
    g, q = out.graphs[0], out.edge_probs[0]  # round 1 is "shared": counted once
    pair = alive[:, :, None] & alive[:, None, :]
    by_hand = torch.where(pair, torch.where(g > 0.5, q, 1 - q).clamp_min(1e-6).log(),
                          torch.zeros(())).sum(-1)
    torch.testing.assert_close(out.aux_log_prob, by_hand)
    assert out.aux_entropy.shape == (B, N) and bool((out.aux_entropy >= 0).all())
    mlp = [q for n, q in p.named_parameters() if n.startswith("comm.schedulers.0.mlp")]
    logp = torch.log_softmax(out.logits, -1).max(-1).values
    grads = torch.autograd.grad(logp.sum(), mlp, allow_unused=True)
    assert all(gr is None or not torch.any(gr != 0) for gr in grads)  # no path through the graph
    (-(out.aux_log_prob * torch.randn(B, N)).sum()).backward()
    sched = [(n, q) for n, q in p.named_parameters() if n.startswith("comm.schedulers.")]
    missing = [n for n, q in sched if q.grad is None or not torch.any(q.grad != 0)]
    assert not missing, f"no gradient reached {missing}"


def test_reinforce_leaves_the_forward_pass_and_blocked_output_alone():
    """The estimator changes gradients only: same weights and noise give the same actions'
    logits and graphs as the straight-through policy; blocked messages give no aux term."""
    a = build("magic", **VARIANTS["pp"])
    b = build("magic", **VARIANTS["pp"], edge_gradient="reinforce")
    b.load_state_dict(a.state_dict())
    B, N = 3, 4
    obs = torch.randn(B, N, OBS)
    outs = []
    for p in (a, b):
        torch.manual_seed(5)
        outs.append(p(obs, p.initial_state(B, N)))
    torch.testing.assert_close(outs[0].logits, outs[1].logits)
    torch.testing.assert_close(outs[0].graphs, outs[1].graphs)
    assert outs[0].aux_log_prob is None
    b.comm_blocked = True
    assert b(obs, b.initial_state(B, N)).aux_log_prob is None


def test_graph_edges_change_the_output():
    """Flipping the scheduler's decision changes the policy (the processor really uses g)."""
    p = build("magic")
    p.eval()
    B, N = 2, 4
    obs, st = torch.randn(B, N, OBS), p.initial_state(B, N)
    out = p(obs, st)
    for s in p.comm.schedulers.values():  # push every edge on
        with torch.no_grad():
            s.mlp[-1].bias.copy_(torch.tensor([-50.0, 50.0]))
    full = p(obs, st)
    assert torch.all(full.graphs == 1)
    if not torch.all(out.graphs == 1):
        assert not torch.allclose(out.logits, full.logits)
    for s in p.comm.schedulers.values():  # and every edge off
        with torch.no_grad():
            s.mlp[-1].bias.copy_(torch.tensor([50.0, -50.0]))
    empty = p(obs, st)
    assert torch.all(empty.graphs == 0)
    assert not torch.allclose(empty.logits, full.logits)


def test_blocked_equals_no_message():
    p = build("magic", message_decoder=True)
    p.eval()
    p.comm_blocked = True
    B, N = 2, 3
    obs, st = torch.randn(B, N, OBS), p.initial_state(B, N)
    out = p(obs, st)
    h, _ = p.core.step(p.core.encode(obs), *st)
    m = p.message_decoder(torch.zeros_like(h))
    torch.testing.assert_close(out.logits, p.heads.policy_head(torch.cat([h, m], -1)))
    assert isinstance(p, MAGIC) and torch.all(out.graphs == 0)


def test_central_value_reads_the_agents_present_and_leaves_the_actions_alone():
    """``value_input="mean"``: an agent's value does not change with an absent agent's input; it
    is the critic's formula on ``z = [h || m]`` pooled over the agents present, and the logits
    are those of the agent's own ``z``; the value loss trains the critic's layer and the core."""
    p = build("magic", graphs=("complete", "complete"), value_input="mean", value_hidden=8)
    p.eval()  # complete graphs and no noise: the outputs are a function of the inputs
    B, N = 2, 4
    alive = torch.tensor([[1, 1, 0, 0], [1, 1, 1, 1]], dtype=torch.bool)
    obs, st = torch.randn(B, N, OBS), p.initial_state(B, N)
    out = p(obs, st, alive)
    absent = obs.clone()
    absent[0, 2] += 3.0
    torch.testing.assert_close(p(absent, st, alive).value[0, :2], out.value[0, :2])
    # the critic pools z_j = [h_j || m_j] over the agents present, by hand
    h, _ = p.core.step(p.core.encode(obs), *st)
    z = torch.cat([h, p.comm(h * alive.unsqueeze(-1), mask=alive, deterministic=True)[0]], -1)
    a = alive.float().unsqueeze(-1)
    z_bar = (z * a).sum(1, keepdim=True) / a.sum(1, keepdim=True)
    u = p.heads.critic_trunk(torch.cat([z, z_bar.expand_as(z)], -1))
    torch.testing.assert_close(out.value, p.heads.value_head(u).squeeze(-1))
    torch.testing.assert_close(out.logits, p.heads.policy_head(z))
    out.value[alive].sum().backward()
    assert p.heads.critic_trunk[0].weight.grad.abs().sum() > 0
    assert p.core.lstm_cell.weight_ih.grad.abs().sum() > 0
    assert "value_input='mean'" in repr(p) and "value_input" not in repr(build("magic"))


def test_send_gate_closes_the_columns_of_the_senders_it_silences():
    """``send_gate=True``: a closed gate zeroes its sender's column (diagonal included) in every
    learned round, an open one leaves the scheduler's graph as it is; the gate is the sender's
    action (its log-prob and entropy in ``aux_log_prob`` / ``aux_entropy``, zero for an absent
    agent); ``edge_probs`` = P(edge) P(gate open)."""
    p = build("magic", send_gate=True)  # two learned rounds
    p.train()
    B, N = 4, 3
    obs = torch.randn(B, N, OBS)
    alive = torch.ones(B, N, dtype=torch.bool)
    alive[2, 1] = False
    state = p.initial_state(B, N)
    open_ = torch.ones(B, N, dtype=torch.long)
    some = open_.clone()
    some[0, 0] = some[1, 2] = some[3, 1] = 0
    torch.manual_seed(7)
    full = p(obs, state, alive, aux_actions=open_)
    torch.manual_seed(7)  # the same Gumbel noise: only the gate differs
    gated = p(obs, state, alive, aux_actions=some)
    keep = (some * alive).to(full.graphs.dtype)[None, :, None, :]  # [1, B, 1(i), N(j)]
    torch.testing.assert_close(gated.graphs, full.graphs * keep)
    assert gated.graphs[:, 0, :, 0].sum() == 0 and full.graphs.sum() > gated.graphs.sum()
    log_p = torch.log_softmax(p.send_gate.head(p.core.encode_step(obs, *state)[0]), -1)
    by_hand = torch.where(alive, log_p.gather(-1, some.unsqueeze(-1)).squeeze(-1), 0.0)
    torch.testing.assert_close(gated.aux_log_prob, by_hand)
    assert gated.aux_entropy[2, 1] == 0 and bool((gated.aux_entropy > 0)[alive].all())
    assert torch.equal(gated.aux_actions, some)
    # P(sent) = P(edge) P(gate): below the scheduler's own probability, with gradient in the gate
    p_open = log_p.exp()[..., 1]
    assert bool((gated.edge_probs <= full.edge_probs / p_open.detach()[None, :, None, :] + 1e-6).all())
    gated.edge_probs.sum().backward()
    assert p.send_gate.head.weight.grad.abs().sum() > 0


def test_send_gate_is_sampled_in_training_argmax_in_eval_and_off_when_blocked():
    p = build("magic", send_gate=True)
    B, N = 64, 3
    obs = torch.randn(B, N, OBS)
    state = p.initial_state(B, N)
    torch.nn.init.zeros_(p.send_gate.head.weight)
    with torch.no_grad():
        p.send_gate.head.bias.copy_(torch.tensor([0.0, 0.4]))  # open with p = 0.6
    p.train()
    drawn = p(obs, state).aux_actions
    assert 0 < drawn.float().mean() < 1  # sampled
    p.eval()
    assert bool((p(obs, state).aux_actions == 1).all())  # the argmax: open
    p.comm_blocked = True
    out = p(obs, state)
    assert out.aux_log_prob is None and out.aux_actions is None and out.graphs.sum() == 0
    with pytest.raises(ValueError, match="send gate"):
        build("magic")(obs, state, aux_actions=drawn)


def test_team_credit_gives_every_alive_agent_the_mean_gate_log_prob():
    p = build("magic", send_gate=True, gate_credit="team")
    q = build("magic", send_gate=True)
    q.load_state_dict(p.state_dict())
    B, N = 3, 4
    obs = torch.randn(B, N, OBS)
    alive = torch.ones(B, N, dtype=torch.bool)
    alive[1, 3] = False
    gate = torch.tensor([[1, 0, 1, 1], [0, 0, 1, 1], [1, 1, 1, 0]])
    torch.manual_seed(2)
    team = p(obs, p.initial_state(B, N), alive, aux_actions=gate)
    torch.manual_seed(2)
    own = q(obs, q.initial_state(B, N), alive, aux_actions=gate)  # per sender
    mean = own.aux_log_prob.sum(-1, keepdim=True) / alive.sum(-1, keepdim=True)
    torch.testing.assert_close(team.aux_log_prob, torch.where(alive, mean, 0.0).expand(B, N))
    torch.testing.assert_close(team.graphs, own.graphs)
