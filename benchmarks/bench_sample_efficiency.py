"""Samples to target: env steps (and time) until a training run first reaches a task's target,
for the paper's algorithm and for the MAPPO recipe.

    python benchmarks/bench_sample_efficiency.py                          # all tasks, 3 seeds
    python benchmarks/bench_sample_efficiency.py --tasks pp_small --algos paper mappo --seeds 0 1 2
    python benchmarks/bench_sample_efficiency.py --report-only            # table of finished runs
    python benchmarks/bench_sample_efficiency.py --report-only --curves "tj_easy:mappo:runs/tj_easy/magic_mappo_seed*"

Tasks (the target is checked on the training curve, see below):

==========  ===================================================  ===========================
task        run                                                  target
==========  ===================================================  ===========================
pp_small    predator_prey 5x5, 3 predators, vision 1, 20 steps   success >= 0.95
pp5         preset pp5 (10x10, 5 predators, paper model)         steps taken <= 13.0
tj_easy     preset tj_easy (paper model: complete graphs)        success >= 0.99
==========  ===================================================  ===========================

``paper`` is the task's preset unchanged (``pp_small``: the trainer's defaults), ``mappo`` the
same environment and model with ``--algo mappo`` (``TrainConfig.for_algo("mappo")``),
``mappo_decay`` the same with the learning rate and the entropy bonus decayed linearly to 0 over
``--max-steps`` (the highway junction's schedule), and ``paper_floor`` adds the exploration
floor that Traffic Junction needs with the paper's algorithm (``min_action_prob=0.05``).

Every run is a ``magicgnn train`` process (1 torch thread) in
``$MAGICGNN_RUNS/sample_efficiency/<task>_<algo>_seed<S>`` (default ``runs/``; ``mappo_decay``
adds the cap, ``pp5_mappo_decay2M_seed0``), stopped (with a
checkpoint, SIGINT) as soon as its curve reaches the target, or at ``--max-steps`` /
``--max-minutes``; an unfinished run is resumed by the next invocation. The curve is the
training metric of the episodes that ended in the last ``--window`` env steps (default 20k for
pp_small, 100k for the others; weighted by episodes; the stochastic policy, as it trains), so a lucky update does not count. The columns:
env steps and trainer wall time to the first such point; ``cpu s`` scales the process's CPU time
by the same fraction of its wall time (CPU time hardly moves when other jobs share the cores,
wall time does). ``--curves TASK:ALGO:GLOB`` adds rows read from other run folders (e.g. those
of ``experiments/reproduce.py``; no CPU time there), which ran to their own budgets.
"""
from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import os
import resource
import signal
import statistics
import subprocess
import sys
import time

from magicgnn.rl.checkpoint import write_atomic

RUNS = os.environ.get("MAGICGNN_RUNS", "runs")

# task -> (train arguments, metric, "max" or "min", target)
TASKS = {
    "pp_small": (["predator_prey", "--env-opt", "dim=5", "n_predators=3", "vision=1", "max_steps=20"],
                 "charts/success", "max", 0.95),
    "pp5": (["predator_prey_5", "--preset", "pp5"], "charts/steps_taken", "min", 13.0),
    "tj_easy": (["traffic_junction_easy", "--preset", "tj_easy"], "charts/success", "max", 0.99),
}
WINDOW = {"pp_small": 20_000, "pp5": 100_000, "tj_easy": 100_000}  # env steps of the smoothing
# "{max_steps}" stands for the run's --max-steps
ALGO_ARGS = {"paper": [], "mappo": ["--algo", "mappo"],
             "mappo_decay": ["--algo", "mappo", "--set", "lr_decay_steps={max_steps}",
                             "entropy_coef_decay_steps={max_steps}"],
             "paper_floor": ["--set", "min_action_prob=0.05"]}


def run_dir(task: str, algo: str, seed: int, max_steps: float) -> str:
    """The run's folder; an algorithm whose schedule spans ``--max-steps`` (``mappo_decay``) is a
    different run at each cap, so its folder names the cap (``pp5_mappo_decay2M_seed0``)."""
    horizon = f"{max_steps / 1e6:g}M" if any("{max_steps}" in a for a in ALGO_ARGS[algo]) else ""
    return os.path.join(RUNS, "sample_efficiency", f"{task}_{algo}{horizon}_seed{seed}")


def read_curve(path: str) -> list[dict]:
    f = os.path.join(path, "metrics.csv")
    if not os.path.isfile(f):
        return []
    with open(f, newline="") as fh:
        return list(csv.DictReader(fh))


def first_reach(rows: list[dict], metric: str, mode: str, target: float, window: float):
    """(env steps, wall s) of the first update whose windowed metric meets the target, or None.

    The windowed metric is the episode-weighted mean of ``metric`` over the updates whose env
    steps lie in ``(step - window, step]``."""
    pts = []
    for r in rows:
        n, v = float(r["charts/episodes"]), float(r[metric]) if r[metric] not in ("", "nan") else math.nan
        pts.append((float(r["global_step"]), float(r["wall_time"]), n, v))
    lo = 0
    num = den = 0.0
    for hi, (step, wall, n, v) in enumerate(pts):
        if n > 0 and not math.isnan(v):
            num, den = num + n * v, den + n
        while pts[lo][0] <= step - window:
            s0, _, n0, v0 = pts[lo]
            if n0 > 0 and not math.isnan(v0):
                num, den = num - n0 * v0, den - n0
            lo += 1
        if den >= 50 and step >= window:  # a full window with enough episodes
            m = num / den
            if (m >= target) if mode == "max" else (m <= target):
                return step, wall
    return None


def train(task: str, algo: str, seed: int, args) -> None:
    path = run_dir(task, algo, seed, args.max_steps)
    cmd, metric, mode, target = TASKS[task]
    info_path = os.path.join(path, "sample_efficiency.json")
    if os.path.isfile(info_path):
        return  # finished (reached, or at its cap) in an earlier invocation
    base = [sys.executable, "-m", "magicgnn", "train"]
    if os.path.isfile(os.path.join(path, "checkpoint.pt")):
        full = base + ["--run-dir", path, "--resume", "--no-progress"]
    else:
        algo_args = [a.format(max_steps=f"{args.max_steps:.0f}") for a in ALGO_ARGS[algo]]
        full = base + cmd + algo_args + ["--seed", str(seed), "--run-dir", path,
                                               "--threads", "1", "--no-progress",
                                               "--total-steps", f"{args.max_steps:.0f}",
                                               "--checkpoint-every", "20"]
    full += ["--time-limit", f"{args.max_minutes * 60:.0f}"]
    print(f"[{time.strftime('%H:%M:%S')}] {task} {algo} seed {seed}: {' '.join(full[2:])}", flush=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.Popen(full, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reached = None
    while proc.poll() is None:
        time.sleep(args.poll_s)
        reached = first_reach(read_curve(path), metric, mode, target, args.window or WINDOW[task])
        if reached:
            proc.send_signal(signal.SIGINT)  # the trainer saves a checkpoint and stops
            break
    _, err = proc.communicate()
    if proc.returncode not in (0, 130, -signal.SIGINT) and not reached:
        raise SystemExit(f"{task} {algo} seed {seed}: magicgnn train failed (rc {proc.returncode}):\n{err[-2000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    rows = read_curve(path)
    reached = first_reach(rows, metric, mode, target, args.window or WINDOW[task])
    last = rows[-1] if rows else {}
    at_cap = float(last.get("global_step", 0)) >= args.max_steps or \
        float(last.get("wall_time", 0)) >= args.max_minutes * 60 - 5
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    if reached or at_cap:
        info = {"task": task, "algo": algo, "seed": seed, "target": target, "metric": metric,
                "reached": bool(reached), "env_steps": reached[0] if reached else None,
                "wall_s": reached[1] if reached else None,
                "cpu_s_session": cpu, "wall_s_session": float(last.get("wall_time", 0)),
                "final_steps": float(last.get("global_step", 0)),
                "final_metric": float(last.get(metric, "nan"))}
        write_atomic(info_path, json.dumps(info, indent=2).encode())


def curve_infos(spec: str, window: float) -> tuple:
    """(task, algo, infos) of the run folders ``TASK:ALGO:GLOB`` (``--curves``)."""
    task, algo, pattern = spec.split(":", 2)
    if task not in TASKS:
        raise SystemExit(f"--curves: task {task!r}: expected one of {sorted(TASKS)}")
    _, metric, mode, target = TASKS[task]
    infos = []
    for path in sorted(glob.glob(pattern)):
        rows = read_curve(path)
        if not rows:
            continue
        hit = first_reach(rows, metric, mode, target, window or WINDOW[task])
        infos.append({"reached": bool(hit), "env_steps": hit[0] if hit else None,
                      "wall_s": hit[1] if hit else None, "cpu_s_session": math.nan,
                      "wall_s_session": float(rows[-1]["wall_time"]),
                      "final_steps": float(rows[-1]["global_step"])})
    if not infos:
        raise SystemExit(f"--curves: no run folder with a metrics.csv matches {pattern!r}")
    return task, algo, infos


def report(tasks, algos, seeds, max_steps, extra=()) -> None:
    print(f"\nsamples to target (runs in {os.path.join(RUNS, 'sample_efficiency')})")
    print(f"{'task':<9} {'algo':<12} {'target':<22} {'reached':>7} {'env steps (median)':>19} "
          f"{'wall s':>8} {'cpu s':>8}  per seed (M env steps)")
    groups = []
    for task in tasks:
        for algo in algos:
            infos = []
            for s in seeds:
                p = os.path.join(run_dir(task, algo, s, max_steps), "sample_efficiency.json")
                if os.path.isfile(p):
                    with open(p) as f:
                        infos.append(json.load(f))
            groups.append((task, algo, infos))
    for task, algo, infos in [*groups, *extra]:
        _, metric, mode, target = TASKS[task]
        if not infos:
            continue
        hit = [i for i in infos if i["reached"]]
        steps = statistics.median(i["env_steps"] for i in hit) if hit else math.nan
        wall = statistics.median(i["wall_s"] for i in hit) if hit else math.nan
        cpu = statistics.median(i["cpu_s_session"] * i["wall_s"] / max(i["wall_s_session"], 1e-9)
                                for i in hit) if hit else math.nan
        per = ", ".join(f"{i['env_steps'] / 1e6:.2f}" if i["reached"]
                        else f">{i['final_steps'] / 1e6:.2f}" for i in infos)
        sign = ">=" if mode == "max" else "<="
        print(f"{task:<9} {algo:<12} {metric.split('/')[-1] + ' ' + sign + ' ' + str(target):<22} "
              f"{len(hit):>3}/{len(infos):<3} {steps:>19,.0f} {wall:>8.0f} {cpu:>8.0f}  {per}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--algos", nargs="+", default=["paper", "mappo"], choices=list(ALGO_ARGS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--max-steps", type=float, default=4e6, help="env-step cap per run")
    p.add_argument("--max-minutes", type=float, default=60, help="trainer wall-time cap per run")
    p.add_argument("--window", type=float, help="env steps of the smoothing window (default: per task)")
    p.add_argument("--poll-s", type=float, default=5.0)
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--curves", nargs="*", default=[], metavar="TASK:ALGO:GLOB",
                   help="also report the run folders matching GLOB as TASK trained with ALGO")
    args = p.parse_args(argv)
    if not args.report_only:
        for task in args.tasks:
            for algo in args.algos:
                for seed in args.seeds:
                    train(task, algo, seed, args)
    report(args.tasks, args.algos, args.seeds, args.max_steps,
           [curve_infos(c, args.window) for c in args.curves])


if __name__ == "__main__":
    main()
