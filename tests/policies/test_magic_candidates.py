"""MAGIC(candidate_graph=...): the candidate graph built from positions at every step bounds the
communication; the trainer, replay and eval carry ``info["positions"]`` to it."""
import json
import subprocess
import sys

import pytest
import torch

from magicgnn import envs, policies
from magicgnn.nn import CandidateGraph
from magicgnn.nn.candidate_graphs import to_dense
from magicgnn.rl.rollout import Collector, replay

torch.set_num_threads(1)


def make(candidate_graph=None, obs_dim=6, seed=0, **kw):
    torch.manual_seed(seed)
    return policies.make("magic", obs_dim, 4, hidden_size=16, gat_hidden_size=4,
                         candidate_graph=candidate_graph, **kw)


def step(pol, obs, alive=None, positions=None):
    B, N, _ = obs.shape
    return pol(obs, pol.initial_state(B, N), alive, positions=positions)


def test_complete_candidates_give_the_dense_policy():
    dense, sparse = make(), make("complete")
    sparse.load_state_dict(dense.state_dict(), strict=True)
    dense.eval(), sparse.eval()
    obs = torch.randn(3, 5, 6)
    alive = torch.rand(3, 5) < 0.8
    a = step(dense, obs, alive)
    b = step(sparse, obs, alive, positions=torch.randn(3, 5, 2))
    assert torch.allclose(a.logits, b.logits, atol=1e-5)
    assert torch.allclose(a.value, b.value, atol=1e-5)
    assert b.graphs.shape == (2, b.edge_index.shape[1])  # [R, E]: linear in the edges
    assert torch.equal(a.graphs, to_dense(b.graphs, b.edge_index, 3, 5))
    assert torch.allclose(a.edge_probs, to_dense(b.edge_probs, b.edge_index, 3, 5), atol=1e-6)
    assert torch.equal(b.candidate_edges, (alive.sum(1) ** 2))


def test_graphs_stay_on_the_radius_graph():
    pol = make("radius:1.0").train()
    pos = torch.rand(4, 9, 2) * 3
    alive = torch.rand(4, 9) < 0.9
    out = step(pol, torch.randn(4, 9, 6), alive, pos)
    d = torch.cdist(pos, pos)  # [B, N(i), N(j)]
    outside = (d > 1.0) | ~(alive.unsqueeze(-1) & alive.unsqueeze(-2))
    graphs, probs = to_dense(out.graphs, out.edge_index, 4, 9), to_dense(out.edge_probs, out.edge_index, 4, 9)
    assert graphs.shape == (2, 4, 9, 9)
    assert torch.all(graphs[:, outside] == 0) and torch.all(probs[:, outside] == 0)
    expected = CandidateGraph("radius:1.0")(pos, alive)
    assert torch.equal(out.candidate_edges, torch.bincount(expected[1] // 9, minlength=4))
    out.logits.sum().backward()
    assert pol.comm.schedulers["0"].mlp[0].weight.grad.abs().sum() > 0


def test_no_agent_hears_beyond_its_candidate_neighbourhood():
    """Two rounds: an agent's action depends on agents within 3 hops of the chain (two
    processor hops and one through the scheduler's encoder), not further."""
    pol = make("radius:1.0").eval()
    N = 8
    pos = torch.zeros(1, N, 2)
    pos[0, :, 0] = torch.arange(N, dtype=torch.float32)
    obs = torch.randn(1, N, 6)
    obs2 = obs.clone()
    obs2[0, N - 1] += 3.0
    a, b = step(pol, obs, positions=pos), step(pol, obs2, positions=pos)
    changed = (a.logits - b.logits).abs().amax(-1)[0] > 1e-6
    assert not changed[: N - 4].any() and changed[N - 1]


@pytest.mark.parametrize("spec", ["radius", "radius:0", "knn:0", "knn:1.5", "ring", 3])
def test_bad_candidate_graph(spec):
    with pytest.raises(ValueError, match="candidate_graph"):
        make(spec)


def test_positions_are_checked():
    pol = make("knn:2")
    obs = torch.randn(2, 4, 6)
    with pytest.raises(ValueError, match=r"positions: MAGIC\(candidate_graph='knn:2'\) needs"):
        step(pol, obs)
    with pytest.raises(ValueError, match=r"positions: expected a float tensor of shape \[2, 4, D\]"):
        step(pol, obs, positions=torch.zeros(2, 3, 2))
    with pytest.raises(ValueError, match="positions: this MAGIC has no candidate_graph"):
        step(make(), obs, positions=torch.zeros(2, 4, 2))


def pp(num_envs=3, **kw):
    return envs.make("predator_prey", num_envs=num_envs, seed=0, dim=6, n_predators=5, vision=1,
                     max_steps=8, observation="coordinates", **kw)


@pytest.mark.parametrize("candidate_graph", [None, "radius:2"])
@pytest.mark.parametrize("gate", [False, True])
def test_replay_of_a_whole_batch_is_exact(candidate_graph, gate):
    """PPO with one minibatch replays the whole batch: exact on candidate graphs, and with a
    sampled send gate (its draws from the RNG are not made again in the replay, so the
    recorded Gumbel draws are played back)."""
    env = pp()
    torch.manual_seed(0)
    pol = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=16,
                        candidate_graph=candidate_graph, send_gate=gate)
    col = Collector(env, pol, action_seed=0)
    col.reset(seed=0)
    batch = col.collect(10, tbptt=4, grad=False, record_noise=True)
    lp, _, val, _ = replay(pol, batch, tbptt=4)
    torch.testing.assert_close(lp.detach(), batch.log_prob, rtol=0, atol=1e-5)
    torch.testing.assert_close(val.detach(), batch.value, rtol=0, atol=1e-5)
    if candidate_graph is None:
        assert batch.positions is None and batch.candidate_edges is None
        return
    assert batch.positions.shape == (10, 3, 5, 2)
    assert 0 < batch.candidate_edges <= 10 * 3 * 25
    # a minibatch of environments, out of order: its rows of the per-edge draws (by receiver
    # node), on the candidate graph rebuilt from its own positions
    rows_ = torch.tensor([2, 0])
    lp, _, val, _ = replay(pol, batch, tbptt=4, envs=rows_)
    assert lp.shape == (10, 2, 5)
    torch.testing.assert_close(lp.detach(), batch.log_prob[:, rows_], rtol=0, atol=1e-5)
    torch.testing.assert_close(val.detach(), batch.value[:, rows_], rtol=0, atol=1e-5)
    assert any(n is not None for step in batch.noise_rows for n in step)  # per-edge draws


@pytest.mark.parametrize("options", [dict(candidate_graph="knn:2", directed=False),
                                     dict(candidate_graph="radius:1.5", graphs=["learned", "shared"],
                                          send_gate=True)])
def test_a_minibatch_replays_exactly_with_absent_agents(options):
    """Traffic Junction's cars come and go (absent slots have no edges): a minibatch's replay on
    an undirected k-nearest graph, and on a radius graph with a shared round and a send gate."""
    env = envs.make("traffic_junction_easy", num_envs=4, seed=0)
    torch.manual_seed(0)
    pol = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=16, **options)
    col = Collector(env, pol, action_seed=0)
    col.reset(seed=0)
    batch = col.collect(12, tbptt=4, grad=False, record_noise=True)
    assert not batch.alive.all()
    rows_ = torch.tensor([3, 1])
    lp, _, val, _ = replay(pol, batch, tbptt=4, envs=rows_)
    torch.testing.assert_close(lp.detach(), batch.log_prob[:, rows_], rtol=0, atol=1e-5)
    torch.testing.assert_close(val.detach(), batch.value[:, rows_], rtol=0, atol=1e-5)


def test_a_minibatch_without_the_row_nodes_replays_differently():
    """The check above can fail: taking a per-edge draw's first rows as if it were batch-first
    gives other graphs (or another shape), so other log-probs."""
    env = pp()
    torch.manual_seed(0)
    pol = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=16, candidate_graph="radius:2")
    col = Collector(env, pol, action_seed=0)
    col.reset(seed=0)
    batch = col.collect(10, tbptt=4, grad=False, record_noise=True)
    batch.noise_rows = None  # every draw read as batch-first
    rows_ = torch.tensor([2, 0])
    try:
        lp, _, _, _ = replay(pol, batch, tbptt=4, envs=rows_)
    except RuntimeError as err:  # the tape notices a draw of another shape
        assert "NoiseTape" in str(err)
    else:
        assert not torch.allclose(lp.detach(), batch.log_prob[:, rows_], atol=1e-3)


def test_mappo_with_minibatches_trains_on_a_radius_graph():
    """Minibatches of environments (once refused for candidate graphs): each takes a step."""
    from magicgnn.rl import TrainConfig, Trainer
    env = pp(num_envs=4)
    torch.manual_seed(0)
    pol = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=16, candidate_graph="radius:2")
    cfg = TrainConfig.for_algo("mappo", num_envs=4, rollout_steps=6, num_minibatches=2, ppo_epochs=2,
                               seed=0, checkpoint_every=0)
    t = Trainer(env, pol, cfg)
    t._seed_everything()
    t.collector.reset(seed=t.seed)
    steps = []
    orig = t._step_optimizer
    t._step_optimizer = lambda loss: steps.append(1) or orig(loss)
    before = [p.detach().clone() for p in pol.parameters()]
    m = t.train_one_update()
    assert len(steps) == 2 * 2 and m["losses/approx_kl"] == m["losses/approx_kl"]  # not NaN
    assert any(not torch.equal(a, b.detach()) for a, b in zip(before, pol.parameters()))


class NoPositions:
    """An env that does not report ``info["positions"]``."""

    def __init__(self, env):
        self.env = env
        self.num_envs, self.num_agents = env.num_envs, env.num_agents

    def reset(self, seed=None):
        obs, info = self.env.reset(seed=seed)
        info.pop("positions", None)
        return obs, info


def test_an_env_without_positions_is_named():
    env = NoPositions(pp(2))
    pol = policies.make("magic", env.env.obs_dim, 5, hidden_size=8, candidate_graph="radius:2")
    with pytest.raises(ValueError, match=r"info\['positions'\] \[B, N, 2\], which NoPositions"):
        Collector(env, pol).reset(seed=0)


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "magicgnn", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_cli_trains_on_a_radius_graph_and_a_fixed_graph_and_evals_at_another_batch(tmp_path):
    ring = [[1.0 if j in (i, (i + 1) % 5) else 0.0 for j in range(5)] for i in range(5)]
    common = ["train", "predator_prey", "--env-opt", "dim=6", "n_predators=5", "max_steps=8",
              "observation=coordinates", "--num-envs", "4", "--rollout-steps", "5",
              "--total-steps", "40", "--no-progress"]
    runs = {"radius": ["--policy-opt", "candidate_graph=radius:2", "hidden_size=16"],
            "fixed": ["--policy-opt", "hidden_size=16", "graphs=" + json.dumps([ring, "learned"])]}
    for name, extra in runs.items():
        run = tmp_path / name
        r = cli(*common, "--run-dir", str(run), *extra, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        spec = json.loads((run / "run.json").read_text())
        if name == "fixed":
            assert spec["policy_options"]["graphs"][0] == ring
        else:
            assert spec["policy_options"]["candidate_graph"] == "radius:2"
            header = (run / "metrics.csv").read_text().splitlines()[0]
            assert "comm/density_candidates_round0" in header
        r = cli("eval", str(run), "--num-envs", "3", "--episodes", "3", "--no-media", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        result = json.loads((run / "eval.json").read_text())["stochastic"]
        if name == "fixed":  # round 0 is the ring: exactly 2 of 5 senders per receiver
            assert result["density"][0] == pytest.approx(2 / 5)
        else:
            assert len(result["density_candidates"]) == 2
            assert result["density_candidates"][0] >= result["density"][0]


def test_an_unreachable_target_density_on_a_candidate_graph_is_named():
    """The offset holds the density over all alive pairs; pairs off the candidate graph never
    send, so a target above the candidates' share is refused with a warning, once."""
    import warnings

    from magicgnn.rl import TrainConfig, Trainer
    env = pp(num_envs=2)
    torch.manual_seed(0)
    pol = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=16, candidate_graph="radius:1")
    for target, warned in ((0.95, True), (0.05, False)):
        cfg = TrainConfig(num_envs=2, rollout_steps=4, seed=0, checkpoint_every=0,
                          target_density=target, density_control="offset")
        t = Trainer(env, pol, cfg)
        t.collector.reset(seed=0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t.train_one_update()
            t.train_one_update()
        msgs = [str(w.message) for w in caught if "target_density" in str(w.message)]
        assert len(msgs) == (1 if warned else 0), msgs
        if warned:
            assert "candidate graph's share" in msgs[0]
