"""SparseScheduler: the dense Scheduler's function on the complete candidate graph (values and
gradients), nothing across the candidate graph, and gradients through the sparse edges."""
import pytest
import torch

from magicgnn.nn import DiffGATConv, Scheduler
from magicgnn.nn.candidate_graphs import complete_graph, radius_graph
from magicgnn.nn.sparse_scheduler import SparseScheduler


def pair(directed, self_loops="keep", **kw):
    torch.manual_seed(0)
    dense = Scheduler(6, encoder_channels=8, encoder_heads=2, directed=directed,
                      self_loops=self_loops, **kw)
    sparse = SparseScheduler(6, encoder_channels=8, encoder_heads=2, directed=directed,
                             self_loops=self_loops, **kw)
    sparse.load_state_dict(dense.state_dict())
    return dense, sparse


@pytest.mark.parametrize("directed", [True, False])
@pytest.mark.parametrize("self_loops", ["keep", "remove"])
@pytest.mark.parametrize("use_encoder", [True, False])
def test_on_the_complete_graph_it_is_the_dense_scheduler(directed, self_loops, use_encoder):
    dense, sparse = pair(directed, self_loops, use_encoder=use_encoder)
    B, N = 3, 5
    x = torch.randn(B, N, 6)
    noise = -torch.log(-torch.log(torch.rand(B, N, N, 2)))
    e = complete_graph(B, N)
    b, j, i = e[0] // N, e[0] % N, e[1] % N
    xs = x.clone().reshape(B * N, 6).requires_grad_(True)
    xd = x.clone().requires_grad_(True)
    for training in (True, False):
        dense.train(training)
        sparse.train(training)
        adj, p = dense.forward_from_encoding(dense.encode(xd), noise=noise, return_probs=True)
        w, q = sparse(xs, e, noise=noise[b, i, j], return_probs=True)
        torch.testing.assert_close(w, adj[b, i, j], rtol=0, atol=0)
        torch.testing.assert_close(q, p[b, i, j], rtol=1e-5, atol=1e-6)
    c = torch.randn(e.shape[1])
    dense.train()
    sparse.train()
    adj, p = dense.forward_from_encoding(dense.encode(xd), noise=noise, return_probs=True)
    w, q = sparse(xs, e, noise=noise[b, i, j], return_probs=True)
    gd = torch.autograd.grad((adj[b, i, j] * c).sum() + p.sum(), [xd, *dense.parameters()])
    gs = torch.autograd.grad((w * c).sum() + q.sum(), [xs, *sparse.parameters()])
    torch.testing.assert_close(gs[0], gd[0].reshape(B * N, 6), rtol=1e-5, atol=1e-5)
    for a, b_ in zip(gs[1:], gd[1:]):
        torch.testing.assert_close(a, b_, rtol=1e-5, atol=1e-5)


def test_undirected_weights_are_symmetric_on_symmetric_candidates():
    _, sparse = pair(False)
    pos = torch.rand(2, 30, 2) * 3
    e = radius_graph(pos, 1.0)
    w = sparse(torch.randn(60, 6), e)
    dense = torch.zeros(60, 60)
    dense[e[1], e[0]] = w
    assert torch.equal(dense, dense.T)


def test_nothing_crosses_the_candidate_graph():
    """An agent's edge weights depend only on agents within two candidate hops: perturb an agent
    farther away and the weights into that agent do not change (encoder included)."""
    _, sparse = pair(True)
    sparse.eval()
    pos = torch.tensor([[[0.0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0]]])  # a chain
    e = radius_graph(pos, 1.0)
    x = torch.randn(6, 6)
    w = sparse(x, e)
    x2 = x.clone()
    x2[5] += 10.0  # agent 5 is 3+ hops from agent 0 and 1
    w2 = sparse(x2, e)
    near = (e[1] <= 1)  # edges into agents 0 and 1 read agents 0-2 (and 3 via the encoder)
    assert torch.equal(w[near], w2[near])
    assert not torch.equal(w, w2)  # and the agents near 5 do see it


def test_gradients_reach_every_parameter_through_the_sparse_edges():
    _, sparse = pair(True)
    sparse.train()
    pos = torch.rand(4, 40, 2) * 4
    e = radius_graph(pos, 1.0, loop=True)
    x = torch.randn(160, 6)
    conv = DiffGATConv(6, 4, heads=2)
    w = sparse(x, e)
    conv(x, e, w).square().sum().backward()  # a loss on what the graph carries only
    missing = [n for n, p in sparse.named_parameters() if p.grad is None or not bool((p.grad != 0).any())]
    assert not missing


def test_bad_input_is_named():
    _, sparse = pair(True)
    with pytest.raises(ValueError, match=r"x must have shape \[N, 6\]"):
        sparse(torch.randn(4, 5), torch.zeros(2, 0, dtype=torch.long))
    with pytest.raises(ValueError, match="edge_index must index nodes"):
        sparse(torch.randn(4, 6), torch.tensor([[0], [4]]))
    with pytest.raises(ValueError, match="edge_index must be a long tensor"):
        sparse(torch.randn(4, 6), torch.zeros(3, 2, dtype=torch.long))
