"""CommStack(form="sparse") on a candidate graph: the dense function on the complete candidate
graph, nothing across a sparse one (the scheduler's encoder included), gradients through the
candidate edges."""
import pytest
import torch

from magicgnn.nn import CommStack, complete_graph, radius_graph

torch.set_num_threads(1)


def dense_of(weights, edge_index, B, N):
    """Edge weights [L, E] scattered into dense graphs [L, B, N, N] (row = receiver)."""
    src, dst = edge_index
    out = weights.new_zeros(weights.size(0), B * N * N)
    out[:, dst * N + src % N] = weights
    return out.view(-1, B, N, N)


def stacks(**kw):
    torch.manual_seed(0)
    dense = CommStack(12, 6, hidden_channels=4, heads=(3, 1), scheduler_encoder_heads=2, **kw)
    sparse = CommStack(12, 6, hidden_channels=4, heads=(3, 1), scheduler_encoder_heads=2,
                       form="sparse", **kw)
    sparse.load_state_dict(dense.state_dict(), strict=True)
    return dense.double().eval(), sparse.double().eval()  # float64: summation order aside


@pytest.mark.parametrize("graphs", [("learned", "learned"), ("learned", "shared"),
                                    ("complete", "complete")])
@pytest.mark.parametrize("directed", [True, False])
def test_complete_candidates_equal_dense(graphs, directed):
    dense, sparse = stacks(graphs=graphs, directed=directed)
    B, N = 3, 5
    x = torch.randn(B, N, 12, dtype=torch.float64)
    mask = torch.rand(B, N) < 0.75
    mask[:, 0] = True
    ei = complete_graph(B, N, alive=mask, loop=True)
    xd, xs = x.clone().requires_grad_(), x.clone().requires_grad_()
    a, ga = dense(xd, mask)
    b, wb = sparse(xs, mask, edge_index=ei)
    assert wb.shape == (2, ei.size(1))
    assert torch.allclose(a, b, atol=1e-5)
    assert torch.equal(ga, dense_of(wb, ei, B, N))
    (a.square().sum() + ga.sum()).backward()
    (b.square().sum() + wb.sum()).backward()
    assert torch.allclose(xd.grad, xs.grad, atol=1e-5)
    for (name, p), q in zip(dense.named_parameters(), sparse.parameters()):
        assert (p.grad is None) == (q.grad is None), name
        if p.grad is not None:
            assert torch.allclose(p.grad, q.grad, atol=1e-5), name


def test_probs_equal_dense_on_complete_candidates():
    dense, sparse = stacks()
    x = torch.randn(2, 4, 12, dtype=torch.float64)
    ei = complete_graph(2, 4, loop=True)
    _, _, pd = dense(x, return_probs=True)
    _, _, ps = sparse(x, edge_index=ei, return_probs=True)
    assert torch.allclose(pd, dense_of(ps, ei, 2, 4), atol=1e-6)


def line(N, B=1):
    """Agents on a line at unit spacing: the radius-1 graph is a chain."""
    pos = torch.zeros(B, N, 2)
    pos[..., 0] = torch.arange(N, dtype=torch.float32)
    return pos


@pytest.mark.parametrize("rounds", [1, 2, 3])
def test_nothing_crosses_the_candidate_graph(rounds):
    """An agent's output depends only on agents within rounds + 1 candidate hops (one hop more
    than the processors: the scheduler's encoder reads the neighbours of both ends of an edge);
    a complete dense stack, the control, changes everyone."""
    torch.manual_seed(1)
    N = 10
    stack = CommStack(8, 4, rounds=rounds, hidden_channels=4, heads=2,
                      scheduler_encoder_heads=2, form="sparse").train()
    ei = radius_graph(line(N), 1.0, loop=True)
    x = torch.randn(1, N, 8)
    x2 = x.clone()
    x2[0, N - 1] += 5.0  # perturb the last agent of the chain

    def run(inp):
        torch.manual_seed(2)  # the same Gumbel draws for both inputs
        return stack(inp, edge_index=ei)[0]

    changed = (run(x2) - run(x)).abs().amax(-1)[0] > 1e-7
    hops = (N - 1) - torch.arange(N)  # distance to the perturbed agent
    assert not changed[hops > rounds + 1].any()
    assert changed[hops <= rounds + 1].any()
    control = CommStack(8, 4, rounds=rounds, hidden_channels=4, heads=2,
                        scheduler_encoder_heads=2, graphs=("complete",) * rounds).eval()
    assert ((control(x2)[0] - control(x)[0]).abs().amax(-1)[0] > 1e-7).all()


def test_scheduler_sees_only_candidates():
    """The learned edge weights themselves: an edge's weight depends only on agents within one
    hop of either end (the encoder), not on agents further away."""
    torch.manual_seed(3)
    N = 8
    stack = CommStack(8, 4, rounds=1, heads=1, scheduler_encoder_heads=2, form="sparse")
    ei = radius_graph(line(N), 1.0, loop=True)
    x = torch.randn(1, N, 8)
    x2 = x.clone()
    x2[0, N - 1] += 5.0
    _, _, p1 = stack.eval()(x, edge_index=ei, return_probs=True)
    _, _, p2 = stack(x2, edge_index=ei, return_probs=True)
    moved = (p1 - p2).abs()[0] > 1e-7
    far = (ei.min(0).values < N - 3)  # both ends more than one hop from agent N - 1
    assert not moved[far].any() and moved[~far].any()


def test_gradients_reach_every_scheduler_parameter_through_candidate_edges():
    torch.manual_seed(4)
    stack = CommStack(8, 4, hidden_channels=4, heads=(2, 1), scheduler_encoder_heads=2,
                      form="sparse").train()
    pos = torch.rand(2, 12, 2) * 3
    alive = torch.rand(2, 12) < 0.8
    ei = radius_graph(pos, 1.2, alive=alive, loop=True)
    out, w = stack(torch.randn(2, 12, 8), alive, edge_index=ei)
    assert torch.all((w == 0) | (w == 1))
    out.square().sum().backward()
    for name, p in stack.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_masked_agents_and_dropped_edges():
    stack = CommStack(8, 4, graphs=("complete", "complete"), form="sparse").eval()
    ei = complete_graph(1, 6, loop=True)  # built without the mask: the stack drops the edges
    mask = torch.tensor([[True, True, False, True, True, True]])
    x = torch.randn(1, 6, 8)
    out, w = stack(x, mask, edge_index=ei)
    touches = (ei == 2).any(0)
    assert torch.equal(w[:, touches], torch.zeros(2, int(touches.sum())))
    assert (w[:, ~touches] == 1).all()
    assert torch.equal(out[0, 2], torch.zeros(4))
    x2 = x.clone()
    x2[0, 2] += 10.0  # an absent agent's input changes nothing
    assert torch.allclose(stack(x2, mask, edge_index=ei)[0], out)


def test_fixed_graph_and_sender_gate_on_candidates():
    ring = torch.roll(torch.eye(5), 1, dims=1)  # agent i hears agent i + 1
    stack = CommStack(8, 4, graphs=(ring, "complete"), form="sparse").eval()
    ei = complete_graph(2, 5, loop=True)
    gate = torch.ones(2, 5)
    gate[1, 3] = 0.0  # agent 3 of env 1 does not send
    _, w = stack(torch.randn(2, 5, 8), edge_index=ei, sender_gate=gate)
    g = dense_of(w, ei, 2, 5)
    assert torch.equal(g[0], ring.expand(2, 5, 5))  # a fixed graph is left as given
    assert torch.equal(g[1, 1, :, 3], torch.zeros(5)) and g[1, 0, :, 3].sum() == 5
    assert g[1, 1].sum() == 20


def test_bad_candidate_inputs():
    x = torch.randn(2, 3, 8)
    dense = CommStack(8, 4)
    with pytest.raises(ValueError, match="form='sparse'"):
        dense(x, edge_index=torch.zeros(2, 1, dtype=torch.long))
    sparse = CommStack(8, 4, form="sparse")
    with pytest.raises(ValueError, match=r"edge_index must be a long tensor of shape \[2, E\]"):
        sparse(x, edge_index=torch.zeros(3, 1, dtype=torch.long))
    with pytest.raises(ValueError, match=r"edge_index must index the B \* N = 6"):
        sparse(x, edge_index=torch.tensor([[0], [6]]))
    fixed = CommStack(8, 4, graphs=(torch.eye(4), "complete"), form="sparse")
    with pytest.raises(ValueError, match=r"N = 4 agents"):
        fixed(x, edge_index=torch.tensor([[0], [1]]))
