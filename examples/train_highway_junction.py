"""Train MAGIC with PPO on the highway-env junction (the ``highway_junction`` preset, shorter) and
compare the success rate (no crash in an episode) with the untrained policy. Needs highway-env
(``pip install magicgnn[highway]``); this simulator is much slower than the grid worlds.

    python examples/train_highway_junction.py [--total-steps 20000] [--run-dir runs/example_hj]

The same run from the command line: ``magicgnn train --preset highway_junction --total-steps 2e4``.
"""
import argparse

import torch

from magicgnn.rl import from_preset, train_and_compare

ap = argparse.ArgumentParser()
ap.add_argument("--total-steps", type=float, default=2e4)
ap.add_argument("--run-dir", default="runs/example_hj")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--num-envs", type=int, default=16, help="environments stepped together")
ap.add_argument("--threads", type=int, default=1, help="torch threads")
ap.add_argument("--eval-episodes", type=int, default=16)
args = ap.parse_args()

torch.set_num_threads(args.threads)
run = from_preset("highway_junction", num_envs=args.num_envs, seed=args.seed,
                  eval_envs=min(8, args.eval_episodes), eval_seed=1234,
                  total_steps=int(args.total_steps), rollout_steps=20)
# evaluate, train (logs, checkpoint and run.json in --run-dir), evaluate on the same episodes
before, after, trainer = train_and_compare(run.env, run.policy, run.config, run.test_env,
                                           episodes=args.eval_episodes, seed=1234,
                                           run_dir=args.run_dir, run_spec=run.run_spec,
                                           force=True)  # an example starts over in its folder
print(f"{run.preset.env}: before training success {before.success:.2f} return {before.episodic_return:.2f}"
      f" | after {trainer.global_step:,} env steps success {after.success:.2f} return {after.episodic_return:.2f}")
