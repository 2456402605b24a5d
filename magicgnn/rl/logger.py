"""Metrics to CSV (``RUN_DIR/metrics.csv``) and TensorBoard (``RUN_DIR/tb``).

Metric names are namespaced as in CleanRL: ``charts/...`` (episode statistics), ``losses/...``,
``comm/...`` (communication graphs), ``perf/...`` (speed). Every row also has ``update``,
``global_step`` (env steps so far, all processes) and ``wall_time`` (seconds of training so far,
summed over resumed sessions). docs/training.md explains each metric.

On resume, rows past the checkpoint's update are dropped from the CSV and TensorBoard purges
its events from that step on, so the logs of a resumed run read like an uninterrupted one.

Why the rewrite is atomic and the checkpoint holds the log: rewritten in place
(``open(..., "w")``), a kill in that window would leave an empty file that the next resume
silently continues. So the kept rows go to a temporary file that replaces ``metrics.csv``
(``checkpoint.write_atomic``), and every checkpoint stores the CSV text logged so far
(:meth:`Logger.csv_text`), so a ``metrics.csv`` that is missing, short or damaged is rebuilt from
the checkpoint on resume (with a notice on stderr).
"""
from __future__ import annotations

import csv
import io
import math
import os
import sys
from typing import Mapping, Optional

from .._optional import available, message
from .checkpoint import write_atomic

INDEX = ("update", "global_step", "wall_time")


class Logger:
    """Args:
        run_dir: the log folder (created): ``metrics.csv`` and ``tb/``.
        tensorboard: also write TensorBoard events (default: :obj:`True`). Without the
            ``tensorboard`` package (the ``viz`` extra) the run logs to ``metrics.csv`` only,
            with one line on stderr saying so (``self.tb`` is then ``None``).
        resume_update: drop logged rows with ``update`` above this (``None``: a fresh run, an
            existing ``metrics.csv`` is replaced).
        checkpoint_log: on resume, the CSV text stored in the checkpoint (``None``: a checkpoint
            written before logs were stored; the rows are then read from ``metrics.csv``).
    """

    def __init__(self, run_dir: str, tensorboard: bool = True, resume_update: Optional[int] = None,
                 checkpoint_log: Optional[str] = None):
        os.makedirs(run_dir, exist_ok=True)
        self.path = os.path.join(run_dir, "metrics.csv")
        self.columns: Optional[list] = None
        self.rows_kept: list = []
        self.notice: Optional[str] = None  # what a resume repaired (also printed to stderr)
        self._text = io.StringIO()  # everything in the CSV, for the checkpoint
        if resume_update is not None:
            self._keep_rows(resume_update, checkpoint_log)
        self._file = None
        self._writer = None
        self._start()
        self.tb = None
        if tensorboard and not available("tensorboard"):
            print(f"magicgnn: {message('TensorBoard logging', 'tensorboard', 'viz')}; "
                  f"logging to metrics.csv only", file=sys.stderr, flush=True)
            tensorboard = False
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            purge = None if resume_update is None else resume_update + 1
            self.tb = SummaryWriter(os.path.join(run_dir, "tb"), purge_step=purge)

    def _keep_rows(self, resume_update: int, checkpoint_log: Optional[str]) -> None:
        def rows_of(text):
            reader = csv.DictReader(io.StringIO(text))
            rows = []
            for r in reader:
                try:
                    if int(float(r["update"])) <= resume_update:
                        rows.append(r)
                except (KeyError, TypeError, ValueError):  # a torn or foreign row
                    continue
            return reader.fieldnames, rows

        on_disk = None
        if os.path.isfile(self.path):
            with open(self.path, newline="") as f:
                on_disk = rows_of(f.read())
        if checkpoint_log is not None:
            self.columns, self.rows_kept = rows_of(checkpoint_log)
            have = len(on_disk[1]) if on_disk else 0
            if have < len(self.rows_kept):
                what = "missing" if on_disk is None else f"had {have} of its {len(self.rows_kept)} rows"
                self.notice = (f"{self.path} {what} up to update {resume_update}: rebuilt from "
                               f"the checkpoint's log")
        elif on_disk is not None:
            self.columns, self.rows_kept = on_disk
            if resume_update > 0 and not self.rows_kept:
                self.notice = (f"{self.path} has no rows up to update {resume_update} and the "
                               f"checkpoint holds no log (written without one): those rows are lost")
        if self.notice:
            print(f"magicgnn: {self.notice}", file=sys.stderr, flush=True)

    def _start(self):
        if not self.columns:
            self._file = open(self.path, "w", newline="")
            return
        w = csv.DictWriter(self._text, fieldnames=self.columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(self.rows_kept)
        # the kept rows replace the file in one step: a kill leaves the old file or the new one
        write_atomic(self.path, self._text.getvalue().encode())
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(_Tee(self._file, self._text), fieldnames=self.columns,
                                      extrasaction="ignore")

    def csv_text(self) -> str:
        """The CSV logged so far (header and rows), as in ``metrics.csv``."""
        return self._text.getvalue()

    def log(self, metrics: Mapping[str, float]) -> None:
        """Write one row; ``metrics`` must include ``update`` and ``global_step``."""
        if self.columns is None:
            self.columns = list(INDEX) + sorted(k for k in metrics if k not in INDEX)
            self._writer = csv.DictWriter(_Tee(self._file, self._text), fieldnames=self.columns,
                                          extrasaction="ignore")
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


class _Tee:
    """A write-only file object that writes to two."""

    def __init__(self, *files):
        self.files = files

    def write(self, text: str) -> int:
        for f in self.files:
            f.write(text)
        return len(text)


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
