"""magicgnn.integrations.torchrl: MAGIC's communication stack as a TorchRL module."""
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")
tensordict = pytest.importorskip("tensordict")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from torchrl.modules import set_recurrent_mode  # noqa: E402

from magicgnn.integrations.torchrl import MagicComm, MagicCommModule  # noqa: E402

B, N, D, O, H = 4, 3, 6, 5, 16


def fake_td(*batch, obs=None):
    obs = torch.randn(*batch, N, D) if obs is None else obs
    return TensorDict({"agents": TensorDict({"observation": obs}, [*batch, N]),
                       "is_init": torch.zeros(*batch, 1, dtype=torch.bool)}, list(batch))


def test_shapes_and_graph_in_the_output():
    torch.manual_seed(0)
    module = MagicCommModule(D, O, N, hidden_size=H)
    td = module(fake_td(B))
    assert td["agents", "logits"].shape == (B, N, O)
    graph = td["agents", "comm_graph"]
    assert graph.shape == (B, N, 2, N)  # [receiver, round, sender]
    assert torch.all((graph == 0) | (graph == 1)) and not graph.requires_grad
    # extra leading batch dimensions are kept
    assert module(fake_td(2, B))["agents", "logits"].shape == (2, B, N, O)


def test_gradients_reach_every_scheduler_parameter_through_the_edges():
    torch.manual_seed(0)
    module = MagicCommModule(D, O, N, hidden_size=H, scheduler_encoder_heads=2).train()
    td = module(fake_td(B))
    td["agents", "logits"].square().sum().backward()
    scheds = dict(module.net.comm.schedulers.named_parameters())
    assert any(name.startswith("1.mlp") for name in scheds)
    for name, p in scheds.items():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_shared_encoder_is_one_set_of_parameters():
    """TorchRL losses list parameters (and buffers) with TensorDict.from_module: each must
    appear once."""
    net = MagicComm(D, O, N, hidden_size=H)
    listed = list(TensorDict.from_module(net).flatten_keys().values())
    assert len(listed) == len(list(net.parameters())) + len(list(net.buffers()))
    assert net.comm.schedulers["1"].encoder is net.comm.schedulers["0"].encoder


def test_deterministic_exploration_gives_argmax_graphs():
    torch.manual_seed(0)
    module = MagicCommModule(D, O, N, hidden_size=H)
    td = fake_td(64)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a = module(td.clone())["agents", "logits"]
        b = module(td.clone())["agents", "logits"]
    assert torch.equal(a, b)
    c = module(td.clone())["agents", "comm_graph"]
    d = module(td.clone())["agents", "comm_graph"]
    assert not torch.equal(c, d)  # Gumbel samples: 64 x 3 x 2 x 3 edges drawn twice


def test_recurrent_sequence_equals_steps_with_is_init_resets():
    torch.manual_seed(0)
    module = MagicCommModule(D, O, N, hidden_size=H, recurrent=True, share_params=False)
    T = 5
    seq = fake_td(B, T)
    seq["is_init"][:, 0] = True
    seq["is_init"][1, 3] = True  # a new episode inside env 1's sequence
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        with set_recurrent_mode(True):
            whole = module(seq.clone())
        state, outs, hs = None, [], []
        for t in range(T):
            step = seq[:, t].clone()
            if state is not None:
                step["agents", "magic_h"], step["agents", "magic_c"] = state
            step = module(step)
            state = step["next", "agents", "magic_h"], step["next", "agents", "magic_c"]
            outs.append(step["agents", "logits"])
            hs.append(state[0])
    assert torch.allclose(whole["agents", "logits"], torch.stack(outs, 1), atol=1e-6)
    assert torch.allclose(whole["next", "agents", "magic_h"], torch.stack(hs, 1), atol=1e-6)


def test_is_init_zeroes_the_state():
    torch.manual_seed(0)
    module = MagicCommModule(D, O, N, hidden_size=H, recurrent=True)
    td = fake_td(B)
    td["is_init"][:] = True
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        stale = td.clone()
        stale["agents", "magic_h"] = torch.randn(B, N, H)
        stale["agents", "magic_c"] = torch.randn(B, N, H)
        zero = td.clone()
        zero["agents", "magic_h"] = torch.zeros(B, N, H)
        zero["agents", "magic_c"] = torch.zeros(B, N, H)
        assert torch.equal(module(stale)["agents", "logits"], module(zero)["agents", "logits"])


def test_own_parameters_per_agent_and_centralised_pooling():
    torch.manual_seed(0)
    obs = torch.randn(1, 1, D).expand(B, N, D).contiguous()  # every agent sees the same
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        shared = MagicCommModule(D, O, N, hidden_size=H)(fake_td(B, obs=obs))["agents", "logits"]
        own = MagicCommModule(D, O, N, hidden_size=H, share_params=False)(
            fake_td(B, obs=obs))["agents", "logits"]
    assert torch.allclose(shared[:, 0], shared[:, 1]) and not torch.allclose(own[:, 0], own[:, 1])
    central = MagicCommModule(D, 1, N, hidden_size=H, centralised=True, out_key="value")
    assert central(fake_td(B))["value"].shape == (B, 1)
    central_own = MagicCommModule(D, 1, N, hidden_size=H, centralised=True, share_params=False,
                                  out_key=("agents", "value"))
    assert central_own(fake_td(B))["agents", "value"].shape == (B, N, 1)


def test_primer_gives_zero_states():
    module = MagicCommModule(D, O, N, hidden_size=H, recurrent=True)
    primer = module.make_tensordict_primer()
    assert set(primer.primers.keys(True, True)) == {("agents", "magic_h"), ("agents", "magic_c")}
    with pytest.raises(ValueError, match="not recurrent"):
        MagicCommModule(D, O, N).make_tensordict_primer()


def test_bad_input_names_the_argument():
    module = MagicCommModule(D, O, N, hidden_size=H)
    with pytest.raises(ValueError, match=r"obs must have shape \[\*batch, n_agents, 6\]"):
        module(fake_td(B, obs=torch.randn(B, N, D + 1)))
    with pytest.raises(ValueError, match="n_agents must be given"):
        MagicComm(D, O, share_params=False)
    with pytest.raises(ValueError, match="hidden_size must be a positive int"):
        MagicComm(D, O, hidden_size=0)


def test_comm_cost_adds_its_gradient_and_leaves_the_output_alone():
    """With a budget the output is the same and the gradient is the task's plus lambda times that
    of the mean edge probability (the same Gumbel draws: the noise is replayed by seed)."""
    obs = torch.randn(B, N, D)

    def run(**budget):
        torch.manual_seed(0)
        net = MagicComm(D, O, N, hidden_size=H, scheduler_encoder_heads=2, **budget).train()
        torch.manual_seed(1)
        out, _, _ = net(obs)
        return net, out

    plain, out0 = run()
    costly, out1 = run(comm_cost=0.7)
    assert torch.equal(out0, out1)
    params0, params1 = list(plain.parameters()), list(costly.parameters())
    g_task = torch.autograd.grad(out0.square().sum(), params0, allow_unused=True)
    g_both = torch.autograd.grad(out1.square().sum(), params1, allow_unused=True)
    # the cost's own gradient, from the probabilities of the same forward pass
    torch.manual_seed(1)
    h, _ = plain._core(obs, None)
    _, _, probs = plain.comm(h, return_probs=True)
    g_cost = torch.autograd.grad(0.7 * probs.mean(), params0, allow_unused=True)
    for a, b, c in zip(g_task, g_both, g_cost):
        want = (a if a is not None else 0) + (c if c is not None else 0)
        if b is None:
            assert a is None and c is None
        else:
            torch.testing.assert_close(b, torch.as_tensor(want).expand_as(b), atol=1e-6, rtol=1e-5)
    assert any(c is not None and c.abs().sum() > 0 for c in g_cost)


def test_target_density_steps_lambda_in_passes_with_gradient_only():
    torch.manual_seed(0)
    net = MagicComm(D, O, N, hidden_size=H, target_density=0.1, comm_cost_lr=1.0).train()
    lam0 = float(net.comm_lambda)
    with torch.no_grad():
        net(torch.randn(B, N, D))  # collection: no dual step
    assert float(net.comm_lambda) == lam0
    net(torch.randn(B, N, D))  # a loss pass, density ~0.5 > 0.1: lambda grows
    assert float(net.comm_lambda) > lam0 and 0 < net.last_edge_prob < 1
    # lambda is in the state dict: a fresh module continues from it
    fresh = MagicComm(D, O, N, hidden_size=H, target_density=0.1, comm_cost_lr=1.0)
    fresh.load_state_dict(net.state_dict())
    assert float(fresh.comm_lambda) == float(net.comm_lambda)
    with pytest.raises(ValueError, match="target_density"):
        MagicComm(D, O, N, target_density=2.0)
    with pytest.raises(ValueError, match="no round has a learned graph"):
        MagicComm(D, O, N, graphs=["complete", "complete"], comm_cost=0.1)


def test_reference_adjacency_gradient_is_passed_to_the_stack():
    torch.manual_seed(0)
    ref = MagicComm(D, O, N, hidden_size=H, adjacency_grad="reference")
    assert all(conv.adjacency_grad == "reference" for conv in ref.comm.convs)
    torch.manual_seed(0)
    eq8 = MagicComm(D, O, N, hidden_size=H)
    obs = torch.randn(B, N, D)
    torch.manual_seed(1)
    out_ref, _, _ = ref(obs, deterministic=True)
    torch.manual_seed(1)
    out_eq8, _, _ = eq8(obs, deterministic=True)
    torch.testing.assert_close(out_ref, out_eq8)  # same forward pass, other gradient
    with pytest.raises(ValueError, match="adjacency_grad"):
        MagicComm(D, O, N, adjacency_grad="original")
