"""Train MAGIC with PPO on the highway-env junction (the ``highway_junction`` preset, shorter) and
compare the success rate (no crash in an episode) with the untrained policy. Needs highway-env
(``pip install magicgnn[highway]``); this simulator is much slower than the grid worlds.

    python examples/train_highway_junction.py [--total-steps 20000] [--run-dir runs/example_hj]

The same run from the command line: ``magicgnn train --preset highway_junction --total-steps 2e4``.
"""
import argparse

import torch

from magicgnn import envs, policies
from magicgnn.rl import Trainer, evaluate, presets

ap = argparse.ArgumentParser()
ap.add_argument("--total-steps", type=float, default=2e4)
ap.add_argument("--run-dir", default="runs/example_hj")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--num-envs", type=int, default=16, help="environments stepped together")
ap.add_argument("--threads", type=int, default=1, help="torch threads")
ap.add_argument("--eval-episodes", type=int, default=16)
args = ap.parse_args()

torch.set_num_threads(args.threads)
preset = presets.get("highway_junction")
cfg = preset.config(total_steps=int(args.total_steps), num_envs=args.num_envs, rollout_steps=20, seed=args.seed)
env = envs.make(preset.env, num_envs=cfg.num_envs, seed=args.seed, **preset.env_options)
torch.manual_seed(args.seed)
policy = policies.make(preset.policy, env.obs_dim, env.num_actions, **preset.policy_options)
test_env = envs.make(preset.env, num_envs=min(8, args.eval_episodes), seed=1234, **preset.env_options)

spec = {"env": preset.env, "env_options": preset.env_options, "policy": preset.policy,
        "policy_options": preset.policy_options}  # run.json: lets `magicgnn eval RUN_DIR` rebuild it
before = evaluate(policy, test_env, episodes=args.eval_episodes, seed=1234)
trainer = Trainer(env, policy, cfg, run_dir=args.run_dir, run_spec=spec)
trainer.train()
after = evaluate(policy, test_env, episodes=args.eval_episodes, seed=1234)
print(f"{preset.env}: before training success {before.success:.2f} return {before.episodic_return:.2f}"
      f" | after {trainer.global_step:,} env steps success {after.success:.2f} return {after.episodic_return:.2f}")
