"""Train MAGIC with a communication range on a 50-predator Predator-Prey, and print what training
and the messages changed.

    python examples/train_large_team.py [--total-steps 150000] [--radius 3] [--predators 50]
        [--run-dir runs/example_large_team] [--seed 0]

Fifty predators on a 12x12 grid see only their own cell (vision 0) and know their own
coordinates; one fixed prey. Each step MAGIC builds a candidate graph from the predators' cells
(``info["positions"]``): a predator may hear the others within ``--radius`` cells, and its
Scheduler picks among them. The communication runs on those candidate edges only (the sparse
form, cost linear in the edges), so nothing crosses the range, the Scheduler's encoder included.

The script evaluates the untrained and the trained policy on the same episodes and prints the
return (summed over predators, higher is better), the steps taken, the density over all pairs
and over the candidate edges, and the trained policy's return with its messages blocked (what
the messages are worth). About 7 minutes on one core with the defaults. Logs and a checkpoint go
to ``--run-dir`` (``magicgnn eval RUN_DIR`` works on it).
"""
import torch

from magicgnn import envs, policies
from magicgnn.rl import TrainConfig, evaluate
from magicgnn.runs import comparison_line, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options

ap = example_parser(__doc__.split("\n")[0], total_steps=1.5e5, run_dir="runs/example_large_team",
                    num_envs=32, eval_episodes=200)
ap.add_argument("--radius", type=float, default=3.0, help="communication range in grid cells")
ap.add_argument("--predators", type=int, default=50, help="team size")
args = ap.parse_args()

torch.set_num_threads(args.threads)
env_name = "predator_prey"
env_options = dict(dim=12, n_predators=args.predators, vision=0, max_steps=20,
                   observation="coordinates")
policy_options = dict(hidden_size=64, candidate_graph=f"radius:{args.radius:g}")
config = TrainConfig(num_envs=args.num_envs, rollout_steps=20, total_steps=int(args.total_steps),
                     seed=args.seed, checkpoint_every=0)

env = envs.make(env_name, num_envs=config.num_envs, seed=args.seed, **env_options)
torch.manual_seed(args.seed)
policy = policies.make("magic", env.obs_dim, env.num_actions, **policy_options)
test_env = envs.make(env_name, num_envs=min(50, args.eval_episodes), seed=10_000 + args.seed,
                     **env_options)
spec = {"env": env_name, "env_options": env_options, "policy": "magic",
        "policy_options": policy_options, "train": config.to_dict()}


def densities(r) -> str:
    return (f"density {sum(r.density) / len(r.density):.3f} of all pairs, "
            f"{sum(r.density_candidates) / len(r.density_candidates):.3f} of the candidates")


def show_untrained(before):
    print(f"{args.predators} predators, radius {args.radius:g}: untrained MAGIC  return "
          f"{before.episodic_return:.2f}  steps taken {before.steps_taken:.2f}  "
          f"{densities(before)}", flush=True)


result = train_and_compare(env, policy, config, test_env, episodes=args.eval_episodes,
                           seed=10_000 + args.seed, run_dir=args.run_dir, run_spec=spec,
                           on_before=show_untrained, force=True)
print(comparison_line(env_name, result, measures=("episodic_return", "steps_taken")), flush=True)
after = result.after
blocked = evaluate(policy, test_env, episodes=args.eval_episodes, seed=10_000 + args.seed,
                   comm_blocked=True)
print(f"trained: {densities(after)}; return {after.episodic_return:.2f} with messages, "
      f"{blocked.episodic_return:.2f} with them blocked", flush=True)
print(f"results in {args.run_dir}/: metrics.csv (magicgnn plot {args.run_dir} --metric "
      f"charts/episodic_return), checkpoint.pt (magicgnn eval {args.run_dir})", flush=True)
