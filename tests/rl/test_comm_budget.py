"""The communication budget: comm_cost, target_density (dual ascent), logs, checkpoints."""
import csv
import math
import os

import pytest
import torch

from magicgnn.nn import CommStack, Scheduler
from magicgnn.policies import make
from magicgnn.rl.checkpoint import load_checkpoint
from magicgnn.nn.comm_budget import CommBudget, alive_pairs
from magicgnn.rl.config import TrainConfig
from magicgnn.rl.rollout import edge_prob_sums
from magicgnn.runs import train_run

torch.set_num_threads(1)

PP = dict(env="predator_prey", env_options=dict(dim=5, n_predators=3, vision=0, max_steps=10))
MAGIC_1ROUND = dict(hidden_size=16, rounds=1, heads=[1], graphs=["learned"])


def cfg(algo="paper", **kw):
    base = dict(num_envs=4, rollout_steps=5, tbptt=5, total_steps=4 * 5 * 3, progress=False,
                tensorboard=False, checkpoint_every=0)
    return TrainConfig.for_algo(algo, **{**base, **kw})


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        return list(csv.DictReader(f))


def test_edge_probs_are_the_sampling_probabilities():
    # P(g_ij = 1) = p_ij for a straight-through Gumbel sample: the empirical frequency of many
    # draws matches the returned probabilities
    torch.manual_seed(0)
    sched = Scheduler(6, encoder_heads=2).train()
    x = torch.randn(1, 4, 6).expand(4000, 4, 6)
    adj, probs = sched.forward_from_encoding(sched.encode(x), return_probs=True)
    torch.testing.assert_close(adj.mean(0), probs[0], atol=0.03, rtol=0)
    assert probs.requires_grad and torch.allclose(probs, probs[:1].expand_as(probs))


def test_edge_probs_follow_the_mask_and_self_loops():
    torch.manual_seed(1)
    stack = CommStack(8, 8, self_loops="add")
    mask = torch.tensor([[True, True, False]])
    _, graphs, probs = stack(torch.randn(1, 3, 8), mask, return_probs=True)
    assert probs.shape == graphs.shape == (2, 1, 3, 3)
    assert torch.all(probs[:, :, 2, :] == 0) and torch.all(probs[:, :, :, 2] == 0)
    assert torch.all(probs[:, 0, [0, 1], [0, 1]] == 1)


def test_comm_cost_gradient_reaches_the_scheduler_through_the_probabilities():
    torch.manual_seed(2)
    policy = make("magic", 7, 5, **MAGIC_1ROUND).train()
    alive = torch.ones(3, 4, dtype=torch.bool)
    out = policy(torch.randn(3, 4, 7), policy.initial_state(3, 4), alive)
    prob_sum, undecided = edge_prob_sums(out.edge_probs, alive)
    budget = CommBudget(comm_cost=0.5)
    cost = budget.cost(prob_sum, float(alive_pairs(alive)))
    torch.testing.assert_close(cost, 0.5 * out.edge_probs.mean())
    sched = policy.comm.schedulers["0"]
    grads = torch.autograd.grad(cost, list(sched.mlp.parameters()))
    assert all(torch.isfinite(g).all() for g in grads)
    assert sum(g.abs().sum() for g in grads) > 0
    # lowering every pair logit's edge channel lowers the cost: the gradient points that way
    last = sched.mlp[-1]
    g_bias = torch.autograd.grad(budget.cost(edge_prob_sums(
        policy(torch.randn(3, 4, 7), policy.initial_state(3, 4), alive).edge_probs, alive)[0],
        36.0), last.bias)[0]
    assert g_bias[1] > 0 > g_bias[0]
    assert 0 <= float(undecided.sum()) <= 48  # 3 environments x 4 x 4 pairs


def test_dual_ascent_moves_lambda_the_right_way():
    b = CommBudget(target_density=0.5)
    lam0 = b.lam
    b.update(0.9)
    assert b.lam > lam0
    up = b.lam
    b.update(0.1)
    b.update(0.1)
    assert b.lam < up
    b.update(float("nan"))  # a batch without alive pairs changes nothing
    fixed = CommBudget(comm_cost=0.01)
    fixed.update(0.9)
    assert fixed.lam == 0.01


def test_dual_ascent_settles_a_toy_density_at_its_target():
    # a toy "scheduler" with one logit whose task loss (p - 1)^2 wants every edge: the budget
    # alone must bring the density down to the target. The Lagrangian (p - 1)^2 + lambda p has
    # its minimum at p = 1 - lambda / 2, so at the target 0.3 lambda must settle at 1.4
    theta = torch.zeros((), requires_grad=True)
    opt = torch.optim.SGD([theta], lr=1.0)
    budget = CommBudget(target_density=0.3, lr=0.05)
    for _ in range(4000):
        p = torch.sigmoid(theta)
        loss = (p - 1) ** 2 + budget.cost(p.reshape(1), 1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        budget.update(float(torch.sigmoid(theta.detach())))
    assert abs(float(torch.sigmoid(theta.detach())) - 0.3) < 0.02
    assert budget.lam == pytest.approx(1.4, abs=0.05)


@pytest.mark.parametrize("algo", ["paper", "a2c", "ppo", "mappo"])
def test_every_algorithm_logs_the_scheduler_and_pays_the_cost(tmp_path, algo):
    kw = dict(num_envs=4, rollout_steps=5) if algo == "mappo" else {}
    train_run(**PP, policy="magic", policy_options=MAGIC_1ROUND,
              config=cfg(algo, target_density=0.3, **kw), run_dir=str(tmp_path))
    r = rows(tmp_path)
    for row in r:
        for k in ("comm/edge_prob_round0", "comm/undecided_round0", "comm/expected_density"):
            assert 0.0 <= float(row[k]) <= 1.0, k
        assert float(row["losses/comm_cost"]) == pytest.approx(
            float(row["comm/lambda"]) * float(row["comm/expected_density"]), rel=0.3)
    # density above the target: lambda grew after each update
    lams = [float(row["comm/lambda"]) for row in r]
    assert lams[0] == pytest.approx(1e-3) and lams[-1] > lams[0]


def test_a_larger_cost_gives_sparser_graphs():
    # the same seed, with and without a strong cost: the expected density falls with the cost
    def density(comm_cost):
        out = train_run(**PP, policy="magic", policy_options=MAGIC_1ROUND,
                        config=cfg("a2c", comm_cost=comm_cost, lr=1e-2, total_steps=4 * 5 * 8))
        return out["comm/expected_density"]

    assert density(50.0) < density(0.0) - 0.05


@pytest.mark.parametrize("control", ["lambda", "offset"])
def test_resume_is_exact_with_lambda(tmp_path, control):
    common = dict(**PP, policy="magic", policy_options=MAGIC_1ROUND)
    c = lambda n: cfg(target_density=0.2, comm_cost_lr=0.5, total_steps=4 * 5 * n,
                      checkpoint_every=2, density_control=control)
    train_run(**common, config=c(4), run_dir=str(tmp_path / "a"))
    train_run(**common, config=c(2), run_dir=str(tmp_path / "b"))
    train_run(**common, config=c(4), run_dir=str(tmp_path / "b"), resume=True)
    pa = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    pb = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert pa["comm_budget"] == pb["comm_budget"]
    if control == "lambda":
        assert pa["comm_budget"]["lam"] != 1e-3
    else:  # the offset is in the weights (compared below), and moved
        assert float(pa["model"]["comm.schedulers.0.edge_offset"]) != 0.0
    for k in pa["model"]:
        assert torch.equal(pa["model"][k], pb["model"][k]), k
    strip = lambda rs: [{k: v for k, v in x.items() if not k.startswith("perf/") and k != "wall_time"}
                        for x in rs]
    assert strip(rows(tmp_path / "a")) == strip(rows(tmp_path / "b"))


def test_a_policy_without_a_learned_graph_is_refused_by_name():
    with pytest.raises(ValueError, match="CommNet returns no edge_probs"):
        train_run(**PP, policy="commnet", policy_options=dict(hidden_size=16),
                  config=cfg(comm_cost=0.1))


@pytest.mark.parametrize("field,value", [("target_density", 0.0), ("target_density", 1.5),
                                         ("comm_cost", -1.0), ("comm_cost_lr", 0.0)])
def test_bad_budget_settings_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})


def test_no_budget_no_lambda_column(tmp_path):
    train_run(**PP, policy="magic", policy_options=MAGIC_1ROUND, config=cfg(),
              run_dir=str(tmp_path))
    header = rows(tmp_path)[0].keys()
    assert "comm/edge_prob_round0" in header and "comm/lambda" not in header
    assert math.isfinite(float(rows(tmp_path)[0]["comm/undecided_round0"]))


def test_offset_control_holds_a_toy_scheduler_at_its_target():
    # the scheduler's own scores stay as they are; only the offset moves, and the density of the
    # same inputs settles at the target within a few steps (the step is Newton's for equal scores)
    torch.manual_seed(3)
    sched = Scheduler(6, encoder_heads=2).train()
    x = torch.randn(8, 4, 6)
    budget = CommBudget(target_density=0.2, lr=1.0, control="offset")
    assert budget.lam == 0.0  # no loss term with the offset control
    for _ in range(8):
        with torch.no_grad():
            _, probs = sched.forward_from_encoding(sched.encode(x), return_probs=True)
        budget.update(float(probs.mean()), sched)
    with torch.no_grad():
        _, probs = sched.forward_from_encoding(sched.encode(x), return_probs=True)
    assert float(probs.mean()) == pytest.approx(0.2, abs=0.01)
    assert float(sched.edge_offset) > 0 and budget.offset(sched) == float(sched.edge_offset)
    # the order of the pairs is the scores', untouched by the offset
    logits = sched.pair_logits(sched.encode(x)).detach()
    torch.testing.assert_close(torch.argsort(probs.flatten()),
                               torch.argsort((logits[..., 1] - logits[..., 0]).flatten()))


def test_weights_saved_without_an_offset_load_with_zero():
    sched = Scheduler(6, encoder_heads=2)
    state = {k: v for k, v in sched.state_dict().items() if k != "edge_offset"}
    sched.edge_offset.fill_(3.0)
    sched.load_state_dict(state)  # strict: no missing key
    assert float(sched.edge_offset) == 0.0


def test_offset_control_in_training_is_logged_and_kept_in_the_weights(tmp_path):
    train_run(**PP, policy="magic", policy_options=MAGIC_1ROUND,
              config=cfg("a2c", target_density=0.2, density_control="offset", comm_cost_lr=1.0,
                         total_steps=4 * 5 * 6, checkpoint_every=6), run_dir=str(tmp_path))
    r = rows(tmp_path)
    offsets = [float(x["comm/edge_offset"]) for x in r]
    assert offsets[0] == 0.0 and offsets[-1] > 0.5
    assert float(r[-1]["comm/expected_density"]) < float(r[0]["comm/expected_density"]) - 0.15
    assert float(r[-1]["comm/lambda"]) == 0.0 and float(r[-1]["losses/comm_cost"]) == 0.0
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    key = next(k for k in ck["model"] if k.endswith("edge_offset"))
    assert float(ck["model"][key]) != 0.0
    with pytest.raises(ValueError, match="density_control"):
        TrainConfig(target_density=0.2, density_control="pid")


def test_holding_the_common_mode_removes_only_the_mean_of_the_score_gradient():
    torch.manual_seed(4)
    sched = Scheduler(6, encoder_heads=2).train()
    x = torch.randn(5, 4, 6)
    mask = torch.ones(5, 4, dtype=torch.bool)
    mask[0, 3] = False
    z = sched.encode(x, mask).detach().requires_grad_()
    noise = -torch.log(-torch.log(torch.rand(5, 4, 4, 2)))
    w = torch.randn(5, 4, 4)

    def run(hold):
        sched.hold_common_mode = hold
        adj, probs = sched.forward_from_encoding(z, mask, noise=noise, return_probs=True)
        return adj, probs

    adj0, p0 = run(False)
    adj1, p1 = run(True)
    assert torch.equal(adj0, adj1) and torch.equal(p0, p1)  # the forward pass is unchanged
    # a loss rewarding every edge: without the hold its gradient raises the mean score
    g0 = torch.autograd.grad((p0 * w).sum() + p0.sum(), list(sched.mlp.parameters()))
    g1 = torch.autograd.grad((p1 * w).sum() + p1.sum(), list(sched.mlp.parameters()))
    assert not torch.allclose(g0[-1], g1[-1])
    # the edge channel's last bias moves every score together: with the hold, no gradient
    bias_edge = lambda g: float(g[-1][1] - g[-1][0])
    assert abs(bias_edge(g1)) < 1e-6 < abs(bias_edge(g0))


def test_solve_offset_gives_the_target_on_spread_scores():
    from magicgnn.nn.comm_budget import solve_offset
    from magicgnn.rl.rollout import edge_score_histogram, score_bin_centers

    # scores spread over +-12 logits: the logit-space step is far off, the solved one exact
    torch.manual_seed(5)
    scores = torch.randn(1, 64, 4, 4) * 6.0
    alive = torch.ones(64, 4, dtype=torch.bool)
    hist = edge_score_histogram(torch.sigmoid(scores), alive)
    assert float(hist.sum()) == 64 * 16
    delta = solve_offset(hist, score_bin_centers(), 0.2)
    torch.testing.assert_close(torch.sigmoid(scores - delta).mean().item(), 0.2, atol=0.005, rtol=0)
    budget = CommBudget(target_density=0.2, lr=1.0, control="offset")
    sched = Scheduler(6, encoder_heads=2)
    budget.update(float(torch.sigmoid(scores).mean()), sched, hist, score_bin_centers())
    assert float(sched.edge_offset) == pytest.approx(delta, abs=1e-5)
