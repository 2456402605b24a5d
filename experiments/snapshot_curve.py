"""Deterministic learning curves from checkpoint snapshots taken during a run.

The trainer's ``metrics.csv`` logs the *behaviour* policy (sampled, and on Traffic Junction with
the exploration floor's forced 5% braking), which lies far below the greedy policy a user
deploys. This script evaluates copies of a run's checkpoint taken while it trained::

    SNAP/<run>/<time>/{run.json,checkpoint.pt}     # e.g. copied every few minutes

with ``magicgnn eval`` (skipping snapshots that already have an ``eval.json``), then prints one
Markdown table per run (env steps against deterministic success or steps, with and without
communication) and plots them, one line per run::

    python -m experiments.snapshot_curve runs/snap6/tj_easy --episodes 500 \\
        --out docs/figures/tj_easy_hidden_head_snapshots.png

"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys

from experiments.common import metric_of


def evaluate(snapshot: str, episodes: int, num_envs: int) -> dict:
    """``magicgnn eval``'s evaluation of one snapshot folder, once (in this process: no torch
    start-up per snapshot); its ``eval.json``."""
    path = os.path.join(snapshot, "eval.json")
    if not os.path.isfile(path):
        from magicgnn.runs.evaluation import evaluate_run

        with contextlib.redirect_stdout(io.StringIO()):
            evaluate_run(snapshot, episodes=episodes, num_envs=num_envs, media=False)
    with open(path) as f:
        return json.load(f)


def points(run: str, episodes: int, num_envs: int) -> list:
    """(env steps, metric deterministic, metric deterministic with messages blocked, key) per
    snapshot of one run, in order of env steps; the metric is success on Traffic Junction and
    soccer, steps taken on Predator-Prey (what the paper reports)."""
    out = []
    for name in os.listdir(run):
        snap = os.path.join(run, name)
        if not os.path.isfile(os.path.join(snap, "checkpoint.pt")):
            continue
        ev = evaluate(snap, episodes, num_envs)
        key = "steps" if metric_of(ev["env"]) == "charts/steps_taken" else "success"
        det, eff = ev["deterministic"], ev.get("efficiency_deterministic") or {}
        value = det["steps_taken"] if key == "steps" else det["success"]
        blocked = eff.get("blocked_steps" if key == "steps" else "blocked_success", float("nan"))
        out.append((ev["global_step"], value, blocked, key))
    return sorted(out)


def table(run: str, pts: list) -> str:
    key = pts[0][3]
    fmt = (lambda v: f"{v:.2f}") if key == "steps" else (lambda v: f"{100 * v:.1f}%")
    return "\n".join([
        f"{os.path.basename(run)}: deterministic {key} at each snapshot", "",
        "| env steps | " + " | ".join(f"{s / 1e6:.1f}M" for s, *_ in pts) + " |",
        "|---|" + "---|" * len(pts),
        f"| {key} | " + " | ".join(fmt(v) for _, v, _, _ in pts) + " |",
        f"| {key}, messages blocked | " + " | ".join(fmt(b) for _, _, b, _ in pts) + " |", ""])


def plot(curves: dict, out: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magicgnn.runs.plotting import save_figure

    fig, ax = plt.subplots(figsize=(6, 3.4))
    key = next(iter(curves.values()))[0][3]
    scale = 1.0 if key == "steps" else 100.0
    for run, pts in sorted(curves.items()):
        x = [p[0] / 1e6 for p in pts]
        line, = ax.plot(x, [p[1] * scale for p in pts], marker="o", ms=3, lw=1.3, label=run)
        ax.plot(x, [p[2] * scale for p in pts], ls="--", lw=1, color=line.get_color())
    ax.set_xlabel("env steps [M]")
    ax.set_ylabel("deterministic " + ("steps" if key == "steps" else "success [%]"))
    ax.set_title(title + " (dashed: messages blocked)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out, dpi=80)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", help="a folder of runs' snapshot folders: ROOT/<run>/<snapshot>/")
    ap.add_argument("--runs", nargs="+", metavar="NAME", help="only these runs")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--num-envs", type=int, default=100)
    ap.add_argument("--out", help="figure path (PNG); no figure without it")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # one core per evaluation, as the trainings
    if not os.path.isdir(args.root):
        ap.error(f"root: {args.root!r} is not a folder")
    if args.episodes < 1:
        ap.error(f"--episodes: expected a positive count, got {args.episodes}")
    runs = sorted(d for d in os.listdir(args.root) if os.path.isdir(os.path.join(args.root, d))
                  and (not args.runs or d in args.runs))
    curves = {}
    for name in runs:
        pts = points(os.path.join(args.root, name), args.episodes, args.num_envs)
        if pts:
            curves[name] = pts
            print(table(name, pts))
    if not curves:
        print(f"no snapshots with a checkpoint.pt under {args.root}", file=sys.stderr)
        return 1
    if args.out:
        plot(curves, args.out, os.path.basename(os.path.normpath(args.root)))
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
