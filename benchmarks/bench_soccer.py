"""Throughput of the batched 3-vs-2 soccer simulator (``soccer_3v2``).

Steps B environments with uniformly random actions (drawn beforehand, so only the simulator is
timed, autoresets included) and prints environment steps per second, the median of several
repeats, with the default (v0) settings, all observation options, and ``GRF_CALIBRATED``. For
scale: the real Google Research Football engine runs this scenario at about 195-265 steps/s on
one idle core (docs/envs/soccer.md).

Usage::

    python benchmarks/bench_soccer.py [--steps 300] [--repeats 5] [--batch 1 16 256]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from magicgnn.envs import make
from magicgnn.envs.soccer import GRF_CALIBRATED

GRF_STEPS_PER_SECOND = 265.0


def steps_per_second(num_envs: int, steps: int, repeats: int, **overrides) -> tuple[float, float]:
    env = make("soccer_3v2", num_envs=num_envs, seed=0, **overrides)
    env.reset()
    actions = np.random.default_rng(0).integers(0, env.num_actions, size=(steps, num_envs, env.num_agents))
    for a in actions[: min(20, steps)]:                       # warm-up
        env.step(a)
    rates, call_us = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        dt = time.perf_counter() - t0
        rates.append(num_envs * steps / dt)
        call_us.append(dt / steps * 1e6)
    return float(np.median(rates)), float(np.median(call_us))


def main() -> None:
    try:  # the simulator is numpy only; keep torch (if a caller imported it) to one thread
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 256])
    args = parser.parse_args()

    print(f"soccer_3v2, random actions, {args.steps} steps x {args.repeats} repeats (median)")
    print(f"{'B':>5} {'observation':>14} {'env steps/s':>12} {'us / step()':>12} {'x GRF (265/s)':>14}")
    for B in args.batch:
        for label, overrides in (("25 (default)", {}), ("50 (all opts)", dict(include_velocities=True, include_sticky_actions=True)),
                                 ("25 calibrated", GRF_CALIBRATED)):
            rate, us = steps_per_second(B, args.steps, args.repeats, **overrides)
            print(f"{B:>5} {label:>14} {rate:>12,.0f} {us:>12,.1f} {rate / GRF_STEPS_PER_SECOND:>14,.0f}")


if __name__ == "__main__":
    main()
