"""Env steps per second of the batched grid worlds beside a one-environment-at-a-time loop.

For each preset and batch size B, both forms run the same step (same settings, random actions,
same-step autoreset, observations built in full): the batched env of ``magicgnn.envs`` and
``tests/envs/reference_loop.py`` (per-agent Python loops, one env after another, the way the
original code is written). Env steps/s counts B environment steps per batched step. Each rate is
the median of ``--repeats`` timed runs of about ``--seconds`` each, all in this one process,
pinned to one CPU core and one thread. Time is this thread's CPU time (``time.thread_time``), so
the time slices other processes take on a shared machine do not count (their cache pollution
still does). The two forms run alternately; the speed-up is the median of the ratios of adjacent
runs, which cancels most of the remaining drift of the machine's load.

    python -m benchmarks.bench_envs                      # all five presets, B in 1, 16, 256
    python -m benchmarks.bench_envs --presets predator_prey_5 --batch-sizes 256 --seconds 0.5
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


import numpy as np  # noqa: E402

from benchmarks._timing import bench_parser, pin_to_core, print_table, timed_rate  # noqa: E402
from magicgnn.envs import make  # noqa: E402
# the per-agent loop versions: the tests' oracle
from tests.envs.reference_loop import LoopBatch, LoopPredatorPrey, LoopTrafficJunction  # noqa: E402

PRESETS = ("predator_prey_5", "predator_prey_10", "traffic_junction_easy", "traffic_junction_medium",
           "traffic_junction_hard")


def loop_env(name: str, num_envs: int, seed: int) -> LoopBatch:
    config = make(name).config
    cls = LoopPredatorPrey if name.startswith("predator_prey") else LoopTrafficJunction
    return LoopBatch([cls(config, seed=seed + b) for b in range(num_envs)])


def bench(name: str, num_envs: int, seconds: float, repeats: int, seed: int = 0) -> tuple[float, float, float]:
    """Median batched and loop env steps/s, and the median ratio of adjacent runs."""
    batched = make(name, num_envs=num_envs, seed=seed)
    batched.reset()
    ref = loop_env(name, num_envs, seed)
    ref.reset()
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, batched.num_actions, size=(64, num_envs, batched.num_agents))
    rates = {"batched": [], "loop": []}
    for _ in range(repeats):  # interleaved, so that both see the same machine load
        rates["batched"].append(timed_rate(batched.step, actions, num_envs, seconds))
        rates["loop"].append(timed_rate(ref.step, actions, num_envs, seconds))
    ratios = np.array(rates["batched"]) / np.array(rates["loop"])
    return float(np.median(rates["batched"])), float(np.median(rates["loop"])), float(np.median(ratios))


def main(argv=None) -> None:
    parser = bench_parser(__doc__.splitlines()[0], seconds=0.2, repeats=5,
                          seconds_help="length of one timed run [s]")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS))
    args = parser.parse_args(argv)
    where = pin_to_core(args.core)
    print(f"numpy {np.__version__}, {where}, median of {args.repeats} runs of ~{args.seconds} CPU s\n")
    print_table(args, args.presets, ("preset", "B", "batched steps/CPU s", "loop steps/CPU s", "speed-up"),
                bench, ("{:,.0f}", "{:,.0f}", "{:.1f}x"))


if __name__ == "__main__":
    main()
