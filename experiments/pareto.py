"""Table 4's Pareto figure: improvement (blocked steps - steps) against graph density, one point
per method with its standard error over seeds in both directions (issue 42).

    python experiments/pareto.py docs/figures/table4_pareto.png \
        docs/results/table4_runs.csv docs/results/table4_budget_runs.csv \
        docs/results/table4_refgrad_prune_runs.csv docs/results/table4_reinforce_prune_runs.csv \
        docs/results/table4_gate_prune_runs.csv docs/results/table4_gate_long_runs.csv

Reads the run CSVs that ``build_results.py`` writes (one row per run; the stochastic eval's
``stochastic_density`` and ``stochastic_improvement``), groups them by ``method`` and draws each
group's mean ± SE. The paper's Table 4 points are drawn as open markers for reference. Lines of
constant efficiency (improvement / density) run through the origin; a point further up and to
the left is more efficient.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys

import numpy as np

from magicgnn.runs.plotting import save_figure  # the installed package (pip install -e .)

# the paper's Table 4 (density, improvement): MAGIC, GA-Comm, IC3Net, CommNet, TarMAC-IC3Net
PAPER = {"magic": (0.644, 7.562), "gacomm": (0.514, 5.868), "ic3net": (0.638, 6.421),
         "commnet": (0.667, 6.455), "tarmac_ic3net": (0.856, 5.958)}


def _float(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def points(paths: list, mode: str = "stochastic") -> dict:
    """``{label: (density mean, density SE, improvement mean, improvement SE, n)}`` over the
    rows of the CSVs at ``paths`` with both numbers finite. The label is the ``method``; a method
    found in more than one CSV (a curriculum stage keeps its first stage's method name) is told
    apart by its experiment: ``magic_refgrad [table4_refgrad_prune]``."""
    groups = {}
    for path in paths:
        exp = os.path.basename(path).rsplit(".", 1)[0].removesuffix("_runs")
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                d, imp = _float(row.get(f"{mode}_density")), _float(row.get(f"{mode}_improvement"))
                if math.isfinite(d) and math.isfinite(imp):
                    groups.setdefault((row["method"], exp), []).append((d, imp))
    shared = {m for m, _ in groups if sum(k[0] == m for k in groups) > 1}
    out = {}
    for (method, exp), xs in groups.items():
        a = np.array(xs)
        se = a.std(axis=0, ddof=1) / math.sqrt(len(a)) if len(a) > 1 else np.full(2, np.nan)
        out[f"{method} [{exp}]" if method in shared else method] = (a[:, 0].mean(), se[0], a[:, 1].mean(), se[1], len(a))
    return out


def plot(pts: dict, out: str, title: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.5, 5.2))
    for eff in (5, 10, 20):
        ax.plot([0, 1.05], [0, 1.05 * eff], color="0.85", lw=0.8, zorder=0)
        ax.text(min(1.0, 8.5 / eff), min(1.0, 8.5 / eff) * eff, f" efficiency {eff}", color="0.6",
                fontsize=7, va="bottom")
    if "magic" in pts:  # issue 42's target: density <= 0.35 keeping 90 % of complete MAGIC's gain
        goal = 0.9 * pts["magic"][2]
        ax.axhspan(goal, 100, xmax=0.35 / 1.05, color="tab:green", alpha=0.08, lw=0)
        ax.text(0.01, goal, " target: density <= 0.35, >= 90 % of magic's improvement", fontsize=7,
                color="tab:green", va="bottom")
    colors = plt.get_cmap("tab20").colors  # more methods than tab10 has colours
    for i, (method, (d, dse, imp, ise, n)) in enumerate(sorted(pts.items())):
        ours = method.startswith("magic")
        ax.errorbar(d, imp, xerr=0 if math.isnan(dse) else dse, yerr=0 if math.isnan(ise) else ise,
                    fmt="o" if ours else "s", ms=6, capsize=3, color=colors[(2 * i) % 20 + (2 * i) // 20 % 2],
                    label=f"{method} (n={n})")
    for method, (d, imp) in PAPER.items():
        ax.scatter([d], [imp], marker="x", color="0.4", zorder=3)
        ax.annotate(f"paper {method}", (d, imp), fontsize=7, color="0.4", xytext=(4, 2),
                    textcoords="offset points")
    ax.set_xlim(0, 1.05)
    lo = min([imp - (0 if math.isnan(ise) else ise) for _, _, imp, ise, _ in pts.values()] + [-0.5])
    hi = max([imp + (0 if math.isnan(ise) else ise) for _, _, imp, ise, _ in pts.values()] + [8.5])
    ax.set_ylim(lo - 0.5, hi + 1.0)
    ax.set_xlabel("graph density (all N² pairs, self-pairs included)")
    ax.set_ylabel("improvement: blocked steps - steps")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    ax.grid(alpha=0.3)
    return save_figure(fig, out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", help="the figure (.png)")
    ap.add_argument("csv", nargs="+", help="run CSVs of build_results.py")
    ap.add_argument("--mode", choices=("stochastic", "deterministic"), default="stochastic")
    args = ap.parse_args(argv)
    for path in args.csv:
        if not os.path.isfile(path):
            ap.error(f"csv: no such file {path!r}")
    pts = points(args.csv, args.mode)
    if not pts:
        ap.error("csv: no row has both a density and an improvement")
    for method, (d, dse, imp, ise, n) in sorted(pts.items(), key=lambda kv: -kv[1][2] / max(kv[1][0], 1e-9)):
        print(f"{method:<40} n={n}  density {d:.3f} ± {dse:.3f}  improvement {imp:.2f} ± {ise:.2f}  "
              f"improvement / density {imp / d if d else math.nan:.2f} (ratio of the means)")
    print(f"wrote {plot(pts, args.out, f'Table 4 (PP 5x5, 3 predators, one round): {args.mode} eval, mean ± SE over seeds')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
