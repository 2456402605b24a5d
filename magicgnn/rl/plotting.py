"""Learning curves of several runs and seeds: mean and standard error (paper Figs. 3, 5, 6).

Runs are grouped by label: by default a run folder's name with a trailing seed tag removed
(``pp5_magic_seed0``, ``pp5_magic-s1`` -> ``pp5_magic``), or by the ``labels`` given. Each run's
metric is smoothed with a moving average, interpolated onto a common x grid (up to the shortest
run of the group), and the group is drawn as the mean with a band of one standard error
``std / sqrt(n)`` (``ddof=1``).
"""
from __future__ import annotations

import io
import math
import os
import re
from typing import Dict, List, Optional, Sequence

import numpy as np

from .checkpoint import write_atomic
from .logger import read_metrics

_SEED = re.compile(r"([_-]?(seed|s)\d+)$")

# what a person reads on the axes (docs/training.md lists every metric); others: the raw name
METRIC_LABELS = {
    "charts/success": "success rate (fraction of episodes)",
    "charts/steps_taken": "steps taken per episode",
    "charts/episodic_return": "return per episode (summed over agents)",
    "charts/episodes": "episodes finished per update",
    "charts/entropy_coef": "entropy bonus weight",
    "charts/lr": "learning rate",
    "charts/min_action_prob": "exploration floor",
    "losses/policy_loss": "policy loss",
    "losses/value_loss": "value loss",
    "losses/entropy": "entropy",
    "losses/loss": "total loss",
    "losses/grad_norm": "gradient norm",
    "perf/env_steps_per_s": "env steps per second",
}
X_LABELS = {"global_step": "env steps", "wall_time": "wall time of training [s]", "update": "updates"}


def save_figure(fig, path: str, **savefig_kwargs) -> str:
    """Render a matplotlib figure into memory and write it to ``path`` atomically
    (:func:`magicgnn.rl.checkpoint.write_atomic`), so an interrupted run never leaves half an
    image; the format follows the extension (``.png`` when there is none). Closes ``fig``."""
    import matplotlib.pyplot as plt

    ext = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=ext, **savefig_kwargs)
    finally:
        plt.close(fig)
    write_atomic(path, buf.getvalue())
    return path


def metric_label(metric: str) -> str:
    """Axis label of a metrics.csv column (``comm/density_round0`` -> graph density, round 0)."""
    m = re.fullmatch(r"comm/density_round(\d+)", metric)
    if m:
        return f"graph density, round {m.group(1)}"
    return METRIC_LABELS.get(metric, metric)


def group_label(run_dir: str) -> str:
    name = os.path.basename(os.path.normpath(run_dir))
    stripped = _SEED.sub("", name)
    return stripped or name


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    if window <= 1:
        return y
    out = np.full_like(y, np.nan)
    for i in range(len(y)):
        seg = y[max(0, i - window + 1): i + 1]
        seg = seg[np.isfinite(seg)]
        out[i] = seg.mean() if seg.size else np.nan
    return out


def curves(run_dirs: Sequence[str], metric: str = "charts/steps_taken", x: str = "global_step",
           labels: Optional[Sequence[str]] = None, smooth: int = 1, points: int = 200) -> Dict[str, dict]:
    """Group the runs and return ``label -> {"x", "mean", "stderr", "n"}`` (numpy arrays)."""
    if x not in ("global_step", "wall_time", "update"):
        raise ValueError(f"x: expected 'global_step', 'wall_time' or 'update', got {x!r}")
    if labels is not None and len(labels) != len(run_dirs):
        raise ValueError(f"labels: expected {len(run_dirs)} labels (one per run), got {len(labels)}")
    groups: Dict[str, List[tuple]] = {}
    for i, d in enumerate(run_dirs):
        m = read_metrics(d)
        if metric not in m:
            raise ValueError(f"metric: {metric!r} is not logged in {d!r}; have {sorted(m)}")
        xs = np.asarray(m[x], dtype=float)
        ys = _smooth(np.asarray(m[metric], dtype=float), smooth)
        ok = np.isfinite(xs) & np.isfinite(ys)
        if ok.sum() < 1:
            continue
        groups.setdefault(labels[i] if labels else group_label(d), []).append((xs[ok], ys[ok]))
    out = {}
    for label, runs in groups.items():
        lo = max(r[0][0] for r in runs)
        hi = min(r[0][-1] for r in runs)
        grid = np.linspace(lo, hi, points) if hi > lo else np.array([hi])
        ys = np.stack([np.interp(grid, rx, ry) for rx, ry in runs])
        n = len(runs)
        se = ys.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros_like(grid)
        out[label] = {"x": grid, "mean": ys.mean(0), "stderr": se, "n": n}
    return out


def plot_learning_curves(run_dirs: Sequence[str], path: str, metric: str = "charts/steps_taken",
                         x: str = "global_step", labels: Optional[Sequence[str]] = None,
                         smooth: int = 1, title: Optional[str] = None) -> str:
    """Draw :func:`curves` to a PNG at ``path`` and return it. ``title`` (default: the metric's
    label and what the band is) names the figure; the axes carry readable labels
    (:func:`metric_label`), the raw column name in brackets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = curves(run_dirs, metric, x, labels, smooth)
    if not data:
        raise ValueError(f"no run in {list(run_dirs)} has finite values of {metric!r}")
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, c in sorted(data.items()):
        line, = ax.plot(c["x"], c["mean"], label=f"{label} (n={c['n']})")
        ax.fill_between(c["x"], c["mean"] - c["stderr"], c["mean"] + c["stderr"],
                        color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel(X_LABELS[x])
    label = metric_label(metric)
    ax.set_ylabel(label if label == metric else f"{label}\n[{metric}]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title is None:
        smoothed = f", moving average of {smooth} rows" if smooth > 1 else ""
        title = f"{label}: mean over seeds, band = 1 standard error{smoothed}"
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
