import dataclasses
import csv
import math
import os

import numpy as np
import pytest
import torch

from magicgnn.rl.evaluate import communication_efficiency, evaluate, record_episode
from magicgnn.runs.plotting import (curves, group_label, plot_graph_heatmaps, plot_learning_curves,
                                    save_gif)

from .fakes import FakeEnv, TinyPolicy


def policy():
    torch.manual_seed(0)
    return TinyPolicy(4, 2)


def test_every_env_contributes_the_same_number_of_episodes():
    env = FakeEnv(4, seed=0)
    r = evaluate(policy(), env, episodes=10, seed=1)
    assert r.episodes == 12  # ceil(10 / 4) = 3 per env
    assert 3 <= r.steps_taken <= 7 and 0 <= r.success <= 1 and len(r.density) == 1
    assert 0 < r.density[0] < 1
    again = evaluate(policy(), FakeEnv(4, seed=0), episodes=10, seed=1)
    assert again == r  # seeded


def test_blocked_eval_has_no_edges_and_efficiency_follows_its_formula():
    p = policy()
    blocked = evaluate(p, FakeEnv(4), episodes=8, comm_blocked=True, seed=2)
    assert blocked.density == [0.0] and p.comm_blocked is False  # restored
    e = communication_efficiency(p, FakeEnv(4), episodes=8, seed=2)
    assert e["improvement"] == pytest.approx(e["blocked_steps"] - e["steps"])
    assert e["efficiency"] == pytest.approx(e["improvement"] / e["density"])
    assert e["success_improvement"] == pytest.approx(e["success"] - e["blocked_success"])
    assert e["success_efficiency"] == pytest.approx(e["success_improvement"] / e["density"])


def test_record_episode_heatmap_and_gif(tmp_path):
    ep = record_episode(policy(), FakeEnv(1), seed=0, frames=True)
    T = ep["length"]
    assert ep["graphs"].shape == (T, 1, 3, 3) and len(ep["frames"]) == T
    png = plot_graph_heatmaps(ep["graphs"], str(tmp_path / "g.png"))
    gif = save_gif(ep["frames"], str(tmp_path / "e.gif"))
    assert os.path.getsize(png) > 500 and os.path.getsize(gif) > 50
    with pytest.raises(ValueError, match="graphs"):
        plot_graph_heatmaps(np.zeros((3, 0, 3, 3)), str(tmp_path / "x.png"))


def write_run(path, xs, ys):
    os.makedirs(path)
    with open(os.path.join(path, "metrics.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["update", "global_step", "wall_time", "charts/success"])
        for i, (x, y) in enumerate(zip(xs, ys)):
            w.writerow([i + 1, x, 0.5 * x, y])


def test_curves_mean_and_standard_error_over_seeds(tmp_path):
    a, b = str(tmp_path / "magic_seed0"), str(tmp_path / "magic_seed1")
    write_run(a, [0, 10, 20], [0.0, 0.5, 1.0])
    write_run(b, [0, 10, 20], [0.2, 0.3, 0.4])
    assert group_label(a) == group_label(b) == "magic"
    c = curves([a, b], "charts/success", points=3)["magic"]
    assert c["n"] == 2 and np.allclose(c["x"], [0, 10, 20])
    assert np.allclose(c["mean"], [0.1, 0.4, 0.7])
    assert np.allclose(c["stderr"], np.std([[0, .5, 1], [.2, .3, .4]], axis=0, ddof=1) / math.sqrt(2))
    out = plot_learning_curves([a, b], str(tmp_path / "c.png"), metric="charts/success", x="wall_time")
    assert os.path.getsize(out) > 1000
    with pytest.raises(ValueError, match="metric"):
        curves([a], "charts/nope")


def test_evaluation_is_reproducible_and_leaves_the_global_rng_alone():
    p = policy()
    state = torch.get_rng_state()
    a = evaluate(p, FakeEnv(3), episodes=6, seed=5)
    assert torch.equal(torch.get_rng_state(), state)
    torch.rand(10)  # the caller's stream moves on; the evaluation does not depend on it
    assert evaluate(p, FakeEnv(3), episodes=6, seed=5) == a


class CountingEnv(FakeEnv):
    """FakeEnv that reports two of the event counters: ``exits`` [B], one per step, and
    ``collisions`` [B, N], one per alive agent and step."""

    def step(self, actions):
        alive = self._alive()
        out = super().step(actions)
        out[4]["exits"] = np.ones(self.num_envs, dtype=np.int64)
        out[4]["collisions"] = alive
        return out


def test_events_are_summed_per_episode_over_the_counted_episodes():
    r = evaluate(policy(), CountingEnv(4, seed=0), episodes=10, seed=1)
    assert set(r.events) == {"exits", "collisions"}  # timeouts: not reported by this env
    # one exit per step: the per-episode sum is the episode length, over the same episodes
    assert r.events["exits"] == pytest.approx(r.steps_taken)
    # agents 0 and 1 always alive, agent 2 on every other step: between 2 and 3 per step
    assert 2 * r.steps_taken <= r.events["collisions"] <= 3 * r.steps_taken
    assert evaluate(policy(), FakeEnv(4, seed=0), episodes=10, seed=1).events == {}


def test_save_figure_writes_atomically_and_closes_the_figure(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magicgnn.runs.plotting import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    out = tmp_path / "sub" / "curve.png"
    assert save_figure(fig, str(out), dpi=50) == str(out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.parent.iterdir()) == ["curve.png"]  # no temporary left
    assert fig.number not in plt.get_fignums()
    bare = tmp_path / "no_extension"
    save_figure(plt.figure(), str(bare))
    assert bare.read_bytes()[:4] == b"\x89PNG"
    gif = tmp_path / "e.gif"
    save_gif([np.zeros((8, 8, 3), np.uint8)] * 2, str(gif))
    assert gif.read_bytes()[:6] == b"GIF89a" and sorted(p.name for p in tmp_path.iterdir()) == [
        "e.gif", "no_extension", "sub"]


class CaptureEnv(FakeEnv):
    """FakeEnv with Predator-Prey's task-event flag: ``info["reached"]`` [B, N] turns on for
    agent 0 after the second step of every episode whose length is even, never otherwise."""

    def step(self, actions):
        t, limit = self.t.copy(), self.limit.copy()  # the running episode, before a reset
        out = super().step(actions)
        reached = np.zeros((self.num_envs, 3), bool)
        reached[:, 0] = (t + 1 >= 2) & (limit % 2 == 0)
        out[4]["reached"] = reached
        return out


class StepGraphPolicy(TinyPolicy):
    """Every edge on while the episode's step counter (observation 0 = t / 7) is below 2, none
    from then on: density 1 before a capture at the second step and 0 after it."""

    def forward(self, obs, state, alive=None, aux_actions=None):
        out = super().forward(obs, state, alive, aux_actions)
        a = self.check_inputs(obs, alive).float()
        early = (obs[:, :1, 0] < 2 / 7 - 1e-6).float()  # [B, 1]
        g = early.unsqueeze(-1) * a.unsqueeze(-1) * a.unsqueeze(-2)
        return dataclasses.replace(out, graphs=g.unsqueeze(0))


def test_density_before_and_after_the_first_capture():
    torch.manual_seed(0)
    r = evaluate(StepGraphPolicy(4, 2), CaptureEnv(4, seed=0), episodes=40, seed=3)
    assert r.event == "first capture"
    # only the episodes with a capture count: were the odd-length ones (no capture, no edges from
    # step 2 on) counted as "before", the density before would fall below 1
    assert r.density_before == [1.0] and r.density_after == [0.0]
    assert 0 < r.event_episodes < r.episodes  # some episodes have no capture
    # an env without the flag reports no split
    plain = evaluate(StepGraphPolicy(4, 2), FakeEnv(4, seed=0), episodes=8, seed=3)
    assert plain.event is None and plain.density_before == [] and plain.event_episodes == 0


class SelfOnlyPolicy(TinyPolicy):
    """Each alive agent hears only itself: density 1/n per step, none off the diagonal."""

    def forward(self, obs, state, alive=None, aux_actions=None):
        out = super().forward(obs, state, alive, aux_actions)
        a = self.check_inputs(obs, alive).float()
        g = torch.diag_embed(a)  # [B, N, N]
        return dataclasses.replace(out, graphs=g.unsqueeze(0))


def test_off_diagonal_density_leaves_the_self_pairs_out():
    torch.manual_seed(0)
    r = evaluate(SelfOnlyPolicy(4, 2), FakeEnv(4, seed=0), episodes=8, seed=1)
    assert r.density_offdiag == [0.0]
    # FakeEnv has 3 agents on even steps and 2 on odd ones: 3 of 9 or 2 of 4 pairs are self-pairs
    assert 1 / 3 < r.density[0] < 1 / 2
    full = evaluate(StepGraphPolicy(4, 2), CaptureEnv(4, seed=0), episodes=8, seed=1)
    assert 0 < full.density_offdiag[0] < 1
