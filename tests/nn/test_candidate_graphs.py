"""The candidate-graph builders against brute force on the full distance matrix."""
import pytest
import torch
from hypothesis import given, settings, strategies as st

from magicgnn.nn.candidate_graphs import complete_graph, knn_graph, radius_graph


def brute_radius(pos, r, alive, loop):
    B, N, _ = pos.shape
    d2 = ((pos.unsqueeze(2) - pos.unsqueeze(1)) ** 2).sum(-1)  # [B, N(i), N(j)]
    ok = (d2 <= r * r) & alive.unsqueeze(-1) & alive.unsqueeze(-2)
    if not loop:
        ok &= ~torch.eye(N, dtype=torch.bool)
    b, i, j = ok.nonzero(as_tuple=True)
    return torch.stack([b * N + j, b * N + i])


def brute_knn(pos, k, alive, loop):
    B, N, _ = pos.shape
    send, recv = [], []
    for b in range(B):
        for i in range(N):
            if not alive[b, i]:
                continue
            cands = [j for j in range(N) if alive[b, j] and (loop or j != i)]
            d = [(float(((pos[b, i] - pos[b, j]) ** 2).sum()), j) for j in cands]
            for _, j in sorted(d)[:k]:
                send.append(b * N + j)
                recv.append(b * N + i)
    e = torch.tensor([send, recv], dtype=torch.long).reshape(2, -1)
    order = torch.argsort(e[1] * B * N + e[0])
    return e[:, order]


@settings(max_examples=40, deadline=None)
@given(B=st.integers(1, 3), N=st.integers(1, 30), D=st.integers(1, 3),
       r=st.floats(0.05, 3.0), loop=st.booleans(), seed=st.integers(0, 2**16), p_alive=st.floats(0.3, 1.0))
def test_radius_graph_equals_brute_force(B, N, D, r, loop, seed, p_alive):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(B, N, D, generator=g) * 4 - 2
    alive = torch.rand(B, N, generator=g) < p_alive
    assert torch.equal(radius_graph(pos, r, alive, loop=loop), brute_radius(pos, r, alive, loop))


def test_radius_graph_on_a_grid_includes_the_boundary_and_no_other_env():
    pos = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.5, 0.0]], [[0.0, 0.0], [0.0, 1.0], [9.0, 9.0]]])
    e = radius_graph(pos, 1.0)  # distance exactly r is in
    assert e.tolist() == [[1, 0, 4, 3], [0, 1, 3, 4]]
    assert radius_graph(pos, 1.0, loop=True).shape[1] == 4 + 6


@settings(max_examples=30, deadline=None)
@given(B=st.integers(1, 3), N=st.integers(1, 20), k=st.integers(1, 6), loop=st.booleans(),
       seed=st.integers(0, 2**16), block=st.integers(1, 7))
def test_knn_graph_equals_brute_force(B, N, k, loop, seed, block):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(B, N, 2, generator=g)
    alive = torch.rand(B, N, generator=g) < 0.8
    assert torch.equal(knn_graph(pos, k, alive, loop=loop, block=block), brute_knn(pos, k, alive, loop))


def test_complete_graph_is_every_alive_pair():
    alive = torch.tensor([[True, False, True]])
    assert complete_graph(1, 3, alive).tolist() == [[0, 2, 0, 2], [0, 0, 2, 2]]
    assert complete_graph(1, 3, alive, loop=False).tolist() == [[2, 0], [0, 2]]
    assert complete_graph(2, 2).shape == (2, 8)


def test_builders_scale_linearly_in_memory_and_check_their_input():
    # 10,000 agents with ~8 neighbours each: no N^2 tensor (that alone would be 400 MB)
    N = 10_000
    pos = torch.rand(1, N, 2) * (N * 3.1416 / 8) ** 0.5
    e = radius_graph(pos, 1.0)
    assert 6 < e.shape[1] / N < 10
    with pytest.raises(ValueError, match="r must be a positive"):
        radius_graph(pos, 0.0)
    with pytest.raises(ValueError, match="k must be an int"):
        knn_graph(pos, 0)
    with pytest.raises(ValueError, match=r"pos must have shape \[B, N, D\]"):
        radius_graph(pos[0], 1.0)
    with pytest.raises(ValueError, match="floating-point"):
        radius_graph(pos.long(), 1.0)
