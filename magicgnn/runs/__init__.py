"""Runs: what a run is and where it lives, between the command line (``magicgnn.cli``) and the
trainer (``magicgnn.rl``).

* :class:`RunSpec` (``run_spec``): env, policy, their options, ``TrainConfig``, imports;
  :data:`RUN_PRESETS` (``presets``): the named run bundles of ``--preset``.
* ``run_dir``: the run folder (its files, checks and training lock); ``model_folder``: a run's
  weights for eval only (``magicgnn export``).
* ``launch``: :func:`train` / :func:`train_run` / :func:`train_command`, the one place that reads
  a stored run for a resume, locks and prepares the folder and writes ``run.json``.
* ``loading``: :func:`load_trained` and the rules for the user code a run imports.
* ``evaluation``: :func:`evaluate_run`, the procedure of ``magicgnn eval`` (eval.json, media).
* ``quickstart``: :func:`from_preset` / :func:`train_and_compare`, the examples' recipe;
  ``plotting``: learning curves, graph heatmaps, episode GIFs.

The trainer below knows none of this: it is handed a checkpoint path and a log folder.
"""
from .run_spec import RunSpec
from .presets import RUN_PRESETS, RunPreset
from .launch import TrainRequest, run_folder, train, train_command, train_run
from .loading import load_trained
from .evaluation import evaluate_run
from .quickstart import Comparison, PresetRun, comparison_line, from_preset, train_and_compare

__all__ = ["RunSpec", "RUN_PRESETS", "RunPreset", "TrainRequest", "run_folder", "train",
           "train_command", "train_run", "load_trained", "evaluate_run", "Comparison",
           "PresetRun", "comparison_line", "from_preset", "train_and_compare"]
