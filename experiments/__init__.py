"""The experiments behind docs/results.md: training runs of the paper's tables, their results
page, and analyses of trained runs.

Run them as modules from the repository root (``python -m experiments.reproduce ...``); the
single-file analyses also run as scripts (``python experiments/heatmap.py ...``). Run folders go under ``$MAGICGNN_RUNS``
(default ``runs/``, relative to the working directory): :data:`experiments.common.RUNS`.
"""
