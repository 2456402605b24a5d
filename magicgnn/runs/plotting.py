"""The figures of runs: learning curves of several runs and seeds, mean and standard error
(paper Figs. 3, 5, 6); heatmaps of one episode's communication graphs (Fig. 4) and episode GIFs
(what ``magicgnn eval`` draws beside its eval.json).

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

from ..rl.checkpoint import write_atomic
from ..rl.logger import read_metrics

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


def plot_command(run_dirs: Sequence[str], out: Optional[str] = None, *, metric: str = "charts/steps_taken",
                 x: str = "global_step", labels: Optional[str] = None, smooth: int = 1,
                 title: Optional[str] = None) -> str:
    """``magicgnn plot``: :func:`plot_learning_curves` into ``out`` (default
    ``learning_curves.png`` in the first run folder), ``labels`` comma-separated; checks the
    folders and the output's folder first (``ValueError`` / ``OSError``)."""
    from .._optional import require
    from .run_dir import check_writable

    require("matplotlib", "viz", "magicgnn plot")
    for d in run_dirs:
        if not os.path.isfile(os.path.join(d, "metrics.csv")):
            raise ValueError(f"plot: no metrics.csv in {d!r} (not a run folder, or no update yet)")
    out = out or os.path.join(run_dirs[0], "learning_curves.png")
    check_writable(os.path.dirname(os.path.abspath(out)), "--out")
    path = plot_learning_curves(run_dirs, out, metric=metric, x=x,
                                labels=labels.split(",") if labels else None, smooth=smooth,
                                title=title)
    print(f"wrote {path}")
    return path


def plot_graph_heatmaps(graphs: np.ndarray, path: str, max_panels: int = 8, title: str = "") -> str:
    """Heatmaps of the graphs of one episode (paper Fig. 4): one row per round, columns at up to
    ``max_panels`` evenly spaced steps plus the mean over the episode. Row = receiver, column =
    sender. Writes a PNG and returns ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T, R = graphs.shape[:2]
    if R == 0 or T == 0:
        raise ValueError("graphs: expected at least one step and one round (a non-communicating "
                         f"policy has none), got shape {graphs.shape}")
    steps = sorted(set(np.linspace(0, T - 1, min(max_panels, T)).round().astype(int).tolist()))
    cols = len(steps) + 1
    fig, axes = plt.subplots(R, cols, figsize=(1.8 * cols, 1.9 * R + 0.4), squeeze=False)
    for r in range(R):
        for k, t in enumerate(steps + [None]):
            ax = axes[r, k]
            img = graphs[:, r].mean(0) if t is None else graphs[t, r]
            im = ax.imshow(img, vmin=0, vmax=1, cmap="viridis")
            N = img.shape[-1]
            ticks = range(N) if N <= 10 else range(0, N, max(1, N // 5))
            ax.set_xticks(list(ticks))
            ax.set_yticks(list(ticks))
            ax.tick_params(labelsize=6, length=0)
            if r == 0:
                ax.set_title("mean" if t is None else f"t={t}", fontsize=8)
            if k == 0:
                ax.set_ylabel(f"round {r}\nreceiver", fontsize=8)
            if r == R - 1:
                ax.set_xlabel("sender", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    # one shared scale: 1 = the edge is on (the mean panel: fraction of steps it was on)
    bar = fig.colorbar(im, ax=axes.ravel().tolist(), fraction=0.02, pad=0.01)
    bar.set_label("edge sender -> receiver: 1 on, 0 off\n(mean column: fraction of steps on)",
                  fontsize=7)
    return save_figure(fig, path, dpi=100, bbox_inches="tight")


def save_gif(frames, path: str, fps: int = 4, legend=(), title: str = "") -> str:
    """Write RGB frames [H, W, 3] uint8 as an animated GIF (imageio), each with a caption strip
    below it: ``title``, the step counter ``step t / T`` and ``legend``, a sequence of
    ``(label, (r, g, b))`` pairs saying what the env's colours mean (``env.render_legend()``).

    imageio's ``duration`` is milliseconds per frame (a value below 1 played as a 0 ms delay)."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("frames: expected at least one frame")
    if not fps > 0:
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    T = len(frames)
    images = [_caption(np.asarray(f, dtype=np.uint8), f"step {t} / {T - 1}", legend, title)
              for t, f in enumerate(frames)]
    data = imageio.mimwrite("<bytes>", images, format="GIF", duration=1000.0 / fps, loop=0)
    write_atomic(path, data)  # in memory first: an interrupted run leaves no half GIF
    return path


def _caption(frame: np.ndarray, counter: str, legend, title: str) -> np.ndarray:
    """``frame`` with a white strip below: ``title  counter`` on one line, then the legend as
    colour swatches with their labels (wrapped to the frame's width)."""
    from PIL import Image, ImageDraw

    H, W = frame.shape[:2]
    line, swatch, pad = 12, 9, 4
    # lay the legend out first: (x, row) of every entry
    place, x, row = [], pad, 1
    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    for label, _ in legend:
        width = swatch + 3 + int(draw.textlength(str(label))) + 8
        if x + width > W and x > pad:
            x, row = pad, row + 1
        place.append((x, row))
        x += width
    rows = 1 + (max(r for _, r in place) if place else 0)
    img = Image.new("RGB", (W, H + rows * line + pad), (255, 255, 255))
    img.paste(Image.fromarray(frame[..., :3]), (0, 0))
    draw = ImageDraw.Draw(img)
    draw.text((pad, H + 1), f"{title}  {counter}".strip(), fill=(0, 0, 0))
    for (label, color), (x, r) in zip(legend, place):
        y = H + r * line + 2
        draw.rectangle([x, y, x + swatch, y + swatch], fill=tuple(int(c) for c in color),
                       outline=(0, 0, 0))
        draw.text((x + swatch + 3, y - 1), str(label), fill=(0, 0, 0))
    return np.asarray(img)
