"""Train MAGIC on 3-vs-2 soccer (the paper's GRF settings on our simulator, shorter) and compare
the scoring rate with the untrained policy.

    python examples/train_soccer.py [--total-steps 300000] [--run-dir runs/example_soccer] [--seed 0]

The same run from the command line: ``magicgnn train --preset soccer --total-steps 3e5``.
"""
import torch

from magicgnn.runs import comparison_line, from_preset, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options

args = example_parser(__doc__.split("\n")[0], total_steps=3e5, run_dir="runs/example_soccer",
                      num_envs=64, eval_episodes=100).parse_args()

torch.set_num_threads(args.threads)
run = from_preset("soccer", num_envs=args.num_envs, seed=args.seed,
                  eval_envs=min(20, args.eval_episodes), eval_seed=1234,
                  total_steps=int(args.total_steps), rollout_steps=20)
# evaluate, train (logs, checkpoint and run.json in --run-dir), evaluate on the same episodes
result = train_and_compare(run.env, run.policy, run.config, run.test_env, episodes=args.eval_episodes,
                           seed=1234, run_dir=args.run_dir, run_spec=run.run_spec,
                           force=True)  # an example starts over in its folder
print(comparison_line(run.preset.env, result))
