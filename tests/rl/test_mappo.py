"""The MAPPO recipe: minibatch replay with the recorded Gumbel noise, value normalisation,
value clipping, exact resume, and a small Predator-Prey that it learns."""
import pytest
import torch

from magicgnn import envs, policies
from magicgnn.nn.noise_tape import NoiseTape, select_rows
from magicgnn.nn import sample_gumbel
from magicgnn.rl import losses as L
from magicgnn.rl.config import TrainConfig
from magicgnn.rl.rollout import Collector, replay
from magicgnn.rl.value_norm import ValueNormalizer

from .test_trainer import cfg, params, rows, trainer

torch.set_num_threads(1)

LEARNED = dict(hidden_size=16, graphs=["learned", "learned"], heads=[2, 1], gat_hidden_size=8)


def _collect(policy_name, options, B=6, T=7, seed=0):
    env = envs.make("predator_prey", num_envs=B, seed=seed, dim=5, n_predators=3, vision=1,
                    max_steps=6)
    torch.manual_seed(seed)
    pol = policies.make(policy_name, env.obs_dim, env.num_actions, **options)
    col = Collector(env, pol, action_seed=seed)
    col.reset(seed=seed)
    return pol, col.collect(T, tbptt=3, grad=False, record_noise=True)


@pytest.mark.parametrize("name,options", [("magic", LEARNED), ("magic", dict(LEARNED, send_gate=True)),
                                          ("gacomm", dict(hidden_size=16)),
                                          ("ic3net", dict(hidden_size=16))])
def test_a_minibatch_of_environments_replays_its_rows_of_the_collection(name, options):
    pol, batch = _collect(name, options)
    rows_ = torch.tensor([4, 1, 2])
    lp, ent, val, _ = replay(pol, batch, tbptt=3, envs=rows_)
    assert lp.shape == (7, 3, 3) and lp.requires_grad
    torch.testing.assert_close(lp.detach(), batch.log_prob[:, rows_], rtol=0, atol=1e-5)
    torch.testing.assert_close(val.detach(), batch.value[:, rows_], rtol=0, atol=1e-5)


def test_without_the_recorded_noise_a_learned_graph_replays_differently():
    # the check above can fail: fresh Gumbel noise gives other graphs, so other log-probs
    pol, batch = _collect("magic", LEARNED)
    assert sum(len(d) for d in batch.noise) == 2 * 7  # two learned rounds per step
    batch.noise = [[sample_gumbel(d.shape, d) for d in step] for step in batch.noise]
    lp, _, _, _ = replay(pol, batch, tbptt=3, envs=torch.arange(6))
    assert not torch.allclose(lp.detach(), batch.log_prob, atol=1e-3)


def test_noise_tape_refuses_a_different_computation():
    with NoiseTape() as tape:
        sample_gumbel((2, 3), torch.zeros(1))
    with pytest.raises(RuntimeError, match="shape"):
        with NoiseTape.playback(tape.draws):
            sample_gumbel((2, 4), torch.zeros(1))
    with pytest.raises(RuntimeError, match="used 0 of the 1"):
        with NoiseTape.playback(tape.draws):
            pass
    with pytest.raises(ValueError, match="record_noise"):
        replay(*_collect_plain())


def _collect_plain():
    env = envs.make("predator_prey", num_envs=2, seed=0, dim=5, n_predators=2, vision=1)
    pol = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=8)
    col = Collector(env, pol)
    col.reset(seed=0)
    return pol, col.collect(3, tbptt=3, grad=False), 3, torch.tensor([0])


def test_value_normalizer_tracks_the_debiased_mean_and_variance():
    vn = ValueNormalizer(beta=0.9)
    assert vn.mean_std() == (0.0, 1.0)
    a = torch.tensor([[1.0, 3.0, 100.0]])
    mask = torch.tensor([[True, True, False]])  # the dead agent's entry is ignored
    vn.update(a, mask)
    assert vn.mean_std() == pytest.approx((2.0, 1.0))
    vn.update(torch.tensor([[6.0, 6.0, 0.0]]), mask)
    # m1 = .9*.1*2 + .1*6, d = .9*.1 + .1: mu = (0.18 + 0.6) / 0.19
    mu = (0.18 + 0.6) / 0.19
    m2 = (0.9 * 0.1 * 5.0 + 0.1 * 36.0) / 0.19
    assert vn.mean_std() == pytest.approx((mu, (m2 - mu * mu) ** 0.5))
    x = torch.randn(4)
    torch.testing.assert_close(vn.denormalize(vn.normalize(x)), x)
    other = ValueNormalizer(beta=0.9)
    other.load_state_dict(vn.state_dict())
    assert other.mean_std() == vn.mean_std()
    with pytest.raises(ValueError, match="beta"):
        ValueNormalizer(beta=0.5).load_state_dict(vn.state_dict())


def test_value_clip_stops_the_gradient_where_the_clipped_error_is_larger():
    old = torch.zeros(1, 1, 2)
    value = torch.tensor([[[0.5, 0.1]]], requires_grad=True)
    target = torch.tensor([[[1.0, 1.0]]])
    z = torch.zeros(1, 1, 2)
    mask = torch.ones(1, 1, 2, dtype=torch.bool)
    terms = L.policy_gradient_loss(z, value, z, z, target, mask, 1.0, 1.0, 0.0,
                                   old_log_prob=z, old_value=old, value_clip=0.2)
    terms.loss.backward()
    # entry 0: V moved 0.5 > clip, clipped error (0.2-1)^2 = .64 > (0.5-1)^2: no gradient;
    # entry 1: inside the clip, the plain error's gradient 2 (V - R)
    torch.testing.assert_close(value.grad, torch.tensor([[[0.0, 2 * (0.1 - 1.0)]]]))
    with pytest.raises(ValueError, match="together"):
        L.policy_gradient_loss(z, value, z, z, target, mask, 1.0, 1.0, 0.0, value_clip=0.2)


def test_mappo_settings_and_their_checks():
    c = TrainConfig.for_algo("mappo")
    assert (c.value_norm, c.value_clip, c.num_minibatches, c.gae_lambda) == (True, 0.2, 2, 0.95)
    assert (c.num_envs, c.rollout_steps, c.ppo_epochs) == (64, 20, 10)
    assert TrainConfig().algo == "paper" and not TrainConfig().value_norm  # paper unchanged
    with pytest.raises(ValueError, match="num_minibatches"):
        TrainConfig(num_minibatches=2)  # the paper's single gradient step
    with pytest.raises(ValueError, match="value_clip"):
        TrainConfig.for_algo("a2c", value_clip=0.2)
    with pytest.raises(ValueError, match="num_minibatches"):
        TrainConfig.for_algo("mappo", num_envs=4, num_minibatches=5)
    with pytest.raises(ValueError, match="value_norm_beta"):
        TrainConfig.for_algo("mappo", value_norm_beta=1.0)


def test_mappo_resumed_run_equals_uninterrupted_run(tmp_path):
    kw = dict(algo="mappo", checkpoint_every=2, num_minibatches=2)
    straight = trainer(cfg(**kw, total_steps=4 * 6 * 4), str(tmp_path / "a"))
    straight.train()
    trainer(cfg(**kw, total_steps=4 * 6 * 2), str(tmp_path / "b")).train()
    resumed = trainer(cfg(**kw, total_steps=4 * 6 * 4), str(tmp_path / "b"))
    resumed.train(resume=True)
    assert torch.equal(params(resumed), params(straight))
    assert resumed.value_norm.state_dict() == straight.value_norm.state_dict()
    assert straight.value_norm.ready
    assert rows(tmp_path / "a") == rows(tmp_path / "b")


def test_minibatches_split_the_environments_and_each_takes_a_step():
    t = trainer(cfg(algo="mappo", num_minibatches=2, ppo_epochs=3))
    t._seed_everything()
    t.collector.reset(seed=t.seed)
    steps = []
    orig = t._step_optimizer
    t._step_optimizer = lambda loss: steps.append(1) or orig(loss)
    splits = [t._minibatches(4, e) for e in range(3)]
    for parts in splits:
        assert sorted(torch.cat(parts).tolist()) == [0, 1, 2, 3] and len(parts) == 2
    assert len({tuple(torch.cat(p).tolist()) for p in splits}) > 1  # a fresh split per pass
    m = t.train_one_update()
    assert len(steps) == 3 * 2
    assert "charts/value_norm_std" in m and "losses/approx_kl" in m


def test_select_rows_takes_each_environments_edges_in_order():
    N = 3
    nodes = torch.tensor([0, 0, 2, 4, 5, 5, 9, 10])  # receivers b N + i: envs 0 0 0 1 1 1 3 3
    draw = torch.arange(8.0).unsqueeze(-1).expand(8, 2)
    got = select_rows(draw, nodes, torch.tensor([3, 0, 2]), num_agents=N)  # env 2 has no edges
    want = torch.cat([draw[nodes // N == e] for e in (3, 0, 2)])
    assert torch.equal(got, want) and got[:, 0].tolist() == [6, 7, 0, 1, 2]
    assert torch.equal(select_rows(draw, None, torch.tensor([1]), N), draw[1:2])  # batch-first
    with pytest.raises(ValueError, match="nondecreasing"):
        select_rows(draw, nodes.flip(0), torch.tensor([0]), N)
