"""The paper's Fig. 4 for a trained Predator-Prey run: who sends to whom before and after the
first predator reaches the prey, and whether the graphs become sparser after it.

    python experiments/heatmap.py models/pp10_magic docs/figures/pp10_magic_fig4.png
    python experiments/heatmap.py models/pp5_magic docs/figures/pp5_magic_heatmap.png --episodes 500

Plays ``--episodes`` episodes with the training-time behaviour (actions and graphs sampled, as
the paper's figure shows; ``--deterministic`` for argmax actions and graphs) and draws, per
communication round:

* **one episode** (the paper's panels (a) and (b)): the first finished episode with at least
  ``--min-steps`` steps on each side of its first capture; each cell is the fraction of that
  episode's steps before (a) / from (b) the first capture in which the edge sender -> receiver
  was on (row = receiver, column = sender);
* the same two panels averaged over **every episode** with a capture;
* the **density per step aligned on the first capture**: step ``k`` counted from the first step
  taken after a predator reached the prey (``k = 0``; the capturing step is ``k = -1``, as its
  graphs were drawn before the capture), the fraction of (receiver, sender) pairs on, mean and
  standard error over the episodes that have a step ``k``;
* **whether the others then head for the prey**: at the start of step ``k``, the mean Manhattan
  distance to the prey of the predators not yet on it, aligned the same way, with messages and
  in a second pass with messages blocked (``policy.comm_blocked``; same seed). If messages tell
  where the prey is, the first curve falls after ``k = 0`` and the second does not (late steps
  keep only the predators still searching, so both rise at the end).

The density of a step is the fraction of all :math:`N^2` (receiver, sender) pairs on, self-pairs
included (the library's ``graph_edges`` ratio, as every predator is alive for the whole episode).
The one-episode panels show the first episode to finish with enough steps on both sides, which
favours short episodes. Prints the before / after densities and their difference with a
standard error over episodes, and ``--csv`` writes the aligned curve. Episodes without a
capture count in neither panel (they are reported).
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import sys

import numpy as np
import torch


class _Episodes:
    """Per-environment graph history of the running episodes and the summaries of finished ones."""

    def __init__(self, B: int, R: int, N: int, min_steps: int):
        self.R, self.N, self.min_steps = R, N, min_steps
        self.graphs = [[] for _ in range(B)]  # per env: a [R, N, N] array per step of the episode
        # index of the running episode's first step taken after a predator reached the prey
        # (the graphs of the capturing step itself were drawn before anyone was on the prey)
        self.first = np.full(B, -1)
        self.sums = {k: np.zeros((R, N, N)) for k in ("before", "after")}
        self.steps = {"before": 0, "after": 0}
        self.aligned = {}  # k -> list of per-episode densities (mean over rounds)
        self.distances = [[] for _ in range(B)]  # per env: distance of the searching predators
        self.approach = {}  # k -> list of per-episode distances at the start of step k
        self.split = []  # (density before, density after) per episode with steps on both sides
        self.example = None  # (episode graphs [T, R, N, N], first capture step)
        self.captured = self.missed = 0

    def step(self, graphs: np.ndarray, reached: np.ndarray, done: np.ndarray,
             distance: np.ndarray | None = None) -> None:
        """``graphs`` [R, B, N, N] of this step; ``reached`` [B]: some predator is on the prey
        after it (in the episode the step belonged to); ``done`` [B]: the episode ended with it;
        ``distance`` [B]: the mean distance to the prey of the predators not on it at the start
        of the step (optional)."""
        for b in range(graphs.shape[1]):
            self.graphs[b].append(graphs[:, b])
            if distance is not None:
                self.distances[b].append(float(distance[b]))
            if self.first[b] < 0 and reached[b]:
                self.first[b] = len(self.graphs[b])
            if done[b]:
                self._finish(np.stack(self.graphs[b]), int(self.first[b]), self.distances[b])
                self.graphs[b], self.distances[b], self.first[b] = [], [], -1

    def _finish(self, g: np.ndarray, first: int, distances: list) -> None:
        if first < 0:
            self.missed += 1
            return
        self.captured += 1
        for t, d in enumerate(distances):
            self.approach.setdefault(t - first, []).append(d)
        before, after = g[:first], g[first:]
        self.sums["before"] += before.sum(0)
        self.sums["after"] += after.sum(0)
        self.steps["before"] += len(before)
        self.steps["after"] += len(after)
        density = g.mean(axis=(1, 2, 3))  # [T]
        for t, d in enumerate(density):
            self.aligned.setdefault(t - first, []).append(float(d))
        if len(before) and len(after):
            self.split.append((float(density[:first].mean()), float(density[first:].mean())))
            if self.example is None and min(first, len(after)) >= self.min_steps:
                self.example = (g, first)


def _mean_se(x) -> tuple[float, float]:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return math.nan, math.nan
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan


def _aligned_curve(aligned: dict, least: int = 5):
    """Steps ``k`` with at least ``least`` episodes, and the mean and standard error there."""
    ks = sorted(k for k, v in aligned.items() if len(v) >= least)
    stats = [_mean_se(aligned[k]) for k in ks]
    return ks, np.array([m for m, _ in stats]), np.array([se for _, se in stats])


def _plot(ep: _Episodes, blocked: _Episodes, out: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magicgnn.runs.plotting import save_figure

    R, N = ep.R, ep.N
    panels = []
    if ep.example is not None:
        g, first = ep.example
        panels += [(f"one episode, steps 0-{first - 1}\n(before the first capture)", g[:first].mean(0)),
                   (f"same episode, steps {first}-{len(g) - 1}\n(from the first capture)", g[first:].mean(0))]
    for key in ("before", "after"):
        if ep.steps[key]:
            panels.append((f"{ep.captured} episodes, {key}\n({ep.steps[key]} steps)",
                           ep.sums[key] / ep.steps[key]))
    cols = max(len(panels), 1)
    fig = plt.figure(figsize=(2.3 * cols + 0.6, 2.3 * R + 5.0))
    grid = fig.add_gridspec(R + 2, cols, height_ratios=[1] * R + [1.15, 1.15], hspace=0.75)
    im = None
    for c, (label, img) in enumerate(panels):
        for r in range(R):
            ax = fig.add_subplot(grid[r, c])
            im = ax.imshow(img[r], vmin=0, vmax=1, cmap="Blues")
            ax.set_xticks(range(N))
            ax.set_yticks(range(N))
            ax.tick_params(labelsize=5)
            ax.set_title(f"round {r + 1}: {label}\ndensity {img[r].mean():.2f}", fontsize=6)
            if c == 0:
                ax.set_ylabel("receiver", fontsize=6)
            if r == R - 1:
                ax.set_xlabel("sender", fontsize=6)
    if im is not None:
        fig.colorbar(im, ax=fig.axes, shrink=0.6, label="fraction of steps the edge was on")
    ax = fig.add_subplot(grid[R, :])
    ks, m, se = _aligned_curve(ep.aligned)
    if ks:
        ax.plot(ks, m, color="tab:blue", lw=1.4)
        ax.fill_between(ks, m - se, m + se, color="tab:blue", alpha=0.25)
    ax.set_ylabel("graph density\n(mean over rounds)", fontsize=7)
    ax.set_ylim(0, 1.02)
    ax.set_title("density per step, mean and standard error over episodes (steps with >= 5)", fontsize=7)
    ax2 = fig.add_subplot(grid[R + 1, :], sharex=ax)
    for e, label, color in ((ep, "messages", "tab:blue"), (blocked, "messages blocked", "tab:red")):
        ks, m, se = _aligned_curve(e.approach)
        if ks:
            ax2.plot(ks, m, color=color, lw=1.4, label=f"{label} ({e.captured} episodes)")
            ax2.fill_between(ks, m - se, m + se, color=color, alpha=0.25)
    ax2.set_ylabel("distance to the prey\n(predators not on it)", fontsize=7)
    ax2.set_title("do the others head for the prey? mean Manhattan distance at the start of "
                  "each step", fontsize=7)
    ax2.legend(fontsize=6)
    ax2.set_xlabel("step relative to the first capture (0: the first step after a predator "
                   "reached the prey)", fontsize=7)
    for a in (ax, ax2):
        a.axvline(0, color="k", ls="--", lw=0.8)
        a.grid(alpha=0.3)
        a.tick_params(labelsize=6)
    fig.suptitle(title, fontsize=8)
    save_figure(fig, out, dpi=90)


def _play(env, policy, args, comm_blocked: bool) -> _Episodes:
    """``args.episodes`` episodes from the seed ``args.seed``, with the policy's messages or
    without (``comm_blocked``), recorded in an :class:`_Episodes`."""
    from magicgnn.rl.evaluate import policy_mode
    from magicgnn.rl.rollout import EnvLoop

    ep = None
    finished = 0
    # the mode, the blocking and a seeded fork of the torch RNG, all restored afterwards
    with policy_mode(policy, args.deterministic, comm_blocked, args.seed), torch.no_grad():
        loop = EnvLoop(env, policy, action_seed=args.seed)
        loop.reset(seed=args.seed)
        while finished < args.episodes:
            state = env.get_state()  # the start of the step
            free = ~state["reached"]
            dist = np.abs(state["predator_pos"] - state["prey_pos"][:, None]).sum(-1)  # [B, N]
            with np.errstate(invalid="ignore"):  # nan where every predator is on the prey
                searching = (dist * free).sum(-1) / free.sum(-1)
            tr = loop.step(greedy=args.deterministic)
            g = tr.result.dense_graphs().numpy()  # [R, B, N, N]
            if ep is None:
                if g.shape[0] == 0:
                    raise SystemExit("heatmap: the policy reports no graphs (no communication rounds)")
                ep = _Episodes(env.num_envs, g.shape[0], g.shape[2], args.min_steps)
            done = np.asarray(tr.done, dtype=bool)
            # the predators on the prey after the step, taken before a finished row resets
            ep.step(g, np.asarray(tr.info["reached"]).any(-1), done, searching)
            finished += int(done.sum())
    return ep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", help="a run folder or a model folder (models/...)")
    ap.add_argument("out", help="the figure (.png)")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--num-envs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--min-steps", type=int, default=3,
                    help="the one-episode panels need this many steps on each side of the capture")
    ap.add_argument("--deterministic", action="store_true", help="argmax actions and graphs")
    ap.add_argument("--csv", help="write the aligned curves here (step, episodes, density mean and "
                    "stderr, distance with messages, episodes and distance with messages blocked)")
    args = ap.parse_args(argv)
    for name, least in (("episodes", 1), ("num_envs", 1), ("min_steps", 0)):
        if getattr(args, name) < least:
            raise SystemExit(f"heatmap: --{name.replace('_', '-')}: expected an int >= {least}, "
                             f"got {getattr(args, name)}")
    torch.set_num_threads(1)
    from magicgnn.runs import load_trained
    from magicgnn.rl.checkpoint import write_atomic

    spec, env, policy, ck = load_trained(args.run_dir, args.num_envs, args.seed)
    if not spec["env"].startswith("predator_prey"):
        raise SystemExit(f"heatmap: expected a Predator-Prey run (the split uses the prey), "
                         f"got env {spec['env']!r}")
    ep = _play(env, policy, args, comm_blocked=False)
    blocked = _play(env, policy, args, comm_blocked=True)
    for e, label in ((ep, "messages"), (blocked, "messages blocked")):
        at = []
        for k in (0, 8, 16):
            v = e.approach.get(k, [])
            m, se = _mean_se(v) if len(v) >= 5 else (math.nan, math.nan)  # the plot's rule
            at.append(f"{k} steps after: {m:.2f} +- {se:.2f} (n={len(v)})")
        print(f"{label}: mean distance to the prey of the predators not on it, "
              f"{'; '.join(at)}; {e.captured} episodes with a capture")
    (b_m, b_se), (a_m, a_se) = (_mean_se([s[i] for s in ep.split]) for i in (0, 1))
    d_m, d_se = _mean_se([s[1] - s[0] for s in ep.split])
    for r in range(ep.R):
        for key in ("before", "after"):
            if ep.steps[key]:
                print(f"round {r + 1} {key} the first capture: density "
                      f"{(ep.sums[key][r] / ep.steps[key]).mean():.3f} over {ep.steps[key]} env steps")
    print(f"episodes: {ep.captured} with a capture, {ep.missed} without; {len(ep.split)} with steps "
          f"on both sides: density before {b_m:.3f} +- {b_se:.3f}, after {a_m:.3f} +- {a_se:.3f}, "
          f"after - before {d_m:+.3f} +- {d_se:.3f} (mean +- standard error over episodes)")
    if args.csv:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["step_from_first_capture", "episodes", "density_mean", "density_stderr",
                    "distance_mean", "distance_blocked_episodes", "distance_blocked_mean"])
        cell = lambda x: "" if math.isnan(x) else f"{x:.4f}"
        for k in sorted(set(ep.aligned) | set(blocked.approach)):  # the passes' steps differ
            m, se = _mean_se(ep.aligned.get(k, []))
            b = blocked.approach.get(k, [])
            w.writerow([k, len(ep.aligned.get(k, [])), cell(m), cell(se),
                        cell(_mean_se(ep.approach.get(k, []))[0]), len(b), cell(_mean_se(b)[0])])
        write_atomic(args.csv, buf.getvalue().encode())
        print(f"wrote {args.csv}")
    mode = "argmax" if args.deterministic else "sampled"
    _plot(ep, blocked, args.out, f"{spec['env']}: communication before and after the first capture "
                                 f"({mode}; update {ck['update']}, {ck['global_step']:,} env steps)")
    print(f"wrote {args.out} ({ep.captured + ep.missed} episodes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
