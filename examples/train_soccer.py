"""Train MAGIC on 3-vs-2 soccer (the paper's GRF settings on our simulator, shorter) and compare
the scoring rate with the untrained policy.

    python examples/train_soccer.py [--total-steps 300000] [--run-dir runs/example_soccer] [--seed 0]

The same run from the command line: ``magicgnn train --preset soccer --total-steps 3e5``.
"""
import argparse

import torch

from magicgnn.rl import from_preset, train_and_compare

ap = argparse.ArgumentParser()
ap.add_argument("--total-steps", type=float, default=3e5)
ap.add_argument("--run-dir", default="runs/example_soccer")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--num-envs", type=int, default=64, help="environments stepped together")
ap.add_argument("--threads", type=int, default=1, help="torch threads")
ap.add_argument("--eval-episodes", type=int, default=100)
args = ap.parse_args()

torch.set_num_threads(args.threads)
run = from_preset("soccer", num_envs=args.num_envs, seed=args.seed,
                  eval_envs=min(20, args.eval_episodes), eval_seed=1234,
                  total_steps=int(args.total_steps), rollout_steps=20)
# evaluate, train (logs, checkpoint and run.json in --run-dir), evaluate on the same episodes
before, after, trainer = train_and_compare(run.env, run.policy, run.config, run.test_env,
                                           episodes=args.eval_episodes, seed=1234,
                                           run_dir=args.run_dir, run_spec=run.run_spec,
                                           force=True)  # an example starts over in its folder
print(f"{run.preset.env}: before training success {before.success:.2f} steps {before.steps_taken:.1f}"
      f" | after {trainer.global_step:,} env steps success {after.success:.2f} steps {after.steps_taken:.1f}")
