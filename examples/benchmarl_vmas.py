"""MAPPO in BenchMARL on VMAS ``balance`` with three actors: MAGIC (MagicConfig), BenchMARL's MLP
and BenchMARL's GNN; learning curves side by side and frames per second.

    pip install "torch==2.13.0" -e ".[benchmarl]"
    python examples/benchmarl_vmas.py [--minutes 10] [--frames N] [--models magic,mlp,gnn]
        [--task balance] [--run-dir runs/benchmarl_vmas] [--figure PNG] [--seed 0]
        [--throughput R [--skip-training]]

Each actor trains for ``--minutes`` of wall time (or ``--frames`` frames, whichever comes first),
one after another, with the same MAPPO settings and the same critic (BenchMARL's MLP,
centralised). The actors:

* ``magic``: ``MagicConfig.get_from_yaml()`` (hidden 128, two rounds of GAT 4 x 32 then 1 head,
  both graphs learned by a scheduler, directed);
* ``mlp``: ``MlpConfig.get_from_yaml()`` (two layers of 256, tanh);
* ``gnn``: BenchMARL's GNN (``GraphConv`` over the complete graph) between two MLP layers of
  128, the pattern of BenchMARL's own ``SequenceModelConfig`` example (a lone ``GnnConfig`` maps
  observations straight to actions through one graph convolution).

Each run's BenchMARL folder (CSV logs) and ``checkpoint.pt`` (the policy's weights) go to
``RUN_DIR/<model>/``; ``RUN_DIR/curves.csv`` holds every iteration (model, iteration, frames,
seconds, mean return of the episodes that ended, graph density for MAGIC) and the figure shows
return against frames and against wall time. The mean training return of the last 5
iterations and the frames per second (collection + training, and collection alone, medians
over iterations) are printed for each model.
"""
import argparse
import csv
import io
import math
import os
import statistics
import sys
import time

import torch

from benchmarl.algorithms import MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models import GnnConfig, MlpConfig, SequenceModelConfig

from magicgnn.integrations.benchmarl import MagicConfig, MagicGraphLogger
from magicgnn.rl.checkpoint import write_atomic
from magicgnn.runs.plotting import save_figure

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--minutes", type=float, default=10.0, help="wall time per model")
ap.add_argument("--frames", type=int, default=100_000_000, help="frames per model (at most)")
ap.add_argument("--models", default="magic,mlp,gnn", help="comma-separated: magic, mlp, gnn")
ap.add_argument("--task", default="balance", help="a VMAS task of BenchMARL (balance, navigation, ...)")
ap.add_argument("--n-envs", type=int, default=100, help="VMAS worlds simulated together")
ap.add_argument("--frames-per-batch", type=int, default=6000, help="frames per iteration")
ap.add_argument("--minibatch", type=int, default=1000, help="PPO minibatch size (frames)")
ap.add_argument("--epochs", type=int, default=4, help="PPO passes over each batch")
ap.add_argument("--lr", type=float, default=3e-4)
ap.add_argument("--max-steps", type=int, default=None, help="episode length (task default: 100)")
ap.add_argument("--run-dir", default="runs/benchmarl_vmas")
ap.add_argument("--figure", default=None, help="PNG of the curves (default RUN_DIR/curves.png)")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--threads", type=int, default=1, help="torch threads")
ap.add_argument("--throughput", type=int, default=0, metavar="R",
                help="after training: R alternating rounds of MAGIC and GNN, 2 iterations of "
                     "--throughput-frames each; prints the median frames/s of the second iterations")
ap.add_argument("--throughput-frames", type=int, default=2000, help="frames per iteration there")
ap.add_argument("--skip-training", action="store_true", help="only the --throughput rounds")
args = ap.parse_args()
torch.set_num_threads(args.threads)
models = [m.strip() for m in args.models.split(",") if m.strip()]
unknown = sorted(set(models) - {"magic", "mlp", "gnn"})
if unknown:
    sys.exit(f"--models: unknown model(s) {unknown}; expected magic, mlp, gnn")


def actor_config(name: str):
    if name == "magic":
        return MagicConfig.get_from_yaml()
    if name == "mlp":
        return MlpConfig.get_from_yaml()
    import torch_geometric
    from torch import nn

    mlp = MlpConfig(num_cells=[128], activation_class=nn.Tanh, layer_class=nn.Linear)
    gnn = GnnConfig(topology="full", self_loops=False, gnn_class=torch_geometric.nn.conv.GraphConv,
                    gnn_kwargs={"aggr": "add"})
    return SequenceModelConfig(model_configs=[mlp, gnn, MlpConfig(num_cells=[128], activation_class=nn.Tanh,
                                                                  layer_class=nn.Linear)],
                               intermediate_sizes=[128, 128])


class TimeUp(KeyboardInterrupt):
    """Raised by Budget when the wall-time budget is spent (BenchMARL closes the run cleanly)."""


class Budget(Callback):
    """Records each iteration and stops the run after ``seconds`` of wall time."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds, self.rows = seconds, []
        self.start = self.trained = None

    def on_setup(self):
        self.start = self.trained = time.perf_counter()

    def on_batch_collected(self, batch):
        self.collected = time.perf_counter()
        self.collect_s = self.collected - self.trained
        self.frames = batch.numel()

    def on_train_end(self, training_td, group):
        now = time.perf_counter()
        exp = self.experiment
        density = [v for k, v in sorted(graph_log.last.items())] if graph_log.last else []
        self.rows.append({"iteration": len(self.rows), "frames": exp.total_frames,
                          "seconds": round(now - self.start, 3),
                          "mean_return": float(exp.mean_return),
                          "iteration_fps": self.frames / (now - self.trained),
                          "collection_fps": self.frames / self.collect_s,
                          "graph_density": ";".join(f"{d:.3f}" for d in density)})
        self.trained = now
        if now - self.start > self.seconds:
            raise TimeUp()


def run(name: str, sub: str = ""):
    folder = os.path.join(args.run_dir, sub, name)
    os.makedirs(folder, exist_ok=True)
    task = getattr(VmasTask, args.task.upper()).get_from_yaml()
    if args.max_steps is not None:
        task.config["max_steps"] = args.max_steps
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = args.frames
    cfg.on_policy_collected_frames_per_batch = args.frames_per_batch
    cfg.on_policy_n_envs_per_worker = args.n_envs
    cfg.on_policy_minibatch_size = args.minibatch
    cfg.on_policy_n_minibatch_iters = args.epochs
    cfg.lr = args.lr
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = ["csv"]
    cfg.create_json = False
    cfg.checkpoint_interval = 0
    cfg.save_folder = os.path.abspath(folder)
    budget = Budget(args.minutes * 60)
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=actor_config(name), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=args.seed, config=cfg, callbacks=[budget, graph_log])
    try:
        experiment.run()
    except TimeUp:
        pass
    policy = experiment.policy
    buf = io.BytesIO()
    torch.save(policy.state_dict(), buf)
    write_atomic(os.path.join(folder, "checkpoint.pt"), buf.getvalue())
    return budget.rows


def tail_return(rows, k=5):
    vals = [r["mean_return"] for r in rows[-k:] if not math.isnan(r["mean_return"])]
    return statistics.fmean(vals) if vals else float("nan")


os.makedirs(args.run_dir, exist_ok=True)
results = {}
for name in ([] if args.skip_training else models):
    graph_log = MagicGraphLogger()
    print(f"=== MAPPO + {name} on vmas/{args.task}: {args.minutes:g} min", flush=True)
    rows = run(name)
    results[name] = rows
    first = [r["mean_return"] for r in rows if not math.isnan(r["mean_return"])][:1]
    print(f"{name}: {len(rows)} iterations, {rows[-1]['frames'] if rows else 0} frames; mean return "
          f"before {first[0] if first else float('nan'):.2f} after {tail_return(rows):.2f} "
          f"(last 5 iterations); frames/s "
          f"{statistics.median(r['iteration_fps'] for r in rows) if rows else float('nan'):.0f} "
          f"(collection alone "
          f"{statistics.median(r['collection_fps'] for r in rows) if rows else float('nan'):.0f})",
          flush=True)

if args.throughput:
    # interleaved, so that both models see the same machine load; iteration 1 (the second)
    # is timed, iteration 0 holds the warm-up
    args.frames_per_batch, args.frames, args.minutes = args.throughput_frames, 2 * args.throughput_frames, 1e9
    fps = {"magic": [], "gnn": []}
    collect = {"magic": [], "gnn": []}
    for r in range(args.throughput):
        for name in fps:
            graph_log = MagicGraphLogger()
            rows = run(name, sub="throughput")
            fps[name].append(rows[-1]["iteration_fps"])
            collect[name].append(rows[-1]["collection_fps"])
            print(f"throughput round {r}: {name} {fps[name][-1]:.0f} frames/s "
                  f"(collection alone {collect[name][-1]:.0f})", flush=True)
    m = {k: statistics.median(v) for k, v in fps.items()}
    c = {k: statistics.median(v) for k, v in collect.items()}
    print(f"| actor | frames/s (collection + training) | frames/s (collection) |\n|---|---|---|\n"
          f"| MAGIC | {m['magic']:.0f} | {c['magic']:.0f} |\n| GNN | {m['gnn']:.0f} | {c['gnn']:.0f} |\n"
          f"MAGIC / GNN: {m['magic'] / m['gnn']:.2f} (collection {c['magic'] / c['gnn']:.2f}); "
          f"medians of {args.throughput} rounds of {args.throughput_frames} frames", flush=True)

if not results:
    sys.exit(0)
table = os.path.join(args.run_dir, "curves.csv")
buf = io.StringIO()
fields = ["model", "iteration", "frames", "seconds", "mean_return", "iteration_fps",
          "collection_fps", "graph_density"]
w = csv.DictWriter(buf, fieldnames=fields)
w.writeheader()
for name, rows in results.items():
    for r in rows:
        w.writerow({"model": name, **r})
write_atomic(table, buf.getvalue().encode())

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print(f"curves in {table} (matplotlib not installed: no figure)")
else:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    labels = {"magic": "MAGIC (MagicConfig)", "mlp": "BenchMARL MLP", "gnn": "BenchMARL GNN"}
    for name, rows in results.items():
        ok = [r for r in rows if not math.isnan(r["mean_return"])]
        axes[0].plot([r["frames"] for r in ok], [r["mean_return"] for r in ok], label=labels[name])
        axes[1].plot([r["seconds"] / 60 for r in ok], [r["mean_return"] for r in ok], label=labels[name])
    axes[0].set_xlabel("frames")
    axes[1].set_xlabel("wall time (min, 1 CPU thread)")
    axes[0].set_ylabel("mean training episode return")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"MAPPO on VMAS {args.task} (BenchMARL), actor: MAGIC vs MLP vs GNN, seed {args.seed}")
    fig.tight_layout()
    out = args.figure or os.path.join(args.run_dir, "curves.png")
    save_figure(fig, out, dpi=110)  # atomic
    print(f"curves: {out} and {table}")
