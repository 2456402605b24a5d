"""Train MAGIC on Traffic Junction (the paper's ``tj_easy`` settings, shorter) and compare the
success rate (no collision in an episode) with the untrained policy.

    python examples/train_traffic_junction.py [--preset tj_easy|tj_medium|tj_hard]
        [--total-steps 300000] [--run-dir runs/example_tj] [--seed 0]

The same run from the command line: ``magicgnn train --preset tj_easy --total-steps 3e5``.
"""
import argparse

import torch

from magicgnn import envs, policies
from magicgnn.rl import Trainer, evaluate, presets

ap = argparse.ArgumentParser()
ap.add_argument("--preset", default="tj_easy", choices=["tj_easy", "tj_medium", "tj_hard"])
ap.add_argument("--total-steps", type=float, default=3e5)
ap.add_argument("--run-dir", default="runs/example_tj")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--num-envs", type=int, default=64, help="environments stepped together")
ap.add_argument("--threads", type=int, default=1, help="torch threads")
ap.add_argument("--eval-episodes", type=int, default=100)
args = ap.parse_args()

torch.set_num_threads(args.threads)
preset = presets.get(args.preset)
# the preset's settings with a smaller batch (the paper's batch is 200 envs x 40 steps)
cfg = preset.config(total_steps=int(args.total_steps), num_envs=args.num_envs, rollout_steps=20, seed=args.seed)
env = envs.make(preset.env, num_envs=cfg.num_envs, seed=args.seed, **preset.env_options)
torch.manual_seed(args.seed)
policy = policies.make(preset.policy, env.obs_dim, env.num_actions, **preset.policy_options)
test_env = envs.make(preset.env, num_envs=min(20, args.eval_episodes), seed=1234, **preset.env_options)

spec = {"env": preset.env, "env_options": preset.env_options, "policy": preset.policy,
        "policy_options": preset.policy_options}  # run.json: lets `magicgnn eval RUN_DIR` rebuild it
before = evaluate(policy, test_env, episodes=args.eval_episodes, seed=1234)
trainer = Trainer(env, policy, cfg, run_dir=args.run_dir, run_spec=spec)
trainer.train()
after = evaluate(policy, test_env, episodes=args.eval_episodes, seed=1234)
print(f"{preset.env}: before training success {before.success:.2f} return {before.episodic_return:.2f}"
      f" | after {trainer.global_step:,} env steps success {after.success:.2f} return {after.episodic_return:.2f}")
