"""Training throughput of MAGIC on ``predator_prey_5`` (or another preset's env and policy,
``--preset``): env steps per second of whole updates (collection + update), with 1 and 2
processes, and where the time goes.

    python benchmarks/bench_training.py                       # the default table
    python benchmarks/bench_training.py --num-envs 128 --setups 1x1 2x1 --updates 5
    python benchmarks/bench_training.py --preset pp10 --num-envs 128 --setups 1x1 2x1
    python benchmarks/bench_training.py --preset pp5_mappo --policy gacomm --num-envs 64 --setups 1x1

Each configuration runs in a fresh process (``torchrun --standalone`` for 2 processes, gloo),
``PROCESSESxTHREADS`` (torch threads per process), the preset's algorithm and model
(``--policy``: another policy, with its default options); ``B/proc`` environments per process,
so an update has ``procs * B * T`` env steps. One warm-up update, then ``--updates`` measured
ones; the table shows medians over those. Columns: env,
forward (policy during collection, incl. the bootstrap value), backward, optimizer (gradient
all-reduce, norm and RMSprop step), all in seconds per update on process 0; cpu s is the CPU
time of process 0's main thread per update (``time.thread_time``: unlike the wall-clock columns
it hardly moves when other jobs share the cores; ``steps/cpu-s`` = steps per process / cpu s);
peak RSS is the largest resident set of the processes (``getrusage``).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def worker(args):
    import torch

    torch.set_num_threads(args.threads)
    from magicgnn import envs, policies
    from magicgnn.rl import distributed, presets
    from magicgnn.rl.trainer import Trainer

    ctx = distributed.init()
    preset = presets.get(args.preset)
    B = args.num_envs * ctx.world_size
    cfg = preset.config(num_envs=B, rollout_steps=args.rollout_steps, progress=False,
                        total_steps=B * args.rollout_steps * (args.updates + 1))
    env = envs.make(preset.env, num_envs=args.num_envs, seed=ctx.rank, **preset.env_options)
    torch.manual_seed(0)
    # --policy: another policy (its defaults) trained with the preset's env and algorithm
    name, opts = (args.policy, {}) if args.policy else (preset.policy, preset.policy_options)
    policy = policies.make(name, env.obs_dim, env.num_actions, **opts)
    trainer = Trainer(env, policy, cfg, dist_ctx=ctx)
    trainer._seed_everything()
    trainer.collector.reset(seed=trainer.seed)
    rows, cpu = [], []
    for _ in range(args.updates + 1):
        t0 = time.thread_time()  # CPU time of this thread: robust when the machine is shared
        rows.append(trainer.train_one_update())
        cpu.append(time.thread_time() - t0)
    rows, cpu = rows[1:], cpu[1:]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # MB (Linux: KiB)
    peaks = ctx.all_gather_object(peak)
    if ctx.is_main:
        med = lambda k: statistics.median(r[k] for r in rows)
        out = {k: med(k) for k in ("perf/env_steps_per_s", "perf/time_env", "perf/time_forward",
                                   "perf/time_backward", "perf/time_optimizer", "perf/time_update")}
        out["peak_rss_mb"] = max(peaks)
        out["cpu_s"] = statistics.median(cpu)
        with open(args.out, "w") as f:
            json.dump(out, f)
    ctx.close()


def run_config(procs, threads, num_envs, rollout_steps, updates, preset="pp5", policy=None):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.json")
        script = [os.path.abspath(__file__), "--worker", "--preset", preset, "--num-envs", str(num_envs),
                  "--rollout-steps", str(rollout_steps), "--updates", str(updates), "--out", out,
                  "--threads", str(threads)] + (["--policy", policy] if policy else [])
        if procs == 1:
            cmd = [sys.executable] + script
        else:
            cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
                   f"--nproc_per_node={procs}"] + script
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        with open(out) as f:
            return json.load(f)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", action="store_true")
    ap.add_argument("--preset", default="pp5", help="env, policy and algorithm of this preset")
    ap.add_argument("--policy", help="another registered policy (with its default options) "
                                     "instead of the preset's")
    ap.add_argument("--out")
    ap.add_argument("--num-envs", type=int, nargs="+", default=[64, 128, 256],
                    help="environments per process")
    ap.add_argument("--rollout-steps", type=int, default=20)
    ap.add_argument("--updates", type=int, default=4)
    ap.add_argument("--setups", nargs="+", default=["1x1", "1x2", "2x1"],
                    help="PROCESSESxTHREADS per process")
    ap.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        args.num_envs = args.num_envs[0]
        return worker(args)
    from magicgnn.rl import presets

    pre = presets.get(args.preset)
    if args.policy:
        from magicgnn import policies

        if args.policy not in policies.available():
            ap.error(f"--policy: expected one of {sorted(policies.available())}, got {args.policy!r}")
    print(f"{args.policy or pre.policy} ({args.preset} preset) on {pre.env}, {pre.config().algo} algorithm; "
          f"T = {args.rollout_steps} steps per update, medians of {args.updates} updates")
    head = (f"{'procs':>5} {'thr':>3} {'B/proc':>6} {'steps/upd':>9} {'env steps/s':>11} {'env s':>7} "
            f"{'fwd s':>7} {'bwd s':>7} {'opt s':>7} {'cpu s':>7} {'steps/cpu-s':>11} "
            f"{'peak RSS MB':>11}")
    print(head)
    print("-" * len(head))
    for setup in args.setups:
        procs, threads = (int(v) for v in setup.split("x"))
        for B in args.num_envs:
            r = run_config(procs, threads, B, args.rollout_steps, args.updates, args.preset,
                           args.policy)
            print(f"{procs:>5} {threads:>3} {B:>6} {procs * B * args.rollout_steps:>9} "
                  f"{r['perf/env_steps_per_s']:>11.0f} {r['perf/time_env']:>7.3f} "
                  f"{r['perf/time_forward']:>7.3f} {r['perf/time_backward']:>7.3f} "
                  f"{r['perf/time_optimizer']:>7.3f} {r['cpu_s']:>7.3f} "
                  f"{B * args.rollout_steps / r['cpu_s']:>11.0f} {r['peak_rss_mb']:>11.0f}", flush=True)


if __name__ == "__main__":
    main()
