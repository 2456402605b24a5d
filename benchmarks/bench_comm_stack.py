"""Forward + backward time of the paper's two-round CommStack, dense vs sparse form, and the
dense form with GATv2 scores (``attention="gatv2"``) against the paper's GAT scores.

Setting (paper §4, Predator-Prey): messages of 128, 2 rounds (4 heads x 32 concatenated, then
1 head, 128), both graphs learned, scheduler encoder 32 x 8 heads, batch 64 environments, all
agents alive, training mode (Gumbel sampling). One CPU thread. Each cell is the median of several
repeats after one warm-up, the three stacks alternating; fewer repeats for large N (at least 3).

    python benchmarks/bench_comm_stack.py [--n 3 5 10 20 50 100] [--batch 64] [--budget 2.0]
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from magicgnn.nn import CommStack


def time_step(stack: CommStack, x: torch.Tensor, mask: torch.Tensor) -> float:
    start = time.perf_counter()
    out, graphs = stack(x, mask)
    out.square().mean().backward()
    stack.zero_grad(set_to_none=True)
    return time.perf_counter() - start


def bench(n: int, batch: int, budget: float, max_repeats: int) -> dict:
    """Median seconds per form; the forms alternate within each repeat, so both see the same
    background load (the machine may be shared)."""
    torch.manual_seed(0)
    dense = CommStack(128, 128, form="dense").train()
    sparse = CommStack(128, 128, form="sparse").train()
    sparse.load_state_dict(dense.state_dict())
    gatv2 = CommStack(128, 128, form="dense", attention="gatv2").train()
    stacks = {"dense": dense, "sparse": sparse, "gatv2": gatv2}
    x = torch.randn(batch, n, 128)
    mask = torch.ones(batch, n, dtype=torch.bool)
    first = {k: time_step(s, x, mask) for k, s in stacks.items()}  # warm-up
    cost = sum(first.values())
    if cost >= budget:  # a slow cell: keep the warm-up as a sample, median of 3
        times = {k: [v] for k, v in first.items()}
        repeats = 2
    else:
        times = {k: [] for k in stacks}
        repeats = int(min(max_repeats, max(3, budget / max(cost, 1e-6))))
    for _ in range(repeats):
        for k, s in stacks.items():
            times[k].append(time_step(s, x, mask))
    return {k: statistics.median(v) for k, v in times.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[3, 5, 10, 20, 50, 100])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--budget", type=float, default=2.0, help="seconds per cell (approx.)")
    parser.add_argument("--max-repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)

    print(f"CommStack(128, 128) paper setting, forward + backward, batch {args.batch}, "
          f"1 thread, torch {torch.__version__}; median ms")
    print(f"{'N':>5} | {'dense ms':>10} | {'sparse ms':>10} | {'sparse/dense':>12} | "
          f"{'dense us/(B*N^2)':>16} | {'gatv2 ms':>10} | {'gatv2/dense':>11}")
    print("-" * 96)
    for n in args.n:
        t = bench(n, args.batch, args.budget, args.max_repeats)
        d, s, v2 = t["dense"], t["sparse"], t["gatv2"]
        per_pair = d * 1e6 / (args.batch * n * n)
        print(f"{n:>5} | {d * 1e3:>10.2f} | {s * 1e3:>10.2f} | {s / d:>12.2f} | {per_pair:>16.3f}"
              f" | {v2 * 1e3:>10.2f} | {v2 / d:>11.2f}", flush=True)


if __name__ == "__main__":
    main()
