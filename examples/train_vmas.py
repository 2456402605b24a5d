"""Train MAGIC on VMAS ``balance`` (three robots carry a package on a pole to a goal) through
from_vmas, and compare its return with the untrained policy's.

    pip install "torch==2.13.0" -e ".[vmas]"
    python examples/train_vmas.py [--minutes 5] [--scenario balance] [--device cpu]
        [--run-dir runs/example_vmas] [--seed 0]

``magicgnn.envs.from_vmas(scenario, num_envs, device=...)`` builds one VMAS batch of
``num_envs`` worlds with discrete actions (9 per robot in ``balance``: the product of VMAS's
3 x 3 choices); observations and rewards stay torch tensors on ``--device``, so with the policy
on the same device nothing is copied to numpy. Episodes end when the package reaches the goal
or falls, or after 100 steps. VMAS reports no success: the measure is the episode's return summed
over the robots (the package's progress towards the goal; a fall costs 10 per robot). Logs, a
checkpoint and ``run.json`` go to ``--run-dir`` (``magicgnn eval`` / ``plot`` work on it, and
``magicgnn plot RUN_DIR --metric charts/episodic_return`` draws the curve).

The same run from the command line::

    magicgnn train vmas:balance --algo a2c --num-envs 64 --lr 1e-3 --policy-opt hidden_size=64 \\
        --time-limit 300 --total-steps 1e7
"""
import torch

from magicgnn import envs, policies
from magicgnn.rl import TrainConfig
from magicgnn.runs import comparison_line, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options

ap = example_parser(__doc__.split("\n")[0], total_steps=1e7, run_dir="runs/example_vmas", num_envs=64,
                    eval_episodes=100)  # --total-steps: at most; --num-envs: worlds simulated together
ap.add_argument("--minutes", type=float, default=5.0, help="training time")
ap.add_argument("--scenario", default="balance", help="a VMAS scenario (navigation, transport, ...)")
ap.add_argument("--device", default="cpu", help="torch device of VMAS and of the policy")
args = ap.parse_args()

torch.set_num_threads(args.threads)
name, options = f"vmas:{args.scenario}", {"device": args.device}
config = TrainConfig.for_algo("a2c", num_envs=args.num_envs, rollout_steps=20, lr=1e-3,
                              total_steps=int(args.total_steps), time_limit_s=args.minutes * 60,
                              seed=args.seed, checkpoint_every=0, device=args.device)
env = envs.make(name, num_envs=config.num_envs, seed=args.seed, **options)
test_env = envs.make(name, num_envs=min(50, args.eval_episodes), seed=10_000 + args.seed, **options)
torch.manual_seed(args.seed)
policy = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=64)
spec = {"env": name, "env_options": options, "policy": "magic", "policy_options": {"hidden_size": 64},
        "train": config.to_dict()}


def show_untrained(before):  # printed at once, before the (longer) training
    print(f"{name}: untrained MAGIC  return {before.episodic_return:.2f}  steps {before.steps_taken:.1f}",
          flush=True)


result = train_and_compare(env, policy, config, test_env, episodes=args.eval_episodes,
                           seed=10_000 + args.seed, run_dir=args.run_dir, run_spec=spec,
                           on_before=show_untrained, force=True)  # an example starts over in its folder
print(comparison_line(name, result, ("episodic_return", "steps_taken")), flush=True)
