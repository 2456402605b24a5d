"""Attention pruning (CommStack.prune_topk / prune_attention, MAGIC's attention_topk /
attention_prune): the edges kept are those the receiver attends to most, and the round runs
on exactly the pruned graph."""
import pytest
import torch

from magicgnn import policies
from magicgnn.nn import CommStack

torch.set_num_threads(1)


def stack(**kw):
    torch.manual_seed(0)
    return CommStack(8, 6, rounds=1, heads=2, scheduler_encoder_heads=2, **kw).eval()


@pytest.mark.parametrize("k", [1, 2, 4])
def test_topk_keeps_each_receivers_most_attended_senders(k):
    s = stack(graphs=("complete",))
    x = torch.randn(3, 6, 8)
    alpha = s.convs[0].attention_weights(x, torch.ones(3, 6, 6)).amax(-1)  # [B, i, j]
    s.prune_topk = k
    out, graphs = s(x)
    g = graphs[0]
    assert torch.equal(g.sum(-1), torch.full((3, 6), float(k)))
    top = alpha.topk(k, dim=-1).indices
    assert torch.equal(torch.zeros_like(g).scatter_(-1, top, 1.0), g)
    # the round ran on exactly the pruned graph (its attention renormalised over the kept edges)
    assert torch.allclose(out, s.convs[0](x, g), atol=1e-6)


def test_threshold_drops_the_edges_below_it_in_every_head():
    s = stack()
    x = torch.randn(2, 5, 8)
    s.prune_attention = 0.25
    out, graphs = s(x)
    s.prune_attention = 0.0
    _, full = s(x)
    alpha = s.convs[0].attention_weights(x, full[0]).amax(-1)
    assert torch.equal(graphs[0], full[0] * (alpha >= 0.25))
    assert 0 < graphs[0].sum() < full[0].sum()
    assert torch.allclose(out, s.convs[0](x, graphs[0]), atol=1e-6)


def test_pruning_is_refused_in_the_sparse_form():
    s = CommStack(8, 6, rounds=1, heads=1, form="sparse")
    s.prune_topk = 1
    with pytest.raises(ValueError, match="form='dense'"):
        s(torch.randn(1, 3, 8))


def test_magic_options():
    p = policies.make("magic", 6, 5, hidden_size=16, attention_topk=2)
    assert p.comm.prune_topk == 2 and "attention_topk=2" in repr(p)
    out = p(torch.randn(2, 5, 6), p.initial_state(2, 5))
    assert torch.all(out.graphs.sum(-1) <= 2)
    for bad, match in ((dict(attention_topk=-1), "attention_topk"),
                       (dict(attention_topk=1.5), "attention_topk"),
                       (dict(attention_prune=1.0), "attention_prune"),
                       (dict(attention_topk=1, candidate_graph="radius:1"), "candidate_graph")):
        with pytest.raises(ValueError, match=match):
            policies.make("magic", 6, 5, hidden_size=16, **bad)
