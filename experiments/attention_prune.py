"""Attention pruning of a trained MAGIC (issue 42): what sparse graphs cost when a receiver keeps
only the senders it attends to most.

    python -m experiments.attention_prune MODEL_OR_RUN [MODEL_OR_RUN ...] [--topk 0 1 2 3]
        [--threshold 0.2] [--episodes 500] [--seed 12345] [--label NAME] [--csv PATH]

For each folder (a model folder or a finished run) and each setting, the stochastic evaluation of
``--episodes`` episodes (the same episodes for every setting, seed ``--seed``), with messages and
with them blocked: steps taken ± standard error, density in the paper's convention (all N²
alive pairs, the diagonal included) and without the diagonal, the density before and after the
first capture (Fig. 4's protocol), the improvement (blocked steps - steps, its standard error
from both) and the efficiency (improvement / density). ``topk`` = k keeps each receiver's k most
attended senders (MAGIC's ``attention_topk``; 0 = the trained graph unchanged); ``--threshold``
adds a setting that drops the edges whose attention is below it in every head
(``attention_prune``). Rows go to ``--csv`` (default docs/results/attention_prune.csv; rows of
the same label are replaced) and a Markdown table is printed.
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CSV = os.path.join(ROOT, "docs", "results", "attention_prune.csv")
FIELDS = ("label", "folder", "setting", "episodes", "steps", "steps_se", "blocked_steps",
          "blocked_steps_se", "improvement", "improvement_se", "density", "density_offdiag",
          "density_before", "density_after", "efficiency")


def _mean(xs) -> float:
    xs = [x for x in xs if not math.isnan(x)]
    return sum(xs) / len(xs) if xs else math.nan


def evaluate_folder(folder: str, settings: list, episodes: int, seed: int) -> list:
    import torch

    from magicgnn.runs import load_trained
    from magicgnn.rl.evaluate import evaluate

    torch.set_num_threads(1)
    _, env, policy, _ = load_trained(folder, num_envs=50, seed=seed)
    blocked = evaluate(policy, env, episodes=episodes, seed=seed, comm_blocked=True)
    rows = []
    for name, topk, threshold in settings:
        policy.comm.prune_topk, policy.comm.prune_attention = topk, threshold
        r = evaluate(policy, env, episodes=episodes, seed=seed)
        density = _mean(r.density)
        improvement = blocked.steps_taken - r.steps_taken
        rows.append({
            "folder": folder, "setting": name, "episodes": r.episodes, "steps": r.steps_taken,
            "steps_se": r.steps_taken_stderr, "blocked_steps": blocked.steps_taken,
            "blocked_steps_se": blocked.steps_taken_stderr, "improvement": improvement,
            "improvement_se": math.hypot(r.steps_taken_stderr, blocked.steps_taken_stderr),
            "density": density, "density_offdiag": _mean(r.density_offdiag),
            "density_before": _mean(r.density_before), "density_after": _mean(r.density_after),
            "efficiency": improvement / density if density else math.nan})
    policy.comm.prune_topk, policy.comm.prune_attention = 0, 0.0
    env.close()
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--topk", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--threshold", type=float, nargs="*", default=[])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--label", default=None, help="the rows' label (default: the first folder's name)")
    ap.add_argument("--csv", default=CSV)
    args = ap.parse_args(argv)
    settings = [("complete" if k == 0 else f"top{k}", k, 0.0) for k in args.topk]
    settings += [(f"threshold{t:g}", 0, t) for t in args.threshold]
    label = args.label or os.path.basename(os.path.normpath(args.folders[0]))
    rows = []
    for folder in args.folders:
        for row in evaluate_folder(folder, settings, args.episodes, args.seed):
            row["label"] = label
            rows.append(row)
            print(f"{folder} {row['setting']}: steps {row['steps']:.2f} ± {row['steps_se']:.2f}, "
                  f"density {row['density']:.3f}, improvement {row['improvement']:.2f}", flush=True)
    kept = []
    if os.path.isfile(args.csv):
        with open(args.csv) as f:
            kept = [r for r in csv.DictReader(f) if r["label"] != label]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(kept + rows)
    from magicgnn.rl.checkpoint import write_atomic

    write_atomic(args.csv, buf.getvalue().encode())
    print(f"wrote {args.csv}")
    print(table(rows))
    return 0


def table(rows: list) -> str:
    """Mean ± standard error over the folders (seeds), per setting."""
    out = ["| setting | folders | density (paper) | off-diagonal | before / after 1st capture | "
           "steps | blocked | improvement | efficiency |", "|---|---|---|---|---|---|---|---|---|"]
    for setting in dict.fromkeys(r["setting"] for r in rows):
        mine = [r for r in rows if r["setting"] == setting]

        def ms(key):
            xs = [float(r[key]) for r in mine]
            m = sum(xs) / len(xs)
            if len(xs) > 1:
                se = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs))
            else:  # one folder: the evaluation's own standard error
                se = float(mine[0].get(key + "_se", math.nan) or math.nan)
            return f"{m:.2f} ± {se:.2f}" if not math.isnan(se) else f"{m:.2f}"

        f = lambda key: sum(float(r[key]) for r in mine) / len(mine)
        out.append(f"| {setting} | {len(mine)} | {f('density'):.3f} | {f('density_offdiag'):.3f} | "
                   f"{f('density_before'):.3f} / {f('density_after'):.3f} | {ms('steps')} | "
                   f"{ms('blocked_steps')} | {ms('improvement')} | {ms('efficiency')} |")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
