import numpy as np
import pytest
import torch

from magicgnn.rl.rollout import Collector, replay

from .fakes import FakeEnv, TinyPolicy


def make(B=5, seed=0):
    torch.manual_seed(seed)
    env = FakeEnv(B, seed=seed)
    pol = TinyPolicy(env.obs_dim, env.num_actions)
    col = Collector(env, pol, action_seed=seed)
    col.reset(seed=seed)
    return env, pol, col


def test_batch_shapes_masks_and_episode_statistics():
    env, pol, col = make()
    batch = col.collect(12, tbptt=5, grad=True)
    T, B, N = 12, 5, 3
    assert batch.log_prob.shape == batch.value.shape == batch.rewards.shape == (T, B, N)
    assert batch.dones.shape == (T, B) and batch.env_steps == T * B
    assert batch.log_prob.requires_grad and batch.value.requires_grad
    # agent 2 is absent on odd episode steps; the stored mask is that of the acting step
    assert not batch.alive[:, :, 2].all() and batch.alive[:, :, :2].all()
    assert torch.all(batch.rewards[~batch.alive] == 0)
    # every finished episode is counted once, with its length between 3 and 7
    assert len(batch.episode_length) == int(batch.dones.sum())
    assert all(3 <= n <= 7 for n in batch.episode_length)
    assert batch.graph_edges.shape == (1,) and 0 < batch.graph_edges.item() <= batch.graph_pairs.item()


def test_recurrent_state_is_zeroed_where_an_episode_ended():
    env, pol, col = make(B=6)
    for _ in range(3):
        batch = col.collect(1, tbptt=10, grad=False)
        done = batch.dones[0]
        assert torch.all(col.state[0][done] == 0)
        if (~done).any():
            assert torch.any(col.state[0][~done] != 0)


def test_state_carries_over_between_batches_and_is_detached():
    env, pol, col = make()
    col.collect(4, tbptt=2, grad=True)
    assert not col.state[0].requires_grad
    before = col.state[0].clone()
    b2 = col.collect(3, tbptt=2, grad=False)
    assert torch.equal(b2.initial_state[0], before)


def test_replay_reproduces_the_collected_step_exactly():
    env, pol, col = make(B=4, seed=3)
    batch = col.collect(9, tbptt=4, grad=False)
    rng_after = torch.get_rng_state()
    lp, ent, val, floor = replay(pol, batch, tbptt=4)
    assert floor is None
    assert torch.equal(lp.detach(), batch.log_prob) and torch.equal(val.detach(), batch.value)
    assert lp.requires_grad
    assert torch.equal(torch.get_rng_state(), rng_after)  # the caller's RNG is untouched


def test_collection_is_deterministic_for_a_seed():
    outs = []
    for _ in range(2):
        env, pol, col = make(seed=7)
        b = col.collect(10, tbptt=5, grad=False)
        outs.append((b.actions, b.rewards, b.value))
    for a, b in zip(*outs):
        assert torch.equal(a, b)


def test_replay_is_exact_for_every_registered_policy_on_traffic_junction():
    from magicgnn import envs, policies

    for name in policies.available():
        env = envs.make("traffic_junction_easy", num_envs=3, seed=0)
        torch.manual_seed(0)
        pol = policies.make(name, env.obs_dim, env.num_actions, hidden_size=16)
        col = Collector(env, pol, action_seed=0)
        col.reset(seed=0)
        batch = col.collect(8, tbptt=3, grad=False)
        lp, _, val, _ = replay(pol, batch, tbptt=3)
        assert torch.equal(lp.detach(), batch.log_prob), name
        assert torch.equal(val.detach(), batch.value), name


def _replay_both_ways(name, env_name, env_opts, policy_opts, envs_=None):
    """Replay one recorded batch with the readout of all steps batched (``splits_readout``) and
    step by step; returns the batch, both results, their gradients and the readout calls."""
    from magicgnn import envs, policies

    env = envs.make(env_name, num_envs=4, seed=1, **env_opts)
    torch.manual_seed(0)
    pol = policies.make(name, env.obs_dim, env.num_actions, hidden_size=16, **policy_opts)
    col = Collector(env, pol, action_seed=0)
    col.reset(seed=1)
    col.collect(5, tbptt=3, grad=False)  # cars on the road, some arriving during the batch
    batch = col.collect(9, tbptt=4, grad=False, record_noise=True)
    calls, readout = [], pol.readout
    pol.readout = lambda h, alive: (calls.append(h.shape[0]), readout(h, alive))[1]
    results = {}
    for split in (True, False):
        pol.splits_readout = split
        pol.zero_grad()
        lp, ent, val, _ = replay(pol, batch, tbptt=4, envs=envs_)
        (lp.sum() + ent.sum() + val.square().sum()).backward()
        results[split] = (lp.detach(), ent.detach(), val.detach(),
                          [p.grad.clone() for p in pol.parameters() if p.grad is not None])
    return batch, results, calls


SPLIT_CASES = [
    ("magic", "traffic_junction_easy", {}, dict(graphs=["complete", "complete"])),
    ("magic", "predator_prey", dict(dim=5, n_predators=3, vision=1, max_steps=6),
     dict(graphs=["learned", "learned"], heads=[2, 1], gat_hidden_size=8)),
    ("gacomm", "traffic_junction_easy", {}, {}),
    ("no_comm", "traffic_junction_easy", {}, {}),
]


@pytest.mark.parametrize("name,env_name,env_opts,policy_opts", SPLIT_CASES)
@pytest.mark.parametrize("minibatch", [False, True])
def test_a_split_policy_replays_its_readout_of_all_steps_at_once(name, env_name, env_opts,
                                                                 policy_opts, minibatch):
    rows_ = torch.tensor([3, 0, 2]) if minibatch else None
    batch, results, calls = _replay_both_ways(name, env_name, env_opts, policy_opts, rows_)
    b = 3 if minibatch else 4
    # one readout over the 9 x b stacked steps, then 9 readouts of b (one per step)
    assert calls == [9 * b] + [b] * 9
    pick = (lambda x: x) if rows_ is None else (lambda x: x[:, rows_])
    (lp, ent, val, grads), (lp0, ent0, val0, grads0) = results[True], results[False]
    torch.testing.assert_close(lp, pick(batch.log_prob), rtol=0, atol=1e-5)
    torch.testing.assert_close(val, pick(batch.value), rtol=0, atol=1e-5)
    for x, y in ((lp, lp0), (ent, ent0), (val, val0)):
        torch.testing.assert_close(x, y, rtol=0, atol=1e-5)
    assert len(grads) == len(grads0)
    for g, g0 in zip(grads, grads0):
        torch.testing.assert_close(g, g0, rtol=1e-4, atol=1e-5)


def test_exploration_floor_penalises_only_actions_below_the_floor_and_pushes_them_up():
    from magicgnn.rl.rollout import act

    env, pol, col = make(B=8, seed=2)
    with torch.no_grad():  # a saturated policy: action 0 has almost all the probability
        pol.pi.bias.copy_(torch.tensor([12.0] + [0.0] * (env.num_actions - 1)))
    obs, state, alive = col.obs, col.state, col.alive
    p_min = 0.05
    torch.manual_seed(11)  # the fake policy draws noise (like a Gumbel scheduler): same draws
    res = act(pol, obs, state, alive, generator=torch.Generator().manual_seed(0), min_prob=p_min)
    torch.manual_seed(11)
    logp = torch.log_softmax(pol(obs, state, alive).logits, -1)
    expected = torch.relu(torch.log(torch.tensor(p_min)) - logp).square().sum(-1)
    assert torch.allclose(res.floor_penalty, expected) and torch.all(res.floor_penalty > 0)
    res.floor_penalty.sum().backward()
    # descending the penalty raises the starved actions' logits relative to action 0
    g = pol.pi.bias.grad
    assert torch.all(g[1:] < 0) and g[0] > 0
    # a uniform policy sits above the floor: no penalty
    pol.zero_grad()
    with torch.no_grad():
        pol.pi.weight.zero_()
        pol.pi.bias.zero_()
    flat = act(pol, obs, state, alive, generator=torch.Generator().manual_seed(0), min_prob=p_min)
    assert torch.all(flat.floor_penalty == 0)


def test_replay_reproduces_the_exploration_floor_of_the_batch():
    env, pol, col = make(B=4, seed=5)
    col.min_prob = 0.3
    batch = col.collect(6, tbptt=3, grad=False)
    assert batch.min_prob == 0.3 and batch.floor_penalty.shape == batch.log_prob.shape
    lp, _, _, floor = replay(pol, batch, tbptt=3)
    assert torch.allclose(lp.detach(), batch.log_prob) and torch.allclose(floor.detach(), batch.floor_penalty)


def test_graph_statistics_on_candidate_edges_equal_the_dense_ones():
    """graphs [R, E] on a candidate edge_index give the statistics of their dense [R, B, N, N]
    form (zeros off the edges), without making anything of size B N N."""
    from magicgnn.nn.candidate_graphs import radius_graph, to_dense
    from magicgnn.rl.evaluate import _EventSplit, self_pair_edges
    from magicgnn.rl.rollout import edge_prob_sums, edge_score_histogram, graph_edges
    torch.manual_seed(0)
    B, N, R = 4, 7, 2
    pos, alive = torch.rand(B, N, 2) * 2, torch.rand(B, N) < 0.8
    ei = radius_graph(pos, 0.9, alive, loop=True)
    probs = torch.rand(R, ei.shape[1]).requires_grad_(True)
    graphs = (probs > 0.5).float()
    dg, dp = to_dense(graphs, ei, B, N), to_dense(probs, ei, B, N)
    rows = torch.tensor([True, False, True, True])
    for got, want in [(graph_edges(graphs, alive, rows, ei), graph_edges(dg, alive, rows)),
                      (graph_edges(graphs, alive, edge_index=ei), graph_edges(dg, alive)),
                      (self_pair_edges(graphs, alive, rows, ei), self_pair_edges(dg, alive, rows))]:
        torch.testing.assert_close(got[0], want[0])
        assert float(got[1]) == float(want[1])
    (s_sum, s_und), (d_sum, d_und) = edge_prob_sums(probs, alive, ei), edge_prob_sums(dp, alive)
    torch.testing.assert_close(s_sum, d_sum)
    torch.testing.assert_close(s_und, d_und)
    g_s, = torch.autograd.grad(s_sum.sum(), probs)
    g_d, = torch.autograd.grad(d_sum.sum(), probs)
    torch.testing.assert_close(g_s, g_d)
    torch.testing.assert_close(edge_score_histogram(probs, alive, ei), edge_score_histogram(dp, alive))
    first = {"reached": np.array([[1], [0], [0], [1]]), "episode_done": np.zeros(B, bool)}
    then = {"reached": np.zeros((B, 1)), "episode_done": np.array([True, True, False, True])}
    sparse, dense = _EventSplit(B), _EventSplit(B)
    for split, g, e in ((sparse, graphs, ei), (dense, dg, None)):
        for info in (first, then):  # envs 0 and 3: one step before their event, one after
            split.step(g, alive, info, np.ones(B, bool), e)
    assert sparse.result() == dense.result() and sparse.episodes == 2
    assert sparse.total[1].sum() > 0  # edges counted after the event too
