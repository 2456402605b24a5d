"""Why Traffic Junction easy traps policy-gradient learners, and what a trained policy does.

    python experiments/tj_analysis.py scripted            # scripted policies: return and success
    python experiments/tj_analysis.py probe RUN_DIR       # a trained policy's P(brake) by situation
    python experiments/tj_analysis.py messages RUN_DIR    # MAGIC: does each car get its own message?

``scripted`` plays fixed rules on ``traffic_junction_easy`` (two one-way roads crossing at one
junction cell; cars enter with ``p_arrive`` per step at each road) and prints the mean episode
return (summed over cars) and success of each, optionally with random braking mixed in:

* ``all_gas``: never brake (where every learner we ran without an exploration floor ended up);
* ``yield``: a vertical car in front of the junction brakes while a horizontal car is also in
  front of it (both would enter the junction together);
* ``yield_if_alone``: the same, only when no car is right behind the yielding car;
* ``yield_and_followers``: ``yield``, and every vertical car right behind a braking car brakes
  too (what communication makes possible: the follower cannot see the horizontal car);
* ``yield_keep_distance``: ``yield``, and every car whose next cell holds a car brakes (the
  local rule a car can follow without messages; it backs up the queue onto the arrival cell,
  where new cars enter regardless of who is there).

Cars that share a cell keep sharing it when both gas, so a rear-end collision costs both cars
-10 on *every* remaining step, whereas a junction collision costs -10 once. That is why
``yield`` has a *lower* return than ``all_gas`` although it succeeds far more often: a lone
car's braking is punished unless the car behind brakes with it, and learning that needs the two
to explore together.

``probe`` runs a trained policy (sampling, 200 environments x 400 steps) and reports the mean
probability of braking in four situations: a vertical car in front of the junction with a
horizontal car also in front of it, with and without a car right behind; a horizontal car in
front of the junction with a vertical one; every other car. Two more rows split out cars of
"every other car": the car right behind a front car of its road, when the other road's front
cell also holds a car (a conflict it cannot see) and when it does not. A follower that brakes
more in the first row than in the second learned it from messages.

``messages`` (MAGIC runs) compares how much the decoded message ``m_i`` varies between the cars
of one environment with how much it varies overall. On a complete graph with self-loops a GAT
layer gives every receiver nearly the same attention weights (the receiver's term
``a_1^T W h_i`` is shared by all its scores and cancels in the softmax unless the LeakyReLU
bends), so every car receives nearly the same message: a within/overall ratio near 0. The
command reads any MAGIC run (on other environments ignore the last column, which assumes Traffic
Junction's actions 0 = gas, 1 = brake).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

JUNCTION = 3  # index of the junction cell along both easy routes (route length 7)
VERTICAL, HORIZONTAL = 0, 1  # route ids of the easy level


def _situations(s: dict) -> dict:
    """Boolean [B, N] masks of the situations from an env state (``env.get_state()``)."""
    alive, route, pos = s["alive"], s["route"], s["route_pos"]
    front = alive & (pos == JUNCTION - 1)
    h_front = (front & (route == HORIZONTAL)).any(1, keepdims=True)
    v_front = (front & (route == VERTICAL)).any(1, keepdims=True)
    v_behind = (alive & (route == VERTICAL) & (pos == JUNCTION - 2)).any(1, keepdims=True)
    conflict_v = front & (route == VERTICAL) & h_front
    # the car right behind a front car: it cannot see the other road's front car (two rows or
    # columns away with vision 1), so braking more when there is a conflict needs messages
    second = alive & (pos == JUNCTION - 2)
    own_front = np.where(route == VERTICAL, v_front, h_front)
    other_front = np.where(route == VERTICAL, h_front, v_front)
    return {"vertical, conflict, alone": conflict_v & ~v_behind,
            "vertical, conflict, car behind": conflict_v & v_behind,
            "horizontal, conflict": front & (route == HORIZONTAL) & v_front,
            "every other car": alive & ~front,
            "behind a front car, conflict": second & own_front & other_front,
            "behind a front car, no conflict": second & own_front & ~other_front,
            "_conflict_v": conflict_v, "_v_behind": v_behind}


def all_gas(s):
    return np.zeros_like(s["route"])


def yield_(s):
    return _situations(s)["_conflict_v"].astype(np.int64)


def yield_if_alone(s):
    sit = _situations(s)
    return (sit["_conflict_v"] & ~sit["_v_behind"]).astype(np.int64)


def yield_and_followers(s):
    alive, route, pos = s["alive"], s["route"], s["route_pos"]
    a = yield_(s)
    for k in range(JUNCTION - 2, -1, -1):  # from the junction backwards: brake behind a braking car
        ahead_brakes = ((a == 1) & (route == VERTICAL) & (pos == k + 1)).any(1, keepdims=True)
        a = np.where(alive & (route == VERTICAL) & (pos == k) & ahead_brakes, 1, a)
    return a


def yield_keep_distance(s):
    alive, route, pos = s["alive"], s["route"], s["route_pos"]
    N = route.shape[1]
    # a car brakes whenever the next cell of its route holds a car (of its own road, or of the
    # other road in the junction): visible with vision 1, so this rule needs no messages
    same = (route[:, :, None] == route[:, None, :]) & (pos[:, None, :] == pos[:, :, None] + 1)
    into_junction = (pos[:, :, None] == JUNCTION - 1) & (pos[:, None, :] == JUNCTION)
    blocked = (alive[:, None, :] & (same | into_junction) & ~np.eye(N, dtype=bool)).any(2)
    return (yield_(s).astype(bool) | (alive & blocked)).astype(np.int64)


RULES = {"all_gas": all_gas, "yield": yield_, "yield_if_alone": yield_if_alone,
         "yield_and_followers": yield_and_followers, "yield_keep_distance": yield_keep_distance}


def play(rule, p_arrive=0.3, brake_noise=0.0, episodes=2000, num_envs=200, seed=0):
    """Mean episode return and success of ``rule``; with probability ``brake_noise`` a car takes
    a uniformly random action instead."""
    from magicgnn.envs import make

    env = make("traffic_junction_easy", num_envs=num_envs, seed=seed, p_arrive=p_arrive)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    total, succ = 0.0, []
    while len(succ) < episodes:
        a = rule(env.get_state())
        noisy = rng.random(a.shape) < brake_noise
        a = np.where(noisy, rng.integers(0, 2, a.shape), a)
        _, r, term, trunc, info = env.step(a)
        total += float(r.sum())
        done = np.logical_or(term, trunc)
        succ.extend(np.asarray(info["episode_success"])[done].tolist())
    return total / len(succ), float(np.mean(succ))


def cmd_scripted(args) -> int:
    print(f"{'rule':<22}{'p_arrive':>9}{'noise':>7}{'return':>10}{'success':>9}")
    for p in args.p_arrive:
        for noise in args.noise:
            for name, rule in RULES.items():
                ret, s = play(rule, p, noise, args.episodes)
                print(f"{name:<22}{p:>9.2f}{noise:>7.2f}{ret:>10.2f}{s:>9.3f}", flush=True)
    return 0


def _load(run_dir: str, num_envs: int, seed: int):
    """A trained run's environment (``num_envs`` copies) and policy in eval mode, one thread."""
    import torch

    from magicgnn.runs import load_trained

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    spec, env, policy, ck = load_trained(run_dir, num_envs, seed)
    policy.eval()
    return spec, env, policy, ck


def _rollout(policy, env, steps: int, seed: int, choose):
    """Plays ``policy`` for ``steps`` steps from ``env.reset(seed)`` (``magicgnn.rl.rollout.EnvLoop``);
    yields ``(res, alive)`` before each env step (``env.get_state()`` is still the state ``res``
    was computed from; ``res.log_probs`` [B, N, A]), then steps with the actions ``choose(res)``."""
    import torch

    from magicgnn.rl.rollout import EnvLoop

    loop = EnvLoop(env, policy)
    loop.reset(seed=seed)
    with torch.no_grad():
        for _ in range(steps):
            res = loop.act(greedy=True)  # the actions come from choose(res)
            yield res, loop.alive.numpy()
            loop.step(res, actions=choose(res))


def cmd_probe(args) -> int:
    import torch

    spec, env, policy, ck = _load(args.run_dir, 200, args.seed)
    if not spec["env"].startswith("traffic_junction_easy"):
        raise SystemExit(f"probe: expected a traffic_junction_easy run, got {spec['env']!r}")
    gen = torch.Generator().manual_seed(args.seed)

    def sample(res):
        probs = res.log_probs.exp()  # [B, N, 2]
        return torch.multinomial(probs.reshape(-1, 2), 1, generator=gen).view(probs.shape[:-1])

    found = {}
    for res, _ in _rollout(policy, env, args.steps, args.seed, sample):
        p_brake = res.log_probs.exp()[..., 1].numpy()
        for k, m in _situations(env.get_state()).items():
            if not k.startswith("_"):
                found.setdefault(k, []).extend(p_brake[m].tolist())
    print(f"{args.run_dir} (update {ck['update']}, {ck['global_step']:,} env steps)")
    print(f"{'situation':<32}{'cars':>8}{'mean P(brake)':>15}")
    for k, v in found.items():
        print(f"{k:<32}{len(v):>8}{np.mean(v) if v else float('nan'):>15.3f}")
    return 0


def spread(z, alive):
    """Mean squared distance of alive agents' vectors ``z`` ``[B, N, C]`` to their environment's
    mean (within) and to the mean over every alive agent of every environment (overall).
    Environments with fewer than two alive agents are left out of the within term."""
    a = alive.astype(bool)
    keep = a.sum(1) >= 2
    zk, ak = z[keep], a[keep][..., None]  # [K, N, C], [K, N, 1]
    mean_k = (zk * ak).sum(1, keepdims=True) / ak.sum(1, keepdims=True)
    within = float((((zk - mean_k) ** 2) * ak).sum() / ak.sum()) if keep.any() else float("nan")
    za = z[a]
    overall = float(((za - za.mean(0)) ** 2).sum(-1).mean()) if len(za) else float("nan")
    return within, overall


def cmd_messages(args) -> int:
    """Does each car get its own message? The spread of MAGIC's decoded message ``m_i`` and of
    the hidden state ``h_i`` within an environment against their spread overall, and how much of
    the brake-minus-gas logit each of the two moves (when the policy head is linear in
    ``[h || m]``; with ``head_hidden`` that column is left out)."""
    import torch

    spec, env, policy, ck = _load(args.run_dir, 100, args.seed)
    if spec["policy"] != "magic":
        raise SystemExit(f"messages: expected a magic run, got {spec['policy']!r}")
    H = policy.hidden_size
    head_in = {}
    linear = policy.head_trunk is None
    first = policy.heads if linear else policy.head_trunk  # its input is [h || m]
    first.register_forward_hook(lambda mod, inp, out: head_in.update(x=inp[0]))
    w = policy.heads.policy_head.weight  # [A, 2H] when linear
    rows = {"h": [], "m": []}
    logit = {"h": [], "m": []}
    sample = lambda res: torch.distributions.Categorical(logits=res.log_probs).sample()
    for res, alive in _rollout(policy, env, args.steps, args.seed, sample):
        x = head_in["x"]
        for k, part, wk in (("h", x[..., :H], w[:, :H]), ("m", x[..., H:], w[:, H:])):
            rows[k].append(spread(part.numpy(), alive))
            if linear:
                gap = part @ (wk[1] - wk[0])  # brake minus gas contribution, [B, N]
                logit[k].append(gap[torch.as_tensor(alive)])
    print(f"{args.run_dir} (update {ck['update']}, {ck['global_step']:,} env steps)")
    print(f"{'vector':<22}{'within env':>12}{'overall':>10}{'ratio':>8}{'std of brake-gas logit':>25}")
    for k, name in (("h", "hidden state h"), ("m", "decoded message m")):
        wi, ov = np.nanmean([r[0] for r in rows[k]]), np.nanmean([r[1] for r in rows[k]])
        std = f"{float(torch.cat(logit[k]).std()):.3f}" if linear else "n/a (head_hidden)"
        print(f"{name:<22}{wi:>12.4f}{ov:>10.4f}{wi / ov:>8.3f}{std:>25}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("scripted", help="scripted policies: return and success")
    p.add_argument("--p-arrive", type=float, nargs="+", default=[0.3])
    p.add_argument("--noise", type=float, nargs="+", default=[0.0])
    p.add_argument("--episodes", type=int, default=2000)
    p.set_defaults(func=cmd_scripted)
    p = sub.add_parser("probe", help="a trained policy's P(brake) by situation")
    p.add_argument("run_dir")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--seed", type=int, default=1)
    p.set_defaults(func=cmd_probe)
    p = sub.add_parser("messages", help="a MAGIC run: does each car get its own message?")
    p.add_argument("run_dir")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--seed", type=int, default=1)
    p.set_defaults(func=cmd_messages)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
