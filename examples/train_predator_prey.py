"""Train MAGIC on Predator-Prey and print how much better it hunts than before training.

    python examples/train_predator_prey.py [--total-steps 200000] [--paper-grid]
        [--run-dir runs/example_pp] [--seed 0]

By default a small grid (5x5, 3 predators, vision 1, 20 steps), so that a CPU shows a clear
improvement within a couple of minutes; ``--paper-grid`` trains on the paper's
``predator_prey_5`` (10x10, 5 predators, 40 steps) instead, which needs tens of millions of steps
to reach the paper's numbers (``magicgnn train --preset pp5``). The script prints success rate
and mean steps taken (lower is better) of the untrained and the trained policy on the same
evaluation episodes. Logs and a checkpoint go to ``--run-dir`` (``magicgnn eval RUN_DIR`` works
on it; the policy there is MAGIC with ``hidden_size=32``).
"""
import torch

from magicgnn import envs, policies
from magicgnn.rl import TrainConfig
from magicgnn.runs import comparison_line, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options

ap = example_parser(__doc__.split("\n")[0], total_steps=2e5, run_dir="runs/example_pp", num_envs=64,
                    eval_episodes=200)
ap.add_argument("--paper-grid", action="store_true", help="10x10 with 5 predators (predator_prey_5)")
args = ap.parse_args()

torch.set_num_threads(args.threads)
if args.paper_grid:
    env_name, env_options, hidden = "predator_prey_5", {}, 128
else:
    env_name, env_options, hidden = "predator_prey", dict(dim=5, n_predators=3, vision=1, max_steps=20), 32
# the paper's algorithm (REINFORCE with a value baseline, gamma 1, RMSprop alpha 0.97), with a
# larger learning rate and smaller batches than the paper's so that a short run moves
config = TrainConfig(num_envs=args.num_envs, rollout_steps=20, lr=5e-3, total_steps=int(args.total_steps),
                     seed=args.seed, checkpoint_every=0)

env = envs.make(env_name, num_envs=config.num_envs, seed=args.seed, **env_options)
torch.manual_seed(args.seed)
policy = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=hidden)
test_env = envs.make(env_name, num_envs=min(50, args.eval_episodes), seed=10_000 + args.seed, **env_options)

spec = {"env": env_name, "env_options": env_options, "policy": "magic",
        "policy_options": {"hidden_size": hidden}, "train": config.to_dict()}


def show_untrained(before):  # printed at once, before the (longer) training
    print(f"{env_name} {env_options or ''}: untrained MAGIC  success {before.success:.2f}  "
          f"steps taken {before.steps_taken:.2f}", flush=True)


# evaluate, train (logs, checkpoint and run.json in --run-dir), evaluate on the same episodes
result = train_and_compare(env, policy, config, test_env, episodes=args.eval_episodes,
                           seed=10_000 + args.seed, run_dir=args.run_dir, run_spec=spec,
                           on_before=show_untrained, force=True)  # an example starts over in its folder
print(comparison_line(env_name, result), flush=True)
print(f"results in {args.run_dir}/: metrics.csv (magicgnn plot {args.run_dir}), checkpoint.pt "
      f"(magicgnn eval {args.run_dir}), tb/ (tensorboard --logdir {args.run_dir}/tb)", flush=True)
