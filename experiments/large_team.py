"""The learning result at scale: 50 predators with a communication range.

    python -m experiments.large_team train [--steps 150000] [--seeds 0 1 2] [--root runs/scale]
    python -m experiments.large_team report [--root runs/scale] [--episodes 200]

Predator-Prey on a 12x12 grid with 50 predators, vision 0 (a predator sees only its own cell and
knows its coordinates), one prey, 20 steps; the "mixed" reward, so the return (summed over the
predators) counts how many predator-steps were spent off the prey. Three methods at equal env
steps, each trained with the paper's algorithm, ``hidden_size`` 64:

* ``magic``: MAGIC on radius-3 candidates (``candidate_graph="radius:3"``, learned schedulers);
* ``gnn``: the same rounds on the same radius graph without scheduler (``graphs`` complete on
  the candidates): the ``from_pos`` topology of BenchMARL's ``GnnConfig``, built from this
  library's GAT layers (BenchMARL's own model is not run here);
* ``mlp``: no communication (``no_comm``).

``train`` runs them one after another (two at a time use both cores of this machine: start two
``train`` with different ``--seeds``). ``report`` evaluates every final checkpoint, with and
without messages (stochastic, the same episodes), and writes ``docs/results/large_team.csv``
and ``docs/figures/large_team_curves.png``.
"""
from __future__ import annotations

import argparse
import csv
import io
import os
import subprocess
import sys

import numpy as np

ENV = ["predator_prey", "--env-opt", "dim=12", "n_predators=50", "vision=0", "max_steps=20",
       "observation=coordinates"]
METHODS = {
    "magic": ["--policy", "magic", "--policy-opt", "hidden_size=64", "candidate_graph=radius:3"],
    "gnn": ["--policy", "magic", "--policy-opt", "hidden_size=64", "candidate_graph=radius:3",
            'graphs=["complete","complete"]'],
    "mlp": ["--policy", "no_comm", "--policy-opt", "hidden_size=64"],
}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CSV = os.path.join(ROOT, "docs", "results", "large_team.csv")
FIGURE = os.path.join(ROOT, "docs", "figures", "large_team_curves.png")
FIELDS = ("method", "seed", "env_steps", "wall_s", "return", "return_se", "blocked_return",
          "blocked_return_se", "density", "density_candidates", "episodes")


def run_dir(root: str, method: str, seed: int) -> str:
    return os.path.join(root, f"pp50_{method}_seed{seed}")


def train(args) -> None:
    for seed in args.seeds:
        for method in args.methods:
            cmd = [sys.executable, "-m", "magicgnn", "train", *ENV, *METHODS[method],
                   "--num-envs", "32", "--rollout-steps", "20", "--total-steps", str(args.steps),
                   "--seed", str(seed), "--threads", "1", "--no-progress", "--force",
                   "--run-dir", run_dir(args.root, method, seed)]
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=True)


def evaluate_run(path: str, episodes: int) -> dict:
    """The final checkpoint's return with and without messages, on the same episodes."""
    import torch

    from magicgnn.runs import load_trained
    from magicgnn.rl.evaluate import evaluate

    torch.set_num_threads(1)
    _, env, policy, ck = load_trained(path, num_envs=50, seed=4242)
    with_msgs = evaluate(policy, env, episodes=episodes, seed=4242)
    blocked = evaluate(policy, env, episodes=episodes, seed=4242, comm_blocked=True)
    env.close()
    mean = lambda xs: float(np.mean(xs)) if xs else float("nan")
    return {"env_steps": int(ck["global_step"]), "return": with_msgs.episodic_return,
            "return_se": with_msgs.episodic_return_stderr,
            "blocked_return": blocked.episodic_return,
            "blocked_return_se": blocked.episodic_return_stderr,
            "density": mean(with_msgs.density),
            "density_candidates": mean(with_msgs.density_candidates),
            "episodes": with_msgs.episodes}


def wall_time(path: str) -> float:
    with open(os.path.join(path, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["wall_time"]) if rows else float("nan")


def curves(path: str, metric: str = "charts/episodic_return"):
    with open(os.path.join(path, "metrics.csv")) as f:
        rows = [r for r in csv.DictReader(f) if r.get(metric) not in (None, "", "nan")]
    return (np.array([float(r["global_step"]) for r in rows]),
            np.array([float(r[metric]) for r in rows]))


def report(args) -> None:
    from magicgnn.rl.checkpoint import write_atomic

    rows = []
    for method in args.methods:
        for seed in args.seeds:
            path = run_dir(args.root, method, seed)
            if not os.path.isfile(os.path.join(path, "checkpoint.pt")):
                print(f"skipped (no checkpoint): {path}", flush=True)
                continue
            row = {"method": method, "seed": seed, "wall_s": wall_time(path),
                   **evaluate_run(path, args.episodes)}
            rows.append(row)
            print(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in row.items()), flush=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(rows)
    write_atomic(CSV, buf.getvalue().encode())
    print(f"wrote {CSV}")
    summary(rows)
    plot(args)


def summary(rows: list) -> None:
    """Mean ± standard error over seeds, per method."""
    print("| method | seeds | env steps | wall time (min) | return | return, messages blocked | "
          "density (candidates) |")
    print("|---|---|---|---|---|---|---|")
    for method in METHODS:
        mine = [r for r in rows if r["method"] == method]
        if not mine:
            continue
        fmt = lambda k, nd=2: "{:.{nd}f} ± {:.{nd}f}".format(*_mean_se([r[k] for r in mine]), nd=nd)
        dens = ("-" if method == "mlp" else
                f"{np.mean([r['density'] for r in mine]):.3f} "
                f"({np.mean([r['density_candidates'] for r in mine]):.3f})")
        print(f"| {method} | {len(mine)} | {int(np.mean([r['env_steps'] for r in mine])):,} | "
              f"{np.mean([r['wall_s'] for r in mine]) / 60:.1f} | {fmt('return')} | "
              f"{fmt('blocked_return')} | {dens} |")


def _mean_se(xs) -> tuple:
    xs = np.asarray(xs, dtype=float)
    se = float(xs.std(ddof=1) / np.sqrt(len(xs))) if len(xs) > 1 else float("nan")
    return float(xs.mean()), se


def plot(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for method, color in zip(METHODS, ("C0", "C1", "C2")):
        series = [curves(run_dir(args.root, method, s)) for s in args.seeds
                  if os.path.isfile(os.path.join(run_dir(args.root, method, s), "metrics.csv"))]
        if not series:
            continue
        grid = np.linspace(0, min(x[-1] for x, _ in series), 60)
        ys = np.stack([np.interp(grid, x, np.convolve(y, np.ones(5) / 5, mode="same"))
                       for x, y in series])
        m, se = ys.mean(0), ys.std(0, ddof=1) / np.sqrt(len(ys)) if len(ys) > 1 else 0 * ys[0]
        ax.plot(grid, m, color=color, label=f"{method} ({len(series)} seeds)")
        ax.fill_between(grid, m - se, m + se, color=color, alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("episodic return (50 predators)")
    ax.set_title("PP 12x12, 50 predators, radius-3 candidates")
    ax.legend()
    fig.tight_layout()
    tmp = FIGURE + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, FIGURE)
    print(f"wrote {FIGURE}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("command", choices=["train", "report"])
    ap.add_argument("--root", default="runs/scale")
    ap.add_argument("--steps", type=int, default=150_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args(argv)
    (train if args.command == "train" else report)(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
