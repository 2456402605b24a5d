"""Properties every registered policy must have (the interface of magicgnn.policies.base)."""
import pytest
import torch

from magicgnn import policies
from magicgnn.policies import CommPolicy, PolicyOutput

from .conftest import ACT, OBS, ROUNDS, SMALL, build, random_state

NAMES = sorted(SMALL)
COMMUNICATING = [n for n in NAMES if n != "no_comm"]
# GA-Comm's BiLSTM reads the other agents in index order, so it is not permutation equivariant.
EQUIVARIANT = [n for n in NAMES if n != "gacomm"]


def run(policy, obs, state, alive=None):
    out = policy(obs, state, alive)
    assert isinstance(out, PolicyOutput)
    return out


def test_registry_lists_every_policy():
    assert policies.available() == sorted(["magic", "commnet", "ic3net", "tarmac_ic3net",
                                           "gacomm", "no_comm"])


@pytest.mark.parametrize("name", NAMES)
def test_make_builds_each_name_with_defaults(name):
    p = policies.make(name, 10, 5)
    assert isinstance(p, CommPolicy) and p.obs_dim == 10 and p.num_actions == 5


def test_make_rejects_unknown_name_and_option():
    with pytest.raises(ValueError, match="unknown policy 'magik'"):
        policies.make("magik", 4, 2)
    for name in NAMES:
        with pytest.raises(ValueError, match=name):
            policies.make(name, 4, 2, no_such_option=1)


@pytest.mark.parametrize("name", NAMES)
def test_bad_values_raise_value_error(name):
    with pytest.raises(ValueError, match="hidden_size"):
        policies.make(name, 4, 2, hidden_size=0)
    with pytest.raises(ValueError, match="obs_dim"):
        policies.make(name, 0, 2)
    p = build(name)
    st = p.initial_state(2, 3)
    with pytest.raises(ValueError, match="obs"):
        p(torch.randn(2, 3, OBS + 1), st)
    with pytest.raises(ValueError, match="alive"):
        p(torch.randn(2, 3, OBS), st, torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"state\[0\]"):
        p(torch.randn(2, 3, OBS), tuple(s[:, :2] for s in st))


REPRS = {
    "magic": "MAGIC(6, 4, hidden_size=8, rounds=2, heads=(4, 1), graphs=('learned', 'learned'), "
             "scheduler_encoder=True, message_encoder=False, message_decoder=False)",
    "commnet": "CommNet(6, 4, hidden_size=8, comm_passes=1)",
    "ic3net": "IC3Net(6, 4, hidden_size=8, comm_passes=1, force_gate=False)",
    "tarmac_ic3net": "TarMACIC3Net(6, 4, hidden_size=8, comm_passes=1, force_gate=False, key_channels=4)",
    "gacomm": "GAComm(6, 4, hidden_size=8, key_channels=4, hard_hidden_size=6, tau=1.0)",
    "no_comm": "NoComm(6, 4, hidden_size=8)",
}


@pytest.mark.parametrize("name", NAMES)
def test_repr(name):
    assert repr(build(name)) == REPRS[name]


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_dtypes(name):
    p = build(name)
    B, N = 3, 5
    state = p.initial_state(B, N)
    assert all(s.shape[:2] == (B, N) and s.dtype == torch.float32 for s in state)
    out = run(p, torch.randn(B, N, OBS), state)
    assert out.logits.shape == (B, N, ACT) and out.logits.dtype == torch.float32
    assert out.value.shape == (B, N)
    assert out.graphs.shape == (ROUNDS[name], B, N, N)
    assert [s.shape for s in out.state] == [s.shape for s in state]
    gated = name in ("ic3net", "tarmac_ic3net")
    for aux in (out.aux_log_prob, out.aux_entropy, out.aux_actions):
        assert (aux is not None) == gated
        if gated:
            assert aux.shape == (B, N)
    if gated:
        assert out.aux_actions.dtype == torch.long
        assert torch.all(out.aux_log_prob <= 0) and torch.all(out.aux_entropy >= 0)
    # graphs are 0/1
    assert torch.all((out.graphs == 0) | (out.graphs == 1))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("value_input", ["agent", "mean"])
def test_float64_runs(name, value_input):
    p = build(name, value_input=value_input, value_hidden=6).double()
    out = run(p, torch.randn(2, 3, OBS, dtype=torch.float64), p.initial_state(2, 3))
    assert out.logits.dtype == torch.float64 and out.value.dtype == torch.float64


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("mode", ["eval", "train"])
@pytest.mark.parametrize("value_input", ["agent", "mean"])
def test_absent_agents_neither_send_nor_receive(name, mode, value_input):
    """Changing an absent agent's observation and state leaves every alive agent's output
    unchanged (the centralised critic's mean included); absent agents have empty rows and
    columns in the graphs."""
    p = build(name, value_input=value_input, value_hidden=6)
    getattr(p, mode)()
    B, N = 4, 5
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(B, N, OBS, generator=g)
    state = random_state(p, B, N, g)
    alive = torch.rand(B, N, generator=g) > 0.4
    alive[:, 0] = True
    alive[:, 1] = False
    obs2 = torch.where(alive.unsqueeze(-1), obs, torch.randn(B, N, OBS, generator=g) * 3)
    state2 = tuple(torch.where(alive.view(B, N, *[1] * (s.dim() - 2)), s, 1.0 - 2 * s)
                   for s in state)
    torch.manual_seed(5)
    out1 = run(p, obs, state, alive)
    torch.manual_seed(5)
    out2 = run(p, obs2, state2, alive)
    m = alive
    torch.testing.assert_close(out1.logits[m], out2.logits[m])
    torch.testing.assert_close(out1.value[m], out2.value[m])
    for s1, s2 in zip(out1.state, out2.state):
        torch.testing.assert_close(s1[m], s2[m])
    if out1.aux_log_prob is not None:
        torch.testing.assert_close(out1.aux_log_prob[m], out2.aux_log_prob[m])
    torch.testing.assert_close(out1.graphs, out2.graphs)
    dead = (~alive).float()
    assert torch.all(out1.graphs * dead.view(1, B, N, 1) == 0)  # absent receivers
    assert torch.all(out1.graphs * dead.view(1, B, 1, N) == 0)  # absent senders


@pytest.mark.parametrize("name", COMMUNICATING)
def test_alive_agents_do_communicate(name):
    """The mask test above is not vacuous: an alive agent's output does depend on the others."""
    p = build(name, **({"force_gate": True} if name in ("ic3net", "tarmac_ic3net") else {}))
    if name == "magic":  # a complete graph, so the dependence does not hinge on a sampled edge
        p = build(name, graphs=("complete", "complete"))
    p.eval()
    B, N = 2, 4
    g = torch.Generator().manual_seed(2)
    obs, state = torch.randn(B, N, OBS, generator=g), random_state(p, B, N, g)
    out1 = run(p, obs, state)
    obs2 = obs.clone()
    obs2[:, 1:] += 1.0
    state2 = tuple(s.clone() for s in state)
    state2[0][:, 1:] += 1.0
    out2 = run(p, obs2, state2)
    assert not torch.allclose(out1.logits[:, 0], out2.logits[:, 0])


@pytest.mark.parametrize("name", COMMUNICATING)
def test_comm_blocked_isolates_agents(name):
    p = build(name)
    p.eval()
    p.comm_blocked = True
    B, N = 2, 4
    g = torch.Generator().manual_seed(3)
    obs, state = torch.randn(B, N, OBS, generator=g), random_state(p, B, N, g)
    out1 = run(p, obs, state)
    assert torch.all(out1.graphs == 0) and out1.graphs.shape[0] == ROUNDS[name]
    obs2 = obs.clone()
    obs2[:, 1:] = torch.randn(B, N - 1, OBS, generator=g)
    state2 = tuple(s.clone() for s in state)
    state2[0][:, 1:] += 1.0
    out2 = run(p, obs2, state2)
    torch.testing.assert_close(out1.logits[:, 0], out2.logits[:, 0])
    torch.testing.assert_close(out1.value[:, 0], out2.value[:, 0])


@pytest.mark.parametrize("name", EQUIVARIANT)
def test_permutation_equivariance(name):
    p = build(name)
    p.eval()  # deterministic decisions, so both orders see the same graph
    B, N = 3, 5
    g = torch.Generator().manual_seed(4)
    obs, state = torch.randn(B, N, OBS, generator=g), random_state(p, B, N, g)
    alive = torch.rand(B, N, generator=g) > 0.3
    perm = torch.tensor([3, 0, 4, 1, 2])
    out = run(p, obs, state, alive)
    outp = run(p, obs[:, perm], tuple(s[:, perm] for s in state), alive[:, perm])
    torch.testing.assert_close(out.logits[:, perm], outp.logits, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out.value[:, perm], outp.value, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out.graphs[:, :, perm][:, :, :, perm], outp.graphs)
    for s, sp in zip(out.state, outp.state):
        torch.testing.assert_close(s[:, perm], sp, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_shared_parameters_equal_inputs_equal_outputs(name):
    p = build(name)
    p.eval()
    B, N = 2, 4
    obs = torch.randn(B, 1, OBS).expand(B, N, OBS)
    state = tuple(s[:, :1].expand_as(s).contiguous() for s in random_state(p, B, N))
    out = run(p, obs, state)
    torch.testing.assert_close(out.logits, out.logits[:, :1].expand_as(out.logits))
    torch.testing.assert_close(out.value, out.value[:, :1].expand_as(out.value))


@pytest.mark.parametrize("name", NAMES)
def test_reset_state_zeroes_finished_envs(name):
    p = build(name)
    p.eval()
    B, N = 3, 4
    state = random_state(p, B, N)
    done = torch.tensor([False, True, False])
    reset = p.reset_state(state, done)
    for s, r in zip(state, reset):
        assert torch.all(r[1] == 0)
        torch.testing.assert_close(r[[0, 2]], s[[0, 2]])
    obs = torch.randn(B, N, OBS)
    out_reset = run(p, obs, reset)
    out_fresh = run(p, obs[1:2], p.initial_state(1, N))
    torch.testing.assert_close(out_reset.logits[1:2], out_fresh.logits)
    # and the un-reset envs differ from a fresh start (the state matters)
    out_fresh0 = run(p, obs[0:1], p.initial_state(1, N))
    assert not torch.allclose(out_reset.logits[0:1], out_fresh0.logits)


@pytest.mark.parametrize("name", NAMES)
def test_eval_is_deterministic_and_train_is_seeded(name):
    p = build(name)
    B, N = 3, 4
    obs, state = torch.randn(B, N, OBS), random_state(p, B, N)
    p.eval()
    a, b = run(p, obs, state), run(p, obs, state)
    torch.testing.assert_close(a.logits, b.logits)
    torch.testing.assert_close(a.graphs, b.graphs)
    p.train()
    torch.manual_seed(7)
    a = run(p, obs, state)
    torch.manual_seed(7)
    b = run(p, obs, state)
    torch.testing.assert_close(a.logits, b.logits)
    torch.testing.assert_close(a.graphs, b.graphs)


def policy_gradient_loss(out, actions, advantage):
    logp = torch.log_softmax(out.logits, -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    if out.aux_log_prob is not None:
        logp = logp + out.aux_log_prob
    return -(logp * advantage).sum() + 0.01 * ((out.value - advantage) ** 2).sum()


@pytest.mark.parametrize("name,extra", [(n, {}) for n in NAMES]
                         + [(n, {"value_input": "mean", "value_hidden": 6}) for n in NAMES]
                         + [("ic3net", {"force_gate": True}),
                            ("tarmac_ic3net", {"force_gate": True})])
def test_every_parameter_gets_a_gradient(name, extra):
    """A loss over two steps of rollout (so gated messages are sent) reaches every parameter."""
    p = build(name, **extra)
    p.train()
    B, N = 4, 5
    torch.manual_seed(11)
    state = p.initial_state(B, N)
    loss = 0.0
    for _ in range(2):
        out = run(p, torch.randn(B, N, OBS), state)
        actions = torch.distributions.Categorical(logits=out.logits.detach()).sample()
        loss = loss + policy_gradient_loss(out, actions, torch.randn(B, N))
        state = out.state
    loss.backward()
    missing = [n for n, q in p.named_parameters() if q.grad is None or not torch.any(q.grad != 0)]
    assert not missing, f"no gradient reached {missing}"


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("value_input", ["agent", "mean"])
def test_single_agent_and_empty_envs_stay_finite(name, value_input):
    """N = 1, and an environment where no agent is alive: finite outputs and gradients."""
    p = build(name, value_input=value_input, value_hidden=6)
    p.train()
    for B, N, alive in [(2, 1, None), (2, 3, torch.tensor([[0, 0, 0], [1, 0, 0]], dtype=torch.bool))]:
        p.zero_grad()
        out = run(p, torch.randn(B, N, OBS), random_state(p, B, N), alive)
        assert out.graphs.shape == (ROUNDS[name], B, N, N)
        assert torch.isfinite(out.logits).all() and torch.isfinite(out.value).all()
        loss = out.logits.sum() + out.value.sum()
        if out.aux_log_prob is not None:
            loss = loss + out.aux_log_prob.sum()
        loss.backward()
        assert all(torch.isfinite(q.grad).all() for q in p.parameters() if q.grad is not None)
        if alive is not None:
            assert torch.all(out.graphs[:, 0] == 0)


@pytest.mark.parametrize("name", NAMES)
def test_central_value_changes_the_value_only(name):
    """``value_input="mean"`` (a centralised critic): with the other parameters shared, the
    logits, states and graphs are those of the paper's value head; the value is the critic's
    formula on the heads' input z, pooled over the agents present; a misspelt option raises."""
    central = build(name, value_input="mean", value_hidden=6)
    own = build(name)
    critic = ("heads.critic_trunk.", "heads.value_head.")
    shared = {k: v for k, v in central.state_dict().items() if not k.startswith(critic)}
    missing, unexpected = own.load_state_dict(shared, strict=False)
    assert sorted(missing) == ["heads.value_head.bias", "heads.value_head.weight"] and not unexpected
    for p in (central, own):
        p.eval()
    B, N = 3, 4
    g = torch.Generator().manual_seed(2)
    obs, state = torch.randn(B, N, OBS, generator=g), random_state(own, B, N, g)
    alive = torch.rand(B, N, generator=g) > 0.3
    seen = []
    hook = central.heads.policy_head.register_forward_hook(lambda m, inp, out: seen.append(inp[0]))
    a, b = run(central, obs, state, alive), run(own, obs, state, alive)
    hook.remove()
    torch.testing.assert_close(a.logits, b.logits)
    torch.testing.assert_close(a.graphs, b.graphs)
    for s1, s2 in zip(a.state, b.state):
        torch.testing.assert_close(s1, s2)
    z, w = seen[0], alive.float().unsqueeze(-1)
    z_bar = (z * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)
    u = central.heads.critic_trunk(torch.cat([z, z_bar.expand_as(z)], -1))
    torch.testing.assert_close(a.value, central.heads.value_head(u).squeeze(-1))
    assert "value_input='mean', value_hidden=6" in repr(central) and "value_input" not in repr(own)
    with pytest.raises(ValueError, match="value_input"):
        build(name, value_input="global")


def test_central_value_sees_the_other_agents():
    """Without communication an agent's value still depends on another present agent's
    observation when the critic is centralised, and not with the paper's value head."""
    for value_input, depends in (("mean", True), ("agent", False)):
        p = build("no_comm", value_input=value_input).eval()
        obs = torch.randn(2, 3, OBS)
        other = obs.clone()
        other[:, 2] += 2.0
        st = p.initial_state(2, 3)
        v1, v2 = run(p, obs, st).value[:, 0], run(p, other, st).value[:, 0]
        assert (not torch.allclose(v1, v2)) == depends
