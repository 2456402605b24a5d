"""Metrics to CSV (``RUN_DIR/metrics.csv``) and TensorBoard (``RUN_DIR/tb``).

Metric names are namespaced as in CleanRL: ``charts/...`` (episode statistics), ``losses/...``,
``comm/...`` (communication graphs), ``perf/...`` (speed). Every row also has ``update``,
``global_step`` (env steps so far, all processes) and ``wall_time`` (seconds of training so far,
summed over resumed sessions). docs/training.md explains each metric.

On resume, rows past the checkpoint's update are dropped from the CSV and TensorBoard purges
its events from that step on, so the logs of a resumed run read like an uninterrupted one.
"""
from __future__ import annotations

import csv
import math
import os
from typing import Mapping, Optional

INDEX = ("update", "global_step", "wall_time")


class Logger:
    """Args:
        run_dir: folder of the run (created).
        tensorboard: also write TensorBoard events (default: :obj:`True`).
        resume_update: drop logged rows with ``update`` above this (``None``: a fresh run, an
            existing ``metrics.csv`` is replaced).
    """

    def __init__(self, run_dir: str, tensorboard: bool = True, resume_update: Optional[int] = None):
        os.makedirs(run_dir, exist_ok=True)
        self.path = os.path.join(run_dir, "metrics.csv")
        self.columns: Optional[list] = None
        self.rows_kept: list = []
        if resume_update is not None and os.path.isfile(self.path):
            with open(self.path, newline="") as f:
                reader = csv.DictReader(f)
                self.columns = reader.fieldnames
                self.rows_kept = [r for r in reader if int(float(r["update"])) <= resume_update]
        self._file = None
        self._writer = None
        self._start()
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            purge = None if resume_update is None else resume_update + 1
            self.tb = SummaryWriter(os.path.join(run_dir, "tb"), purge_step=purge)

    def _start(self):
        self._file = open(self.path, "w", newline="")
        if self.columns:
            self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="ignore")
            self._writer.writeheader()
            self._writer.writerows(self.rows_kept)
            self._file.flush()

    def log(self, metrics: Mapping[str, float]) -> None:
        """Write one row; ``metrics`` must include ``update`` and ``global_step``."""
        if self.columns is None:
            self.columns = list(INDEX) + sorted(k for k in metrics if k not in INDEX)
            self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="ignore")
            self._writer.writeheader()
        self._writer.writerow({k: _fmt(metrics.get(k)) for k in self.columns})
        self._file.flush()
        if self.tb is not None:
            step = int(metrics["update"])
            for k, v in metrics.items():
                if k in INDEX or v is None or not math.isfinite(float(v)):
                    continue
                self.tb.add_scalar(k, float(v), global_step=step)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.tb is not None:
            self.tb.flush()
            self.tb.close()
            self.tb = None


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def read_metrics(run_dir: str) -> dict:
    """``metrics.csv`` of a run as column name -> list of floats (blank cells are NaN)."""
    path = os.path.join(run_dir, "metrics.csv")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) if r[k] not in ("", None) else math.nan for r in rows] for k in rows[0]}
