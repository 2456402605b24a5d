"""Scripted reference policies on the highway junction: what "success" means at a traffic level.

    python experiments/highway_baselines.py [--p-arrive 0.03 0.1] [--episodes 256]

Prints, per arrival probability, the success rate (no crash and no timeout in the episode) and
the crashed, timed-out and through cars per episode of three policies that do not learn:

* ``always gas``: every car drives at 9 m/s; it fails by crashing.
* ``always brake``: every car stops at its spawn point; it fails by timing out (v0 of the env
  called this a success).
* ``yield rule``: a hand-written rule with *privileged* information (every car's position;
  ``magicgnn.envs.highway_scripted.yield_rule``, also the env's teacher).

Episodes: every one of the ``--num-envs`` environments contributes its first
``ceil(episodes / num_envs)``, as in ``magicgnn eval``.
"""
from __future__ import annotations

import argparse

import numpy as np

from magicgnn.envs import make
from magicgnn.envs.highway_scripted import BRAKE, GAS, always, yield_rule


def run(act, episodes: int, num_envs: int, seed: int, **env_options) -> dict:
    """Success rate and per-episode means of the env's counters for the scripted ``act``."""
    env = make("highway_junction", num_envs=num_envs, seed=seed, **env_options)
    _, info = env.reset(seed=seed)
    quota = -(-episodes // num_envs)
    done_count = np.zeros(num_envs, dtype=np.int64)
    running = np.zeros((num_envs, 3))
    finished = []  # [success, collisions, timeouts, exits] per counted episode
    while (done_count < quota).any():
        counting = done_count < quota
        _, _, _, _, info = env.step(act(env, info["alive"]))
        running += np.stack([info["collisions"], info["timeouts"], info["exits"]], axis=1)
        done = info["episode_done"]
        for b in np.flatnonzero(done & counting):
            finished.append([float(info["episode_success"][b]), *running[b]])
        running[done] = 0.0
        done_count += done
    env.close()
    f = np.asarray(finished)
    return {"episodes": len(f), "success": f[:, 0].mean(), "crashed": f[:, 1].mean(),
            "timed_out": f[:, 2].mean(), "through": f[:, 3].mean()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--p-arrive", type=float, nargs="+", default=[0.03, 0.1])
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=1234)
    args = ap.parse_args(argv)
    policies = {"always gas": always(GAS), "always brake": always(BRAKE), "yield rule": yield_rule()}
    print("| p_arrive | policy | success | crashed cars / ep. | timed-out cars / ep. | cars through / ep. |")
    print("|---|---|---|---|---|---|")
    for p in args.p_arrive:
        for name, act in policies.items():
            r = run(act, args.episodes, args.num_envs, args.seed, p_arrive=p)
            print(f"| {p:g} | {name} | {r['success']:.3f} | {r['crashed']:.2f} | "
                  f"{r['timed_out']:.2f} | {r['through']:.2f} |")


if __name__ == "__main__":
    main()
