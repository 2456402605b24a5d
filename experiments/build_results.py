"""Tables and figures of docs/results.md from the run folders of experiments/reproduce.py.

    python -m experiments.build_results                # every experiment found under $MAGICGNN_RUNS
    python -m experiments.build_results pp5 table4     # some of them
    python -m experiments.build_results tj_easy --keep-csv --figure tj_easy_hidden_head_curves

``--keep-csv`` keeps the rows of an existing ``docs/results/<exp>_runs.csv`` whose run folder is
no longer under ``$MAGICGNN_RUNS`` (their numbers stay in the tables; their curves are gone, so
the figure shows only the runs present, and ``--figure`` names it so that the earlier figure
is not overwritten).

For each experiment it writes

* ``docs/results/<exp>_runs.csv``: one row per run (method, variant, seed, env steps, trainer wall
  time, summed session time, the training curve's final value, and the ``magicgnn eval`` results:
  stochastic and deterministic success and steps, comm-blocked steps, density, efficiency; for a
  run started from another's weights, ``init_from`` and that run's env steps and wall time,
  which the headline table adds to the run's own);
* ``docs/figures/<exp>_curves.png``: the training metric against env steps and against wall time,
  mean and standard error over seeds per method;

and prints Markdown tables (per run, and mean +- standard error over seeds per method).
"final (train)" is the mean of the last 10% of the logged training rows (at least 5 rows),
weighted by the episodes that ended in each: the behaviour policy, sampled, as in the paper's
curves.

The tables of docs/results.md are generated too: each sits between the markers

    <!-- build_results KIND FILE.csv -->
    ...
    <!-- /build_results -->

where KIND is one of ``PAGE_KINDS`` (``headline``: per method beside the paper; ``blocked``:
success or steps with and without messages; ``table4`` /
``table4_deterministic``: the paper's Table 4; ``runs``: one row per run) and FILE.csv a file of
docs/results/. After rebuilding the experiments it names, the script rewrites every such block
from the CSVs (``--no-page`` skips that); ``--page-only`` rewrites the blocks and nothing else:

    python -m experiments.build_results --page-only
"""
from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
import tempfile
from collections import defaultdict

import numpy as np

from experiments.common import REPO, RUNS, metric_of
from experiments.reproduce import INIT_RECORD, VARIANTS

DOCS = os.path.join(REPO, "docs")
# run folders are named by reproduce.run_name; longest variant first ("paper_floor" before "paper")
NAME = re.compile(r"^(?P<method>.+)_(?P<variant>%s)_seed(?P<seed>\d+)$"
                  % "|".join(sorted(map(re.escape, VARIANTS), key=len, reverse=True)))

def read_csv(path: str) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]} if rows else {}


def final_value(y: np.ndarray, weights: np.ndarray = None) -> float:
    """Mean over the last 10% (at least 5) of the rows with a value, weighted by ``weights``
    (the episodes that ended in each update), so an update with 2 episodes counts less than
    one with 128."""
    w = np.ones_like(y) if weights is None else np.nan_to_num(weights)
    ok = np.isfinite(y) & (w > 0)
    y, w = y[ok], w[ok]
    if not y.size:
        return math.nan
    k = max(5, len(y) // 10)
    return float(np.average(y[-k:], weights=w[-k:]))


def collect(exp: str) -> list:
    root = os.path.join(RUNS, exp)
    out = []
    for name in sorted(os.listdir(root)):
        m = NAME.match(name)
        path = os.path.join(root, name)
        if not m or not os.path.isfile(os.path.join(path, "metrics.csv")):
            continue
        spec = json.load(open(os.path.join(path, "run.json")))
        metrics = read_csv(os.path.join(path, "metrics.csv"))
        if not metrics:
            continue
        metric = metric_of(spec["env"])
        sessions = []
        if os.path.isfile(os.path.join(path, "sessions.jsonl")):
            sessions = [json.loads(l) for l in open(os.path.join(path, "sessions.jsonl")) if l.strip()]
        row = {"run": name, "method": m["method"], "variant": m["variant"], "seed": int(m["seed"]),
               "env": spec["env"], "metric": metric, "path": path,
               "env_steps": int(metrics["global_step"][-1]), "updates": int(metrics["update"][-1]),
               "train_wall_s": float(metrics["wall_time"][-1]),
               "session_s": sum(s["elapsed_s"] for s in sessions) if sessions else math.nan,
               "sessions": len(sessions),
               "steps_per_s": float(metrics["global_step"][-1] / max(metrics["wall_time"][-1], 1e-9)),
               "final_train": final_value(metrics[metric], metrics.get("charts/episodes")),
               "final_train_success": final_value(metrics["charts/success"], metrics.get("charts/episodes")),
               "final_train_steps": final_value(metrics["charts/steps_taken"], metrics.get("charts/episodes")),
               "_metrics": metrics}
        if spec.get("init_from"):  # a curriculum stage: the run its weights came from
            row.update(init_columns(path, spec["init_from"]))
        ev_path = os.path.join(path, "eval.json")
        if os.path.isfile(ev_path):
            ev = json.load(open(ev_path))
            for mode in ("stochastic", "deterministic"):
                r = ev.get(mode, {})
                row[f"{mode}_success"] = r.get("success", math.nan)
                row[f"{mode}_steps"] = r.get("steps_taken", math.nan)
                row[f"{mode}_steps_se"] = r.get("steps_taken_stderr", math.nan)
                row[f"{mode}_episodes"] = r.get("episodes", 0)
                d = r.get("density") or []
                row[f"{mode}_density"] = float(np.mean(d)) if d else math.nan
                for key in ("density_offdiag", "density_before", "density_after"):
                    d = r.get(key) or []
                    row[f"{mode}_{key}"] = float(np.mean(d)) if d else math.nan
                e = ev.get(f"efficiency_{mode}") or {}
                row[f"{mode}_blocked_steps"] = e.get("blocked_steps", math.nan)
                row[f"{mode}_blocked_success"] = e.get("blocked_success", math.nan)
                row[f"{mode}_improvement"] = e.get("improvement", math.nan)
                row[f"{mode}_efficiency"] = e.get("efficiency", math.nan)
                row[f"{mode}_success_efficiency"] = e.get("success_efficiency", math.nan)
        out.append(row)
    return out


def init_columns(path: str, init_from: str) -> dict:
    """The source of a run started from another's weights: ``init_from`` (relative to
    ``$MAGICGNN_RUNS``), its env steps and trainer wall time then (``init.json``, written by
    reproduce.py when the run started; else the source's metrics.csv as it is now), and its
    curve up to then (``_init_metrics``, where the source folder is still there)."""
    rec = {}
    if os.path.isfile(os.path.join(path, INIT_RECORD)):
        with open(os.path.join(path, INIT_RECORD)) as f:
            rec = json.load(f)
    source = os.path.join(RUNS, rec["init_from"]) if rec else (
        init_from if os.path.isabs(init_from) else os.path.join(RUNS, init_from))
    metrics = read_csv(os.path.join(source, "metrics.csv")) if os.path.isfile(
        os.path.join(source, "metrics.csv")) else {}
    if metrics and rec:  # the source may have trained on since
        keep = metrics["global_step"] <= rec["global_step"]
        metrics = {k: v[keep] for k, v in metrics.items()}
    out = {"init_from": rec.get("init_from") or os.path.relpath(source, RUNS)}
    if rec:
        out["init_env_steps"], out["init_train_wall_s"] = int(rec["global_step"]), float(rec["wall_time"])
    elif metrics and len(metrics["global_step"]):
        out["init_env_steps"] = int(metrics["global_step"][-1])
        out["init_train_wall_s"] = float(metrics["wall_time"][-1])
    elif os.path.isfile(os.path.join(source, "model.pt")):  # a model folder: its training is elsewhere
        out["init_from"] = os.path.relpath(source, REPO)
    else:
        print(f"warning: {path}: started from {init_from}, which is gone and no {INIT_RECORD} says "
              "how far it had trained: its env steps and wall time are left out", file=sys.stderr)
    if metrics and len(metrics["global_step"]):
        out["_init_metrics"] = metrics
    return out


def _number(v: str):
    """A CSV cell back to int / float / str (the inverse of write_csv's formatting)."""
    if v in ("", None):
        return math.nan
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return v


def kept_rows(csv_path: str, present: list) -> list:
    """The rows of an earlier ``<exp>_runs.csv`` whose run is not among ``present`` (their
    folders are gone): numbers only, no curves (no ``_metrics``)."""
    if not os.path.isfile(csv_path):
        return []
    have = {r["run"] for r in present}
    with open(csv_path, newline="") as f:
        rows = [{k: _number(v) for k, v in r.items()} for r in csv.DictReader(f)]
    for r in rows:
        r["run"], r["method"], r["variant"] = str(r["run"]), str(r["method"]), str(r["variant"])
    return [r for r in rows if r["run"] not in have]


def _finite(xs) -> np.ndarray:
    """The values among ``xs`` that are numbers (not None, nan or inf)."""
    return np.array([x for x in xs if x is not None and np.isfinite(x)], dtype=float)


def mean_se(xs) -> str:
    xs = _finite(xs)
    if not xs.size:
        return "-"
    if xs.size == 1:
        return f"{xs[0]:.3g}" if abs(xs[0]) >= 100 else f"{xs[0]:.2f}"
    return f"{xs.mean():.2f} ± {xs.std(ddof=1) / math.sqrt(xs.size):.2f} (n={xs.size})"


def _mean(xs) -> float:
    """The mean of the finite values among ``xs``; -inf if there are none (ranked last)."""
    xs = _finite(xs)
    return float(xs.mean()) if xs.size else -math.inf


def _f(x, nd=2):
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def write_csv(exp: str, rows: list) -> str:
    os.makedirs(os.path.join(DOCS, "results"), exist_ok=True)
    path = os.path.join(DOCS, "results", f"{exp}_runs.csv")
    keys = [k for k in rows[0] if not k.startswith("_") and k != "path"]
    for r in rows[1:]:
        keys += [k for k in r if k not in keys and not k.startswith("_") and k != "path"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items() if k in keys})
    return path


def _smoothed(m: dict, metric: str, x: str):
    """(x, episode-weighted moving average of ``metric``) of one run's metrics, or None if the
    run has no finished episode yet. The window is ~1/40 of the run: updates where the lockstep
    envs all time out alternate with updates of a few short episodes."""
    ep = np.nan_to_num(m.get("charts/episodes", np.ones_like(m[metric])))
    ok = np.isfinite(m[metric]) & (ep > 0)
    xs, ys, ws = m[x][ok], m[metric][ok], ep[ok]
    w = max(4, len(ys) // 40)
    k = np.ones(w)
    ys = np.convolve(ys * ws, k, mode="valid") / np.convolve(ws, k, mode="valid")
    return (xs[w - 1:], ys) if len(ys) else None


def _draw_mean(ax, curves: list, scale: float, **style):
    """The mean (and standard error band, over several runs) of ``curves`` on their common span."""
    grid = np.linspace(max(c[0][0] for c in curves), min(c[0][-1] for c in curves), 200)
    ys = np.stack([np.interp(grid, cx, cy) for cx, cy in curves])
    mean = ys.mean(0)
    line, = ax.plot(grid / scale, mean, lw=1.3, **style)
    if len(curves) > 1:
        se = ys.std(0, ddof=1) / math.sqrt(len(curves))
        ax.fill_between(grid / scale, mean - se, mean + se, color=line.get_color(), alpha=0.25, lw=0)
    return line


def plot(exp: str, rows: list, name: str = None) -> str:
    """Training curves per method and variant: mean and standard error over seeds. For a run
    started from another run's weights (``init_from``, a curriculum stage), that source run's
    curve is drawn first, dotted (on its own environment), and the run's own curve after it,
    shifted by the source's env steps and wall time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magicgnn.runs.plotting import save_figure

    rows = [r for r in rows if "_metrics" in r]  # rows kept from an earlier CSV have no curve
    metric = rows[0]["metric"]
    groups = defaultdict(list)
    for r in rows:
        groups[f"{r['method']} ({r['variant']})"].append(r)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.3))
    staged = False
    for ax, x, xlabel in ((axes[0], "global_step", "env steps"), (axes[1], "wall_time", "trainer wall time [min]")):
        scale = 60 if x == "wall_time" else 1
        for label, runs in sorted(groups.items()):
            curves, firsts = [], []
            for r in runs:
                c = _smoothed(r["_metrics"], metric, x)
                offset = 0.0
                if "_init_metrics" in r:  # shifted by the first stage's totals
                    first = _smoothed(r["_init_metrics"], metric, x)
                    if first is not None:
                        firsts.append(first)
                    offset = float(r["_init_metrics"][x][-1])
                if c is not None:  # a run that has just started has no curve yet
                    curves.append((c[0] + offset, c[1]))
            if not curves:
                continue
            line = _draw_mean(ax, curves, scale, label=f"{label} n={len(curves)}")
            if firsts:
                staged = True
                source = os.path.dirname(runs[0].get("init_from", "")) or "the source run"
                _draw_mean(ax, firsts, scale, color=line.get_color(), ls=":",
                           label=f"{label}: first stage, {source} (its env)")
                ax.axvline(float(np.mean([f[0][-1] for f in firsts])) / scale, color="0.5", lw=0.6)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(metric.split("/")[-1].replace("_", " ") + " (training)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    title = f"{exp}: {rows[0]['env']}"
    fig.suptitle(title + (" (dotted: the earlier stage its runs start from)" if staged else ""), fontsize=9)
    fig.tight_layout()
    path = os.path.join(DOCS, "figures", f"{name or exp + '_curves'}.png")
    return save_figure(fig, path, dpi=80)  # makes the folder


def tables(exp: str, rows: list) -> str:
    steps_env = rows[0]["metric"] == "charts/steps_taken"
    # where episodes always run to the limit (TJ), communication can only change success
    blocked, eff = ("steps", "efficiency") if steps_env else ("success", "success_efficiency")
    lines = [f"### {exp} ({rows[0]['env']})", "",
             "| run | env steps | updates | trainer wall time | final (train) success / steps | "
             f"eval stoch. success / steps | eval det. success / steps | blocked (stoch.) {blocked} | "
             f"density | {eff.replace('_', ' ')} |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['env_steps']:,} | {_f(r['updates'], 0)} | {r['train_wall_s'] / 60:.1f} min | "
            f"{_f(r['final_train_success'])} / {_f(r['final_train_steps'])} | "
            f"{_f(r.get('stochastic_success'))} / {_f(r.get('stochastic_steps'))} | "
            f"{_f(r.get('deterministic_success'))} / {_f(r.get('deterministic_steps'))} | "
            f"{_f(r.get('stochastic_blocked_' + blocked))} | {_f(r.get('stochastic_density'), 3)} | "
            f"{_f(r.get('stochastic_' + eff), 3)} |")
    lines += ["", "| method (variant) | seeds | eval stoch. " + ("steps" if steps_env else "success") +
              " | eval det. " + ("steps" if steps_env else "success") + " | final (train) | env steps |",
              "|---|---|---|---|---|---|"]
    groups = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["variant"])].append(r)
    key = "steps" if steps_env else "success"
    for (m, v), rs in sorted(groups.items()):
        lines.append(f"| {m} ({v}) | {len(rs)} | {mean_se(r.get('stochastic_' + key) for r in rs)} | "
                     f"{mean_se(r.get('deterministic_' + key) for r in rs)} | "
                     f"{mean_se(r['final_train'] for r in rs)} | "
                     f"{mean_se(r['env_steps'] / 1e6 for r in rs)}M |")
    return "\n".join(lines) + "\n"


# the paper's Table 4: density, steps with communication, improvement, improvement / density
PAPER_TABLE4 = {"magic": (0.644, 8.504, 7.562, 11.743), "commnet": (0.667, 9.216, 6.455, 9.681),
                "ic3net": (0.638, 9.208, 6.421, 10.058), "tarmac_ic3net": (0.856, 9.376, 5.958, 6.956),
                "gacomm": (0.514, 9.334, 5.868, 11.391)}
# the paper's Table 1 (PP-5 steps) and Table 2 (TJ easy success, %)
PAPER_PP5 = {"magic": "12.72 ± 0.03", "commnet": "13.16 ± 0.04", "ic3net": "15.60 ± 0.35",
             "tarmac_ic3net": "13.32 ± 0.11", "gacomm": "13.06 ± 0.09"}
PAPER_TJ_EASY = {"magic": "99.9 ± 0.1 %", "commnet": "99.3 ± 0.6 %", "ic3net": "97.8 ± 1.0 %",
                 "tarmac_ic3net": "84.8 ± 4.5 %", "gacomm": "95.9 ± 0.1 %"}
# the paper's figures for the longer tasks, as far as docs/results.md quotes them; the soccer
# ones are on Google Research Football, not on our simulator
PAPER_TJ_MEDIUM = {"magic": "99.9 ± 0.1 %", "commnet": "97.2 ± 0.3 %", "ic3net": "96.0 ± 0.7 %",
                   "tarmac_ic3net": "95.5 ± 1.3 %", "gacomm": "97.1 ± 0.7 %"}
PAPER_PP10 = {"magic": "32.88 ± 0.14", "commnet": "73.12 ± 0.68", "ic3net": "55.13 ± 4.80",
              "tarmac_ic3net": "36.16 ± 0.97", "gacomm": "35.78 ± 0.37"}
PAPER_SOCCER = {"magic": "98.2 ± 1.0 % (GRF)", "commnet": "59.2 ± 13.7 % (GRF)", "ic3net": "70.0 ± 9.8 % (GRF)",
                "tarmac_ic3net": "73.5 ± 8.3 % (GRF)", "gacomm": "88.8 ± 3.9 % (GRF)"}  # Table 3
# env -> (the paper's numbers, the headline quantity)
PAPER_BY_ENV = {"predator_prey_5": (PAPER_PP5, "steps"), "traffic_junction_easy": (PAPER_TJ_EASY, "success"),
                "traffic_junction_medium": (PAPER_TJ_MEDIUM, "success"),
                "predator_prey_10": (PAPER_PP10, "steps"), "soccer_3v2": (PAPER_SOCCER, "success")}


def table4(rows: list, mode: str = "stochastic") -> str:
    """Ours (mean ± SE over seeds, per method and variant) beside the paper's Table 4, with each
    method's rank by mean efficiency among the methods of its variant (1 = most efficient; the
    paper's order is MAGIC, GA-Comm, IC3Net, CommNet, TarMAC-IC3Net)."""
    lines = [f"| method (variant) | seeds | env steps | trainer time | density | steps w/ comm | steps blocked | "
             f"improvement | efficiency | rank | paper: density / steps / improvement / efficiency |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    groups = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["variant"])].append(r)
    efficiency = {k: _mean(r.get(mode + "_efficiency") for r in rs) for k, rs in groups.items()}
    place = {k: 1 + sum(efficiency[o] > efficiency[k] for o in groups if o[1] == k[1]) for k in groups}
    order = {m: i for i, m in enumerate(PAPER_TABLE4)}
    for (m, v) in sorted(groups, key=lambda k: (k[1], order.get(k[0], len(order)), k[0])):
        rs = groups[(m, v)]
        p = PAPER_TABLE4.get(m)
        lines.append(f"| {m} ({v}) | {len(rs)} | {mean_se(r['env_steps'] / 1e6 for r in rs)}M | "
                     f"{mean_se(r['train_wall_s'] / 60 for r in rs)} min | "
                     f"{mean_se(r.get(mode + '_density') for r in rs)} | {mean_se(r.get(mode + '_steps') for r in rs)} | "
                     f"{mean_se(r.get(mode + '_blocked_steps') for r in rs)} | "
                     f"{mean_se(r.get(mode + '_improvement') for r in rs)} | {mean_se(r.get(mode + '_efficiency') for r in rs)} | "
                     f"{place[(m, v)]} | " + (f"{p[0]} / {p[1]} / {p[2]} / {p[3]} |" if p else "- |"))
    return "\n".join(lines) + "\n"


def sparsity(rows: list, mode: str = "stochastic") -> str:
    """Table 4's MAGIC variants (issue 42): densities in the paper's convention (all N^2 pairs)
    and off the diagonal, before / from the first capture, steps, blocked steps, improvement and
    efficiency, mean ± SE over seeds per method."""
    lines = ["| method | seeds | env steps | density | off-diagonal | before / from 1st capture | "
             "steps w/ comm | steps blocked | improvement | efficiency |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    groups = defaultdict(list)
    for r in rows:
        groups[r["method"]].append(r)
    for m in sorted(groups, key=lambda k: -_mean(r.get(mode + "_efficiency") for r in groups[k])):
        rs = groups[m]
        col = lambda key: mean_se(r.get(f"{mode}_{key}") for r in rs)
        lines.append(f"| {m} | {len(rs)} | {mean_se(r['env_steps'] / 1e6 for r in rs)}M | {col('density')} | "
                     f"{col('density_offdiag')} | {col('density_before')} / {col('density_after')} | "
                     f"{col('steps')} | {col('blocked_steps')} | {col('improvement')} | {col('efficiency')} |")
    return "\n".join(lines) + "\n"


def _paper_key(method: str, paper: dict):
    """The paper's entry for a method or a named variant of it (``magic_hidden_head`` ->
    ``magic``): the longest key the method name starts with."""
    keys = [k for k in paper if method == k or method.startswith(k + "_")]
    return max(keys, key=len) if keys else None


def headline(rows: list, paper: dict, key: str) -> str:
    """Ours (mean ± SE over seeds, eval stochastic and deterministic) beside the paper's. A
    curriculum stage's env steps and wall time include its earlier stage's (``init_*``), whose
    share the wall-time cell names."""
    lines = [f"| method (variant) | seeds | env steps | trainer wall time | eval stochastic {key} | "
             f"eval deterministic {key} | final training {key} | paper |", "|---|---|---|---|---|---|---|---|"]
    groups = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["variant"])].append(r)
    scale = 100.0 if key == "success" else 1.0
    unit = " %" if key == "success" else ""

    def cell(xs):  # "-" where no run has the value, without a unit
        s = mean_se(xs)
        return s if s == "-" else s + unit

    def total(r, k):  # a curriculum stage's figure plus its first stage's
        first = r.get("init_" + k, math.nan)
        return r[k] + (first if first is not None and np.isfinite(first) else 0.0)

    for (m, v), rs in sorted(groups.items(), key=lambda kv: (_paper_key(kv[0][0], paper) != "magic", kv[0])):
        firsts = _finite(r.get("init_train_wall_s") for r in rs)
        first = f" (first stage {mean_se(firsts / 60)} min)" if firsts.size else ""
        lines.append(f"| {m} ({v}) | {len(rs)} | {mean_se(total(r, 'env_steps') / 1e6 for r in rs)}M | "
                     f"{mean_se(total(r, 'train_wall_s') / 60 for r in rs)} min{first} | "
                     f"{cell((r.get('stochastic_' + key) or math.nan) * scale for r in rs)} | "
                     f"{cell((r.get('deterministic_' + key) or math.nan) * scale for r in rs)} | "
                     f"{cell(r['final_train'] * scale for r in rs)} | {paper.get(_paper_key(m, paper), '-')} |")
    return "\n".join(lines) + "\n"


def blocked(rows: list) -> str:
    """Do the policies use their messages? Per method and variant (mean ± SE over seeds): the
    evaluation's success (steps where episodes end early) with messages and with them blocked
    (``comm_blocked``: no messages, all graphs zero), deterministic and stochastic, and the
    stochastic graphs' density."""
    key = "steps" if rows[0]["metric"] == "charts/steps_taken" else "success"
    scale, unit = (1.0, "") if key == "steps" else (100.0, " %")

    def cell(xs):
        s = mean_se(x * scale for x in xs)
        return s if s == "-" else s + unit

    lines = [f"| method (variant) | seeds | env steps | eval det. {key} | det., messages blocked | eval stoch. {key} | "
             "stoch., messages blocked | density (stoch.) |", "|---|---|---|---|---|---|---|---|"]
    groups = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["variant"])].append(r)
    for (m, v), rs in sorted(groups.items(), key=lambda kv: (not kv[0][0].startswith("magic"), kv[0])):
        get = lambda k: [r.get(k, math.nan) for r in rs]  # noqa: E731
        lines.append(f"| {m} ({v}) | {len(rs)} | {mean_se(r['env_steps'] / 1e6 for r in rs)}M | "
                     f"{cell(get('deterministic_' + key))} | "
                     f"{cell(get('deterministic_blocked_' + key))} | {cell(get('stochastic_' + key))} | "
                     f"{cell(get('stochastic_blocked_' + key))} | {mean_se(get('stochastic_density'))} |")
    return "\n".join(lines) + "\n"


PAGE = os.path.join(DOCS, "results.md")
NOTES = os.path.join(DOCS, "results", "notes.md")  # holds the tables moved off the page
PAGES = (PAGE, NOTES)
PAGE_KINDS = ("headline", "blocked", "table4", "table4_deterministic", "sparsity",
              "sparsity_deterministic", "runs")
# <!-- build_results KIND FILE.csv --> ... <!-- /build_results -->; the table in between is generated
BLOCK = re.compile(r"(?P<head><!-- build_results (?P<kind>\S+) (?P<csv>\S+) -->\n)(?P<body>.*?)"
                   r"(?P<tail><!-- /build_results -->)", re.S)


def render(kind: str, rows: list) -> str:
    """The Markdown table of one page block (``kind`` in ``PAGE_KINDS``) from a CSV's rows."""
    if kind == "headline":
        env = rows[0]["env"]
        if env not in PAPER_BY_ENV:
            raise ValueError(f"kind 'headline': no paper figures for env {env!r} (PAPER_BY_ENV)")
        paper, key = PAPER_BY_ENV[env]
        return headline(rows, paper, key)
    if kind == "blocked":
        return blocked(rows)
    if kind in ("table4", "table4_deterministic"):
        return table4(rows, "deterministic" if kind.endswith("deterministic") else "stochastic")
    if kind in ("sparsity", "sparsity_deterministic"):
        return sparsity(rows, "deterministic" if kind.endswith("deterministic") else "stochastic")
    if kind == "runs":  # the per-run table of tables(), without its heading and the method summary
        return "\n".join(tables("", rows).split("\n\n")[1].splitlines()) + "\n"
    raise ValueError(f"unknown page block kind {kind!r}; expected one of {PAGE_KINDS}")


def render_page(text: str, results_dir: str) -> tuple:
    """``text`` with the table of every ``<!-- build_results KIND FILE.csv -->`` block regenerated
    from ``results_dir/FILE.csv``; returns (new text, number of blocks)."""
    count = 0

    def one(m):
        nonlocal count
        path = os.path.join(results_dir, m["csv"])
        if os.path.basename(m["csv"]) != m["csv"] or not os.path.isfile(path):
            raise ValueError(f"page block {m['kind']} {m['csv']}: no such file in {results_dir}")
        rows = sorted(kept_rows(path, []), key=lambda r: r["run"])
        if not rows:
            raise ValueError(f"page block {m['kind']} {m['csv']}: the CSV has no rows")
        count += 1
        return m["head"] + render(m["kind"], rows) + m["tail"]

    return BLOCK.sub(one, text), count


def write_page(page: str = PAGE, results_dir: str = os.path.join(DOCS, "results")) -> int:
    """Rewrite the generated tables of ``page`` in place (atomically); returns how many blocks."""
    with open(page, encoding="utf-8") as f:
        text = f.read()
    new, count = render_page(text, results_dir)
    if new != text:
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(page), suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        os.chmod(tmp, os.stat(page).st_mode & 0o777)
        os.replace(tmp, page)
    return count


def write_pages() -> None:
    """Rewrite the generated tables of the results page and of the notes (``PAGES``)."""
    for page in PAGES:
        print(f"{write_page(page)} tables rewritten in {page}", file=sys.stderr)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("experiments", nargs="*", help="default: every experiment under $MAGICGNN_RUNS")
    ap.add_argument("--keep-csv", action="store_true",
                    help="keep the rows of docs/results/<exp>_runs.csv whose run folder is gone")
    ap.add_argument("--figure", metavar="NAME", help="figure file name without .png "
                    "(default <exp>_curves; only with one experiment)")
    ap.add_argument("--no-page", action="store_true", help="do not rewrite the tables of docs/results.md")
    ap.add_argument("--page-only", action="store_true",
                    help="only rewrite the tables of docs/results.md and docs/results/notes.md "
                         "from docs/results/*.csv")
    args = ap.parse_args(argv)
    if args.page_only:
        if args.experiments or args.figure or args.no_page:
            ap.error("--page-only takes no experiments, --figure or --no-page")
        write_pages()
        return 0
    if not args.experiments and not os.path.isdir(RUNS):
        ap.error(f"no experiments named and no run folder root {RUNS} ($MAGICGNN_RUNS)")
    exps = args.experiments or sorted(
        d for d in os.listdir(RUNS) if os.path.isdir(os.path.join(RUNS, d)) and not d.startswith(("pilot", "snap", "logs")))
    if args.figure and len(exps) != 1:
        ap.error(f"--figure names one figure, but {len(exps)} experiments were given")
    for exp in exps:
        rows = collect(exp) if os.path.isdir(os.path.join(RUNS, exp)) else []
        fresh = bool(rows)
        if args.keep_csv:
            rows = sorted(rows + kept_rows(os.path.join(DOCS, "results", f"{exp}_runs.csv"), rows),
                          key=lambda r: r["run"])
        if not rows:
            print(f"{exp}: no runs", file=sys.stderr)
            continue
        print(tables(exp, rows))
        if exp == "table4":
            print(table4(rows, "stochastic"))
            print(table4(rows, "deterministic"))
        elif exp == "table4_budget":
            print(sparsity(rows, "stochastic"))
            print(sparsity(rows, "deterministic"))
        elif exp == "pp5":
            print(headline(rows, PAPER_PP5, "steps"))
        elif exp == "tj_easy":
            print(headline(rows, PAPER_TJ_EASY, "success"))
        print(f"wrote {write_csv(exp, rows)}", file=sys.stderr)
        if fresh:
            print(f"wrote {plot(exp, rows, args.figure)}", file=sys.stderr)
    if not args.no_page:
        write_pages()
    return 0


if __name__ == "__main__":
    sys.exit(main())
