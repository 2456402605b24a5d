"""Train MAGIC on Traffic Junction (the paper's ``tj_easy`` settings, shorter) and compare the
success rate (no collision in an episode) with the untrained policy.

    python examples/train_traffic_junction.py [--preset tj_easy|tj_medium|tj_hard]
        [--total-steps 300000] [--run-dir runs/example_tj] [--seed 0] [--improved]

The same run from the command line: ``magicgnn train --preset tj_easy --total-steps 3e5``.
``--improved`` adds the two changes that took MAGIC from "always gas" (the paper's settings on
this budget) to 99% success in 20 minutes (docs/results.md, Traffic Junction easy): the
exploration floor ``min_action_prob=0.05`` and a tanh layer before the heads
(``head_hidden=128``); ``magicgnn train --preset tj_easy --set min_action_prob=0.05
--policy-opt head_hidden=128``.
"""
import torch

from magicgnn.runs import comparison_line, from_preset, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options

ap = example_parser(__doc__.split("\n")[0], total_steps=3e5, run_dir="runs/example_tj", num_envs=64,
                    eval_episodes=100)
ap.add_argument("--preset", default="tj_easy", choices=["tj_easy", "tj_medium", "tj_hard"])
ap.add_argument("--improved", action="store_true",
                help="exploration floor 0.05 and head_hidden=128 (not the paper's settings)")
args = ap.parse_args()
improved = dict(min_action_prob=0.05, policy_options={"head_hidden": 128}) if args.improved else {}

torch.set_num_threads(args.threads)
# the preset's settings with a smaller batch (the paper's batch is 200 envs x 40 steps)
run = from_preset(args.preset, num_envs=args.num_envs, seed=args.seed,
                  eval_envs=min(20, args.eval_episodes), eval_seed=1234,
                  total_steps=int(args.total_steps), rollout_steps=20, **improved)
# evaluate, train (logs, checkpoint and run.json in --run-dir), evaluate on the same episodes
result = train_and_compare(run.env, run.policy, run.config, run.test_env, episodes=args.eval_episodes,
                           seed=1234, run_dir=args.run_dir, run_spec=run.run_spec,
                           force=True)  # an example starts over in its folder
print(comparison_line(run.preset.env, result, ("success", "episodic_return")))
