"""Train MAGIC and CommNet on SISL pursuit (a PettingZoo ParallelEnv, through from_pettingzoo)
and draw their learning curves side by side.

    pip install "torch==2.13.0" -e ".[pettingzoo-sisl]"
    python examples/train_pettingzoo.py [--minutes 4] [--policies magic commnet] [--full]
        [--run-dir runs/example_pursuit] [--seed 0]

Any PettingZoo environment module works the same way: ``magicgnn.envs.make("pettingzoo:MODULE",
num_envs=B, **options)`` builds ``B`` copies of ``MODULE.parallel_env(**options)``
(``magicgnn.envs.from_pettingzoo`` takes any callable instead). By default a smaller pursuit
than PettingZoo's (8x8 grid, 4 pursuers, 8 evaders, 100 steps, an evader caught when two
pursuers stand on it, ``surround=False``), so that runs of a few minutes on a CPU move: with
PettingZoo's defaults (``--full``: 16x16, 8 pursuers, 30 evaders, 500 steps, caught only when
surrounded) a step costs about 3x more and a random policy almost never catches, so a short run
sees no reward to learn from. Pursuit reports no success, so the measure is the episode's
return summed over the pursuers (5 to each catching pursuer, -0.1 per pursuer and step): the
script prints it for each policy before and after training
and writes ``RUN_DIR/<policy>_seed<S>/`` (``magicgnn eval`` and ``magicgnn plot`` work on them)
and ``RUN_DIR/curves.png``.

The same run from the command line::

    magicgnn train pettingzoo:pettingzoo.sisl.pursuit_v6 --algo a2c --num-envs 8 --lr 1e-3 \\
        --env-opt x_size=8 y_size=8 n_pursuers=4 n_evaders=8 surround=false max_cycles=100 \\
        --policy-opt hidden_size=64 --set entropy_coef=0.02 --time-limit 240 --total-steps 1e6
"""
import os

import torch

from magicgnn import envs, policies
from magicgnn.rl import TrainConfig
from magicgnn.runs import comparison_line, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options
from magicgnn.runs.plotting import plot_learning_curves

ENV = "pettingzoo:pettingzoo.sisl.pursuit_v6"
SMALL = dict(x_size=8, y_size=8, n_pursuers=4, n_evaders=8, surround=False, max_cycles=100)

ap = example_parser(__doc__.split("\n")[0], total_steps=1e6, run_dir="runs/example_pursuit", num_envs=8,
                    eval_episodes=20)  # --total-steps: of each policy, at most
ap.add_argument("--minutes", type=float, default=4.0, help="training time of each policy")
ap.add_argument("--policies", nargs="+", default=["magic", "commnet"])
ap.add_argument("--full", action="store_true", help="PettingZoo's default pursuit (16x16, 8 pursuers)")
args = ap.parse_args()

torch.set_num_threads(args.threads)
options = {} if args.full else SMALL
# A2C (GAE, gamma 0.99): pursuit's episodes are long, where the paper's undiscounted REINFORCE
# is slow; a doubled entropy bonus, since at lr 2e-3 / 0.01 the policies collapsed to a few
# actions within 15k steps and caught nothing
config = TrainConfig.for_algo("a2c", num_envs=args.num_envs, rollout_steps=20, lr=1e-3, entropy_coef=0.02,
                              total_steps=int(args.total_steps), time_limit_s=args.minutes * 60,
                              seed=args.seed, checkpoint_every=0)
runs = []
for name in args.policies:
    env = envs.make(ENV, num_envs=config.num_envs, seed=args.seed, **options)
    test_env = envs.make(ENV, num_envs=min(10, args.eval_episodes), seed=10_000 + args.seed, **options)
    torch.manual_seed(args.seed)
    policy = policies.make(name, env.obs_dim, env.num_actions, hidden_size=64)
    run_dir = os.path.join(args.run_dir, f"{name}_seed{args.seed}")
    spec = {"env": ENV, "env_options": options, "policy": name, "policy_options": {"hidden_size": 64},
            "train": config.to_dict()}
    result = train_and_compare(env, policy, config, test_env, episodes=args.eval_episodes,
                               seed=10_000 + args.seed, run_dir=run_dir, run_spec=spec,
                               force=True)  # an example starts over in its folder
    print(comparison_line(name, result, ("episodic_return",)), flush=True)
    env.close()
    test_env.close()
    runs.append(run_dir)
try:
    out = plot_learning_curves(runs, os.path.join(args.run_dir, "curves.png"), metric="charts/episodic_return",
                               labels=args.policies, smooth=5, title="SISL pursuit: return per episode")
    print(f"wrote {out}; per-run logs in {', '.join(os.path.basename(r) for r in runs)}")
except ValueError as err:  # a budget too small to finish an episode: nothing to draw
    print(f"no curves: {err}")
