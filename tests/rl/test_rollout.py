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
    lp, ent, val = replay(pol, batch, tbptt=4)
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
        lp, _, val = replay(pol, batch, tbptt=3)
        assert torch.equal(lp.detach(), batch.log_prob), name
        assert torch.equal(val.detach(), batch.value), name
