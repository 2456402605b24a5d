"""How far per-slot credit is from per-agent credit on Traffic Junction (the credit fix).

A car that leaves the junction frees its slot for a later car, maybe in the same step
(``info["arrived"]``). Monte-Carlo returns cut at episode ends only (per slot, the trainer before
the fix) then include every later car's time penalties and collisions in that slot. This script collects batches with the
preset's (untrained) MAGIC policy, counts the handovers and prints the largest difference
between the per-slot and the per-agent Monte-Carlo return (gamma 1, bootstrapped at the batch
end) over the agent-steps that acted::

    python experiments/credit_leak.py                       # TJ easy, 32 envs, 3 batches x 20
    python experiments/credit_leak.py --preset tj_medium --num-envs 64

The per-agent returns are the trainer's (``magicgnn.rl.losses.discounted_returns`` with
``arrived``), checked against a per-car oracle in ``tests/rl/test_credit.py``.
"""
from __future__ import annotations

import argparse


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="tj_easy", help="a Traffic Junction preset")
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20, help="steps per batch")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import torch

    from magicgnn import envs, policies
    from magicgnn.rl import losses as L
    from magicgnn.rl.config import from_dict
    from magicgnn.runs.presets import get
    from magicgnn.rl.trainer import Trainer

    torch.set_num_threads(1)
    preset = get(args.preset)
    torch.manual_seed(args.seed)
    env = envs.make(preset.env, num_envs=args.num_envs, seed=args.seed)
    policy = policies.make("magic", env.obs_dim, env.num_actions, **preset.policy_options)
    config = from_dict({**preset.train, "num_envs": args.num_envs, "rollout_steps": args.steps})
    trainer = Trainer(env, policy, config)
    trainer.collector.reset(seed=args.seed)
    handovers = agent_steps = 0
    worst = 0.0
    for _ in range(args.batches):
        batch = trainer.collector.collect(args.steps, config.tbptt, grad=False)
        _, per_agent = trainer._advantages(batch)
        bootstrap = batch.next_value * batch.next_alive
        per_slot = L.discounted_returns(batch.rewards, batch.dones, bootstrap, config.gamma)
        acted = batch.alive
        worst = max(worst, float((per_slot - per_agent)[acted].abs().max()))
        handovers += int((batch.arrived & batch.alive).sum())  # alive before and after: a new car
        agent_steps += int(acted.sum())
    env.close()
    print(f"| preset | envs x batches x steps | same-step handovers | agent-steps | max |R_slot - R_agent| |")
    print("|---|---|---|---|---|")
    print(f"| {args.preset} | {args.num_envs} x {args.batches} x {args.steps} | {handovers} | "
          f"{agent_steps} | {worst:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
