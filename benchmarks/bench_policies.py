"""Forward + backward time per environment step of every policy, batched vs one env at a time.

For each policy and N agents: one training step's work on B environments -- forward, a
policy-gradient loss on sampled actions (plus the value loss and the gate's log-probability),
backward -- done two ways:

* **batched**: float32, all B environments in one call (this package);
* **loop**: the same module in float64, called B times with a batch of one environment, then one
  backward on the summed loss -- the way the original code runs (float64, one env per process).

Times are the CPU time of the benchmark's thread (``time.thread_time``; 1 torch thread), which
hardly moves when other jobs share the cores, unlike the wall clock.

The loop column runs *our* vectorised layers one env at a time; the original code is slower
still where it also loops over agents, agent pairs or heads (GA-Comm, its GAT layer). The
``x commnet`` column is the batched time over CommNet's batched time at the same N, measured in
the same run (CommNet is timed first whenever it is listed).

Usage::

    python benchmarks/bench_policies.py                 # N in {5, 10, 20}, B = 64, all policies
    python benchmarks/bench_policies.py --agents 5 --policies magic gacomm --repeats 3
"""
from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from magicgnn import policies


def step_loss(policy, obs, state):
    out = policy(obs, state)
    actions = torch.distributions.Categorical(logits=out.logits.detach()).sample()
    logp = torch.log_softmax(out.logits, -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    if out.aux_log_prob is not None:
        logp = logp + out.aux_log_prob
    adv = torch.ones_like(out.value)
    return -(logp * adv).sum() + 0.01 * ((out.value - adv) ** 2).sum()


def open_state(policy, B, N, dtype):
    """A mid-episode state: random memory and (for gated policies) every gate open, so the
    communication path is exercised as it is on most steps."""
    return tuple(torch.ones(B, N, dtype=dtype) if s.dim() == 2 else torch.randn(*s.shape, dtype=dtype)
                 for s in policy.initial_state(B, N))


def time_it(fn, repeats):
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()  # CPU time of this thread: robust when other jobs share the cores
        fn()
        times.append(time.thread_time() - t0)
    return statistics.median(times)


def bench(name, N, B, obs_dim, num_actions, repeats):
    torch.manual_seed(0)
    p32 = policies.make(name, obs_dim, num_actions).train()
    p64 = copy.deepcopy(p32).double()
    obs = torch.randn(B, N, obs_dim)
    st32 = open_state(p32, B, N, torch.float32)
    obs64 = obs.double()
    st64 = tuple(s.double() for s in st32)

    def batched():
        p32.zero_grad(set_to_none=True)
        step_loss(p32, obs, st32).backward()

    def loop():
        p64.zero_grad(set_to_none=True)
        loss = sum(step_loss(p64, obs64[b:b + 1], tuple(s[b:b + 1] for s in st64))
                   for b in range(B))
        loss.backward()

    return time_it(batched, repeats), time_it(loop, max(1, repeats // 2))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=policies.available())
    ap.add_argument("--agents", nargs="+", type=int, default=[5, 10, 20])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--obs-dim", type=int, default=128)
    ap.add_argument("--actions", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5, help="median of this many (loop: half)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    print(f"forward+backward of one step on B={args.batch} envs, obs_dim={args.obs_dim}, "
          f"default options (hidden 128), 1 thread, CPU time of the thread; median of {args.repeats} (loop: "
          f"{max(1, args.repeats // 2)})")
    print(f"{'policy':<14}{'N':>4}{'batched f32 ms':>16}{'us/env-step':>13}"
          f"{'loop f64 ms':>13}{'us/env-step':>13}{'speed-up':>10}{'x commnet':>11}")
    names = sorted(args.policies, key=lambda n: n != "commnet")  # the reference first
    commnet = {}
    for name in names:
        for N in args.agents:
            tb, tl = bench(name, N, args.batch, args.obs_dim, args.actions, args.repeats)
            if name == "commnet":
                commnet[N] = tb
            ratio = f"{tb / commnet[N]:>10.1f}x" if N in commnet else f"{'-':>11}"
            print(f"{name:<14}{N:>4}{tb * 1e3:>16.2f}{tb / args.batch * 1e6:>13.1f}"
                  f"{tl * 1e3:>13.1f}{tl / args.batch * 1e6:>13.1f}{tl / tb:>9.1f}x{ratio}",
                  flush=True)


if __name__ == "__main__":
    main()
