"""The experiments behind docs/results.md: training runs of the paper's tables, their results
page, and analyses of trained runs.

Run each as a script from the repository root (``python experiments/reproduce.py ...``) or as a
module (``python -m experiments.reproduce ...``). Run folders go under ``$MAGICGNN_RUNS``
(default ``runs/``, relative to the working directory): :data:`experiments.common.RUNS`.
"""
