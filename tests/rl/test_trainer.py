import csv
import os

import pytest
import torch

from magicgnn.rl.checkpoint import load_checkpoint, save_checkpoint
from magicgnn.rl.config import TrainConfig
from magicgnn.rl.trainer import Trainer
from magicgnn.runs import train_run

from .fakes import FakeEnv, FakeEnvWithRNG, TinyPolicy

torch.set_num_threads(1)


def cfg(**kw):
    base = dict(num_envs=4, rollout_steps=6, tbptt=3, total_steps=4 * 6 * 4, progress=False,
                tensorboard=False, checkpoint_every=0, lr=1e-2)
    return TrainConfig.for_algo(kw.pop("algo", "paper"), **{**base, **kw})


def trainer(config, run_dir=None, env_cls=FakeEnv):
    torch.manual_seed(config.seed)
    env = env_cls(config.num_envs, seed=config.seed)
    return Trainer(env, TinyPolicy(env.obs_dim, env.num_actions), config, log_dir=run_dir)


def params(t):
    return torch.cat([p.detach().reshape(-1) for p in t.policy.parameters()])


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        return [{k: v for k, v in r.items() if not k.startswith("perf/") and k != "wall_time"}
                for r in csv.DictReader(f)]


@pytest.mark.parametrize("algo", ["paper", "a2c", "ppo"])
def test_same_seed_same_run_other_seed_other_run(algo):
    a, b, c = trainer(cfg(algo=algo)), trainer(cfg(algo=algo)), trainer(cfg(algo=algo, seed=1))
    for t in (a, b, c):
        out = t.train()
        assert all(torch.isfinite(torch.tensor(v)) for k, v in out.items() if k.startswith("losses/"))
    assert torch.equal(params(a), params(b))
    assert not torch.equal(params(a), params(c))


def test_every_update_changes_the_parameters():
    # regression: the original multi-process trainer silently stopped applying gradients after
    # the first update on PyTorch >= 2 (stale gradient references after zero_grad(set_to_none))
    t = trainer(cfg())
    t._seed_everything()
    t.collector.reset(seed=t.seed)
    last = params(t)
    for _ in range(4):
        t.train_one_update()
        now = params(t)
        assert not torch.equal(now, last)
        last = now


@pytest.mark.parametrize("env_cls", [FakeEnv, FakeEnvWithRNG])
@pytest.mark.parametrize("algo", ["paper", "ppo"])
def test_resumed_run_equals_uninterrupted_run(tmp_path, env_cls, algo):
    straight = trainer(cfg(algo=algo, checkpoint_every=2, total_steps=4 * 6 * 4), str(tmp_path / "a"), env_cls)
    straight.train()
    first = trainer(cfg(algo=algo, checkpoint_every=2, total_steps=4 * 6 * 2), str(tmp_path / "b"), env_cls)
    first.train()
    resumed = trainer(cfg(algo=algo, checkpoint_every=2, total_steps=4 * 6 * 4), str(tmp_path / "b"), env_cls)
    resumed.train(resume=True)
    assert resumed.update == straight.update == 4
    assert torch.equal(params(resumed), params(straight))
    assert rows(tmp_path / "a") == rows(tmp_path / "b")  # the log reads like one run
    if env_cls is FakeEnvWithRNG:
        assert "env_rng" in load_checkpoint(tmp_path / "b" / "checkpoint.pt")["ranks"][0]


def test_resume_on_predator_prey_with_magic(tmp_path):
    common = dict(env="predator_prey", policy="magic",
                  env_options=dict(dim=5, n_predators=2, vision=1, max_steps=10),
                  policy_options=dict(hidden_size=16))
    c = lambda n: cfg(num_envs=4, rollout_steps=5, total_steps=4 * 5 * n, checkpoint_every=2)
    train_run(**common, config=c(4), run_dir=str(tmp_path / "a"))
    train_run(**common, config=c(2), run_dir=str(tmp_path / "b"))
    train_run(**common, config=c(4), run_dir=str(tmp_path / "b"), resume=True)
    pa = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    pb = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert pa["update"] == pb["update"] == 4
    for k in pa["model"]:
        assert torch.equal(pa["model"][k], pb["model"][k]), k
    assert pa["global_step"] == 80 and pa["config"]["num_envs"] == 4


def test_checkpoint_contents_and_logs(tmp_path):
    t = trainer(cfg(tensorboard=True), str(tmp_path))
    t.train()
    ck = load_checkpoint(tmp_path / "checkpoint.pt")  # weights_only=True
    assert {"model", "optimizer", "ranks", "config", "update", "global_step"} <= set(ck)
    assert {"rng", "action_generator"} <= set(ck["ranks"][0])
    assert ck["config"]["algo"] == "paper" and ck["update"] == 4
    header = open(tmp_path / "metrics.csv").readline().strip().split(",")
    for name in ("charts/success", "charts/steps_taken", "charts/episodic_return", "losses/value_loss",
                 "losses/policy_loss", "losses/entropy", "comm/density_round0", "perf/env_steps_per_s"):
        assert name in header
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(tmp_path / "tb"))


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, {"x": torch.ones(3)})

    def torn_save(obj, f):
        f.write(b"partial garbage")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", torn_save)
    with pytest.raises(OSError):
        save_checkpoint(path, {"x": torch.zeros(3)})
    assert torch.equal(load_checkpoint(path)["x"], torch.ones(3))
    assert os.listdir(tmp_path) == ["ck.pt"]


def test_team_return_agent_step_normaliser_and_gradient_clip_do_what_they_say():
    t = trainer(cfg(team_return=True, loss_normalizer="agent_steps", max_grad_norm=0.01))
    t._seed_everything()
    t.collector.reset(seed=t.seed)
    batch = t.collector.collect(6, tbptt=3, grad=True)
    adv, returns = t._advantages(batch)
    m = batch.alive
    assert m.any() and not m.all()  # some agents absent: the mean must skip them
    # every alive agent of an env-step gets that step's mean return over its alive agents
    # (the paper's Monte-Carlo path: A = R_team - V_i)
    lo = torch.where(m, returns, torch.full_like(returns, float("inf"))).amin(-1)
    hi = torch.where(m, returns, torch.full_like(returns, -float("inf"))).amax(-1)
    some = m.any(-1)
    torch.testing.assert_close(lo[some], hi[some])
    assert t._normalizer(batch.alive, batch.env_steps) == float(m.sum())  # alive agent-steps
    norms = []
    step = t.optimizer.step

    def spy():  # the gradient the optimiser sees is clipped to max_grad_norm
        grads = [p.grad.reshape(-1) for p in t.policy.parameters() if p.grad is not None]
        norms.append(float(torch.linalg.vector_norm(torch.cat(grads))))
        return step()

    t.optimizer.step = spy
    out = t.train_one_update()
    assert out["losses/grad_norm"] > 0.01  # the norm before clipping, as logged
    assert norms and norms[-1] <= 0.01 + 1e-6


def test_env_batch_must_match_config():
    env = FakeEnv(3)
    with pytest.raises(ValueError, match="env"):
        Trainer(env, TinyPolicy(4, 2), cfg(num_envs=4))


def test_time_limit_stops_with_a_checkpoint_and_a_resumed_run_past_it_stops_at_once(tmp_path):
    t = trainer(cfg(time_limit_s=1e-9), str(tmp_path))
    out = t.train()
    assert out["stopped_by"] == "time_limit" and not out["interrupted"] and t.update == 1
    assert load_checkpoint(tmp_path / "checkpoint.pt")["update"] == 1
    again = trainer(cfg(time_limit_s=1e-9), str(tmp_path))
    again.train(resume=True)
    assert again.update == 1
    longer = trainer(cfg(), str(tmp_path))
    assert longer.train(resume=True)["stopped_by"] is None and longer.update == 4


def test_entropy_coef_decay_reaches_the_loss():
    # decay over exactly one update's env steps: the first update uses the full bonus, the
    # later ones none, so runs with and without decay agree after update 1 and differ after 2
    def two_updates(**kw):
        t = trainer(cfg(entropy_coef=5.0, **kw))
        t._seed_everything()  # (the global RNG: one trainer at a time)
        t.collector.reset(seed=t.seed)
        m1 = t.train_one_update()
        p1 = params(t)
        return m1, p1, t.train_one_update(), params(t)

    d1, dp1, d2, dp2 = two_updates(entropy_coef_decay_steps=24)
    c1, cp1, _, cp2 = two_updates()
    assert d1["charts/entropy_coef"] == 5.0 and d2["charts/entropy_coef"] == 0.0
    assert "charts/entropy_coef" not in c1
    assert torch.equal(dp1, cp1) and not torch.equal(dp2, cp2)


def test_lr_decay_reaches_the_optimizer():
    # decay over two updates' env steps: update 1 at the full lr, update 2 at half, update 3 at 0
    # (the parameters stop moving); without decay they keep moving
    def three_updates(**kw):
        t = trainer(cfg(**kw))
        t._seed_everything()
        t.collector.reset(seed=t.seed)
        ms, ps = [], []
        for _ in range(3):
            ms.append(t.train_one_update())
            ps.append(params(t))
        return ms, ps

    ms, ps = three_updates(lr_decay_steps=48)
    lr = cfg().lr
    assert [m["charts/lr"] for m in ms] == [lr, lr / 2, 0.0]
    assert not torch.equal(ps[0], ps[1]) and torch.equal(ps[1], ps[2])
    cms, cps = three_updates()
    assert "charts/lr" not in cms[0] and torch.equal(ps[0], cps[0]) and not torch.equal(cps[1], cps[2])
