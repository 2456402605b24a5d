"""How one MAGIC communication step scales with the team: dense (all N² pairs) against sparse
(candidate edges from a communication radius), forward + backward, N = 10 to 10,000 agents.

One step = candidate graph from positions (sparse only) -> scheduler (GAT encoder + pair MLP +
straight-through Gumbel edges) -> one graph-attention round over the sampled graph -> a loss,
backward. Messages of 64, scheduler encoder 32 x 4 heads, GAT 4 heads x 16. B = 4 environments,
positions uniform in a square sized so that an agent has about 8 others within the radius 1.
The dense form multiplies its [B, N, N] graph by the radius mask, so both forms compute a graph
on the same candidates (the dense scheduler's encoder still reads every pair). Training mode,
one thread, each configuration in a fresh process (so its peak resident memory is its own);
the median of several repeats after a warm-up. The dense form is skipped where its pair
tensors alone would pass --dense-limit-gb.

``--forms policy``: the whole MAGIC policy (``candidate_graph="radius:1"``, two rounds, hidden
64) as the trainer runs a step of it: forward, the collector's graph statistics
(``_GraphTally``), and backward of the log-probabilities plus the expected edge count (a
communication cost's term). It shows what the policy's output costs beside the layers: graphs
returned dense, ``[R, B, N, N]``, made the step O(B N²) in memory; on the candidate edges,
``[R, E]``, it stays linear in them.

    python benchmarks/bench_scaling.py [--n 10 100 1000 10000] [--batch 4] [--csv out.csv]
        [--plot out.png] [--forms dense sparse policy]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time

NEIGHBOURS = 8  # expected agents within the radius
HIDDEN, ENC, ENC_HEADS, HEADS = 64, 32, 4, 4


def side(n: int) -> float:
    """Square side that gives about NEIGHBOURS agents within radius 1 at density n / side²."""
    return math.sqrt(n * math.pi / NEIGHBOURS)


def dense_bytes(n: int, batch: int) -> float:
    """The largest pair tensors of the dense step (the pair MLP's [B, N, N, 16] hidden layers
    and their gradients, the encoder's and the GAT's [B, N, N, heads] scores), in bytes."""
    return batch * n * n * 4.0 * (2 * 16 * 3 + 2 * (ENC_HEADS + HEADS) * 4)


def run_one(form: str, n: int, batch: int, repeats: int) -> dict:
    import torch

    from magicgnn.nn import (DenseDiffGATConv, DiffGATConv, Scheduler, SparseScheduler,
                             radius_graph)

    torch.set_num_threads(1)
    torch.manual_seed(0)
    pos = torch.rand(batch, n, 2) * side(n)
    x = torch.randn(batch, n, HIDDEN)
    if form == "policy":
        return _run_policy(n, batch, repeats, pos)
    if form == "dense":
        sched = Scheduler(HIDDEN, encoder_channels=ENC, encoder_heads=ENC_HEADS).train()
        conv = DenseDiffGATConv(HIDDEN, HIDDEN // HEADS, heads=HEADS).train()

        def step():
            d2 = ((pos.unsqueeze(2) - pos.unsqueeze(1)) ** 2).sum(-1)
            cand = (d2 <= 1.0).to(x.dtype)  # [B, N, N] the radius mask
            adj = sched(x) * cand
            conv(x, adj).square().mean().backward()
            return float(cand.sum())
    else:
        sched = SparseScheduler(HIDDEN, encoder_channels=ENC, encoder_heads=ENC_HEADS).train()
        conv = DiffGATConv(HIDDEN, HIDDEN // HEADS, heads=HEADS).train()
        xf = x.reshape(batch * n, HIDDEN)

        def step():
            e = radius_graph(pos, 1.0, loop=True)
            w = sched(xf, e)
            conv(xf, e, w).square().mean().backward()
            return float(e.shape[1])

    edges = step()  # warm-up
    times = []
    for _ in range(repeats):
        sched.zero_grad(set_to_none=True)
        conv.zero_grad(set_to_none=True)
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"form": form, "n": n, "batch": batch, "ms": 1e3 * statistics.median(times),
            "edges_per_agent": edges / (batch * n), "peak_mb": peak_kb / 1024.0}


def _run_policy(n: int, batch: int, repeats: int, pos) -> dict:
    """``run_one`` of the ``policy`` form: MAGIC on a radius graph, a trainer's step of it."""
    import torch

    from magicgnn import policies
    from magicgnn.rl.rollout import _GraphTally, act

    obs_dim = 16
    pol = policies.make("magic", obs_dim, 5, hidden_size=HIDDEN, candidate_graph="radius:1").train()
    obs, alive = torch.randn(batch, n, obs_dim), torch.ones(batch, n, dtype=torch.bool)

    def step():
        res = act(pol, obs, pol.initial_state(batch, n), alive, positions=pos)
        tally = _GraphTally(pairs=torch.zeros(()))
        tally.add(res, alive, False)
        (res.log_prob.sum() + tally.prob_sum.sum()).backward()
        return float(res.candidate_edges.sum())

    edges = step()  # warm-up
    times = []
    for _ in range(repeats):
        pol.zero_grad(set_to_none=True)
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"form": "policy", "n": n, "batch": batch, "ms": 1e3 * statistics.median(times),
            "edges_per_agent": edges / (batch * n), "peak_mb": peak_kb / 1024.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--dense-limit-gb", type=float, default=8.0)
    ap.add_argument("--csv", help="also write the table as CSV")
    ap.add_argument("--plot", help="also draw time per agent and peak memory against N (PNG)")
    ap.add_argument("--forms", nargs="+", choices=("dense", "sparse", "policy"),
                    default=["dense", "sparse"], help="what to time (default: the two layer forms)")
    ap.add_argument("--one", nargs=3, metavar=("FORM", "N", "REPEATS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:  # a child process: one configuration, JSON on stdout
        form, n, reps = args.one
        print(json.dumps(run_one(form, int(n), args.batch, int(reps))))
        return
    rows = []
    for n in args.n:
        for form in args.forms:
            if form == "dense" and dense_bytes(n, args.batch) > args.dense_limit_gb * 2**30:
                rows.append({"form": form, "n": n, "batch": args.batch, "ms": math.nan,
                             "edges_per_agent": math.nan, "peak_mb": math.nan,
                             "note": f"skipped: ~{dense_bytes(n, args.batch) / 2**30:.0f} GB of pair tensors"})
                continue
            reps = 7 if n <= 1000 else 3
            out = subprocess.run([sys.executable, __file__, "--batch", str(args.batch), "--one",
                                  form, str(n), str(reps)], capture_output=True, text=True,
                                 env=dict(os.environ, OMP_NUM_THREADS="1"))
            if out.returncode != 0:
                rows.append({"form": form, "n": n, "batch": args.batch, "ms": math.nan,
                             "edges_per_agent": math.nan, "peak_mb": math.nan,
                             "note": f"failed: {out.stderr.strip().splitlines()[-1][:80]}"})
                continue
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"{'N':>7} {'form':>7} {'edges/agent':>12} {'ms/step':>10} {'us/agent':>10} {'peak MB':>9}  note")
    for r in rows:
        per_agent = 1e3 * r["ms"] / (r["batch"] * r["n"])
        print(f"{r['n']:>7} {r['form']:>7} {r['edges_per_agent']:>12.1f} {r['ms']:>10.1f} "
              f"{per_agent:>10.2f} {r['peak_mb']:>9.0f}  {r.get('note', '')}")
    if args.csv:
        import csv

        from magicgnn.rl.checkpoint import write_atomic

        keys = ["n", "form", "batch", "edges_per_agent", "ms", "peak_mb", "note"]
        import io
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
        write_atomic(args.csv, buf.getvalue().encode())
        print(f"wrote {args.csv}")
    if args.plot:
        plot(rows, args.plot)


def plot(rows, path: str) -> None:
    """Log-log: microseconds per agent and peak memory against N, one line per form."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magicgnn.runs.plotting import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for form, style in (("dense", "o--"), ("sparse", "s-")):
        pts = [r for r in rows if r["form"] == form and not math.isnan(r["ms"])]
        ns = [r["n"] for r in pts]
        axes[0].plot(ns, [1e3 * r["ms"] / (r["batch"] * r["n"]) for r in pts], style, label=form)
        axes[1].plot(ns, [r["peak_mb"] for r in pts], style, label=form)
    for ax, label in zip(axes, ("microseconds per agent (forward + backward)", "peak memory (MB)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("agents per environment N", fontsize=8)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("one MAGIC communication step, B = 4, ~8 candidates per agent: all pairs (dense) vs radius candidates (sparse)",
                 fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
