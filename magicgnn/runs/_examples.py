"""The command line the scripts in ``examples/`` share (not public API: an example's options
are the example's business; this keeps the seven scripts' common ones in one place)."""
from __future__ import annotations

import argparse


def example_parser(description: str, *, total_steps: float, run_dir: str, num_envs: int,
                   eval_episodes: int) -> argparse.ArgumentParser:
    """The examples' common options, with the script's defaults: ``--total-steps`` (env steps of
    training), ``--run-dir``, ``--seed``, ``--num-envs``, ``--eval-episodes`` and ``--threads``
    (torch threads, default 1). A script adds its own options to the parser it gets."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--total-steps", type=float, default=total_steps, help="env steps of training")
    ap.add_argument("--run-dir", default=run_dir)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-envs", type=int, default=num_envs, help="environments stepped together")
    ap.add_argument("--eval-episodes", type=int, default=eval_episodes)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    return ap
