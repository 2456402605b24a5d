"""The soccer simulator (``soccer_3v2``) beside Google Research Football (``grf_3v2``).

``run``: plays the scripted reference policies of ``envs/soccer_scripted.py`` (``idle``,
``run_and_shoot``, ``passing``) for a number of episodes on one environment (one copy,
``include_sticky_actions=True`` so the scripts can see their sprint and run direction, the
same seed on both) and stores, per episode, success, length and end reason (1 goal, 2 out of
play, 3 possession change, 4 the 80-step cap) in a JSON file (written atomically)::

    python experiments/sim_vs_grf.py run --env soccer_3v2 --episodes 1000 --out sim.json
    python experiments/sim_vs_grf.py run --env grf_3v2 --episodes 1000 --out grf.json
    python experiments/sim_vs_grf.py run --env soccer_3v2 --calibrated --out sim_cal.json

``table``: the Markdown table of one or more such files (means with standard errors: ``sqrt(p
(1 - p) / n)`` for a rate, ``std / sqrt(n)`` for the length)::

    python experiments/sim_vs_grf.py table grf.json sim.json sim_cal.json

``measure``: the game's physical quantities from GRF's raw observations, over episodes of the
reference scripts (needs ``gfootball``): ball speed (pitch units per 0.1 s step) in the steps
after a shot and after a short pass, its loss of speed per step while rolling, the defender's,
keeper's and attackers' speeds, how many steps the keeper takes to start moving after a shot,
and how the episodes end after a shot::

    python experiments/sim_vs_grf.py measure --episodes 300 --out grf_measure.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

POLICIES = ("idle", "run_and_shoot", "passing")
REASONS = {1: "goal", 2: "out", 3: "possession", 4: "cap"}


def _policy(name: str):
    from magicgnn.envs import soccer_scripted as S

    return {"idle": S.idle_policy, "run_and_shoot": S.run_and_shoot_policy,
            "passing": S.passing_policy}[name]


def _write_trace(path: str, trace: list) -> None:
    arrays = {k: np.stack([row[k] for row in trace]) for k in trace[0]}
    tmp = f"{path}.tmp{os.getpid()}.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _write_json(path: str, payload) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump(payload, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _make(env_name: str, seed: int, calibrated: bool):
    from magicgnn.envs import make

    overrides = {}
    if calibrated:
        if env_name != "soccer_3v2":
            raise ValueError("--calibrated: only for --env soccer_3v2")
        from magicgnn.envs.soccer import GRF_CALIBRATED

        overrides = dict(GRF_CALIBRATED)
    return make(env_name, num_envs=1, seed=seed, include_sticky_actions=True, **overrides)


def _trace_row(raw: list, actions: np.ndarray) -> dict:
    """The parts of GRF's raw observation (controlled player 0's view) that ``measure`` uses."""
    o = raw[0]
    return dict(actions=np.asarray(actions, np.int8).ravel(), ball=np.asarray(o["ball"], np.float32),
                ball_direction=np.asarray(o["ball_direction"], np.float32),
                left=np.asarray(o["left_team"], np.float32), right=np.asarray(o["right_team"], np.float32),
                left_dir=np.asarray(o["left_team_direction"], np.float32),
                right_dir=np.asarray(o["right_team_direction"], np.float32),
                owner_team=np.int8(o["ball_owned_team"]), owner_player=np.int8(o["ball_owned_player"]),
                game_mode=np.int8(o["game_mode"]), active=np.asarray([r["active"] for r in raw], np.int8))


def play(env_name: str, policies, episodes: int, seed: int, calibrated: bool = False,
         flush=None, trace: list | None = None) -> list[dict]:
    """``episodes`` episodes of each scripted policy (one copy of ``env_name`` per policy, all
    seeded with ``seed``), played round-robin, one episode of each in turn, so that a run cut
    short still covers every policy; per-episode ``success`` (0/1), ``length`` (steps) and
    ``end_reason``. ``flush(runs)`` is called every 10 rounds; ``trace`` (GRF only) collects
    per-step raw data, one dict per step (``episode`` numbers the episodes of the trace)."""
    runs, envs, obs, acts = [], [], [], []
    for policy in policies:
        env = _make(env_name, seed, calibrated)
        o, _ = env.reset(seed=seed)
        envs.append(env)
        obs.append(o)
        acts.append(_policy(policy))
        runs.append(dict(env=env_name, policy=policy, calibrated=calibrated, seed=seed, episodes=0,
                         steps=0, wall_s=0.0, success=[], length=[], end_reason=[]))
    episode_id = 0
    for rnd in range(episodes):
        for k, run in enumerate(runs):
            t0 = time.perf_counter()
            while True:
                a = acts[k](obs[k])
                if trace is not None:
                    row = _trace_row(envs[k]._raw[0], a)
                    row.update(policy=np.int8(k), episode=np.int32(episode_id))
                obs[k], _, _, _, info = envs[k].step(a)
                run["steps"] += 1
                if trace is not None:
                    row.update(end_reason=np.int8(info["end_reason"][0]))
                    trace.append(row)
                if info["episode_done"][0]:
                    run["success"].append(int(info["episode_success"][0]))
                    run["length"].append(int(info["episode_length"][0]))
                    run["end_reason"].append(int(info["end_reason"][0]))
                    run["episodes"] += 1
                    episode_id += 1
                    break
            run["wall_s"] = round(run["wall_s"] + time.perf_counter() - t0, 2)
            run["steps_per_s"] = round(run["steps"] / max(run["wall_s"], 1e-9), 1)
        if flush is not None and (rnd + 1) % 10 == 0:
            flush(runs)
    for env in envs:
        env.close()
    return runs


def summarise(run: dict) -> dict:
    """Means and standard errors of one :func:`play` result."""
    n = len(run["success"])
    out = {"n": n}
    s = np.asarray(run["success"], float)
    out["success"] = (s.mean(), np.sqrt(s.mean() * (1 - s.mean()) / n))
    ln = np.asarray(run["length"], float)
    out["length"] = (ln.mean(), ln.std(ddof=1) / np.sqrt(n) if n > 1 else 0.0)
    r = np.asarray(run["end_reason"])
    for code, name in REASONS.items():
        p = (r == code).mean()
        out[name] = (p, np.sqrt(p * (1 - p) / n))
    return out


def table(runs: list[dict]) -> str:
    lines = ["| policy | env | episodes | success % | length (steps) | goal % | out % | possession % | cap % |",
             "|---|---|---|---|---|---|---|---|---|"]
    for run in sorted(runs, key=lambda r: (POLICIES.index(r["policy"]), r["env"], r["calibrated"])):
        s = summarise(run)
        label = run["env"] + (" (calibrated)" if run["calibrated"] else "")
        pct = lambda k: f"{100 * s[k][0]:.1f} ± {100 * s[k][1]:.1f}"
        lines.append(f"| {run['policy']} | {label} | {s['n']} | {pct('success')} | "
                     f"{s['length'][0]:.1f} ± {s['length'][1]:.1f} | {pct('goal')} | {pct('out')} | "
                     f"{pct('possession')} | {pct('cap')} |")
    return "\n".join(lines)


def measure(episodes: int, seed: int) -> dict:
    """Physical quantities of the real game from GRF's raw observations (see the module doc)."""
    from magicgnn.envs import make
    from magicgnn.envs.soccer import SHORT_PASS, SHOT

    env = make("grf_3v2", num_envs=1, seed=seed, include_sticky_actions=True)
    m = {k: [] for k in ("shot_speed", "shot_speed_z", "pass_speed", "pass_speed_z", "roll_decel",
                         "defender_speed", "keeper_speed", "attacker_speed", "carrier_speed",
                         "keeper_react_steps", "shot_outcome", "shot_distance", "direction_vs_diff",
                         "start_owner_step", "idle_tackle_step")}
    for policy in ("run_and_shoot", "passing", "idle"):
        act = _policy(policy)
        obs, _ = env.reset(seed=seed)
        done_eps = 0
        prev = env._raw[0][0]
        kick = None          # (kind, step of the kick) while the kicked ball is free
        since_kick = []      # ball speeds after the kick
        keeper_moved = None
        t = 0
        owned_at = None
        while done_eps < episodes:
            a = act(obs)
            raw_before = env._raw[0]
            carrier = [i for i, o in enumerate(raw_before) if o["ball_owned_team"] == 0
                       and o["ball_owned_player"] == o["active"]]
            obs, _, _, _, info = env.step(a)
            t += 1
            done = bool(info["episode_done"][0])
            cur = env._raw[0][0] if not done else None
            if carrier and a[0, carrier[0]] in (SHOT, SHORT_PASS) and kick is None:
                kick = ("shot" if a[0, carrier[0]] == SHOT else "pass", t,
                        float(np.linalg.norm(np.asarray(raw_before[0]["ball"][:2]) - [1.0, 0.0])))
                since_kick, keeper_moved = [], None
            if cur is not None:
                bd = np.asarray(cur["ball_direction"], float)
                dpos = np.asarray(cur["ball"], float) - np.asarray(prev["ball"], float)
                m["direction_vs_diff"].append([float(np.linalg.norm(bd[:2])), float(np.linalg.norm(dpos[:2]))])
                rd = np.linalg.norm(np.asarray(cur["right_team_direction"], float), axis=1)
                ld = np.linalg.norm(np.asarray(cur["left_team_direction"], float), axis=1)
                m["keeper_speed"].append(float(rd[0]))
                m["defender_speed"].append(float(rd[1]))
                m["attacker_speed"].extend(float(x) for x in ld[1:])
                if cur["ball_owned_team"] == 0:
                    m["carrier_speed"].append(float(ld[cur["ball_owned_player"]]))
                    if owned_at is None:
                        owned_at = t
                if kick is not None and cur["ball_owned_team"] == -1:
                    since_kick.append([float(np.linalg.norm(bd[:2])), float(bd[2])])
                    if keeper_moved is None and rd[0] > 0.004 and kick[0] == "shot":
                        keeper_moved = t - kick[1]
                elif kick is not None:
                    kick = _close_kick(m, kick, since_kick, keeper_moved, None)
                prev = cur
            if done:
                reason = int(info["end_reason"][0])
                if kick is not None:
                    kick = _close_kick(m, kick, since_kick, keeper_moved, reason)
                if policy == "idle":
                    m["idle_tackle_step"].append(int(info["episode_length"][0]))
                m["start_owner_step"].append(owned_at)
                owned_at = None
                done_eps += 1
                prev = env._raw[0][0]
    env.close()
    return m


def _close_kick(m, kick, since_kick, keeper_moved, reason):
    kind, _, dist = kick
    if since_kick:
        m[f"{kind}_speed"].append(since_kick[0][0])
        m[f"{kind}_speed_z"].append(since_kick[0][1])
        sp = [s for s, _ in since_kick]
        if len(sp) >= 3:
            m["roll_decel"].extend(float(a - b) for a, b in zip(sp[1:-1], sp[2:]))
    if kind == "shot":
        m["keeper_react_steps"].append(keeper_moved)
        m["shot_outcome"].append(reason)
        m["shot_distance"].append(dist)
    return None


def _describe(m: dict) -> str:
    lines = ["| quantity | n | median | mean | 10-90 % |", "|---|---|---|---|---|"]
    for k, v in m.items():
        vals = [x for x in v if x is not None and not isinstance(x, list)]
        if not vals:
            continue
        a = np.asarray(vals, float)
        lines.append(f"| {k} | {len(a)} | {np.median(a):.4f} | {a.mean():.4f} | "
                     f"{np.quantile(a, 0.1):.4f} - {np.quantile(a, 0.9):.4f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_run = sub.add_parser("run", help="play the reference policies on one environment")
    p_run.add_argument("--env", choices=("soccer_3v2", "grf_3v2"), required=True)
    p_run.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    p_run.add_argument("--episodes", type=int, default=1000)
    p_run.add_argument("--seed", type=int, default=0)
    p_run.add_argument("--calibrated", action="store_true",
                       help="soccer_3v2 with envs.soccer.GRF_CALIBRATED")
    p_run.add_argument("--out", required=True)
    p_run.add_argument("--trace", help="grf_3v2: also store per-step raw data here (.npz) for `measure`")
    p_tab = sub.add_parser("table", help="Markdown table of run files")
    p_tab.add_argument("files", nargs="+")
    p_meas = sub.add_parser("measure", help="the game's quantities from GRF raw observations")
    p_meas.add_argument("--episodes", type=int, default=300, help="per reference policy")
    p_meas.add_argument("--seed", type=int, default=0)
    p_meas.add_argument("--out", required=True)
    args = parser.parse_args(argv)

    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    if args.cmd == "run":
        if args.episodes < 1:
            parser.error(f"--episodes: expected a positive int, got {args.episodes}")
        trace = [] if args.trace else None

        def flush(runs):
            _write_json(args.out, {"runs": runs})
            if trace:
                _write_trace(args.trace, trace)
            print(f"{args.env}: {min(r['episodes'] for r in runs)} episodes per policy", file=sys.stderr, flush=True)

        runs = play(args.env, args.policies, args.episodes, args.seed, args.calibrated, flush, trace)
        flush(runs)
        print(table(runs))
    elif args.cmd == "table":
        runs = []
        for f in args.files:
            with open(f) as fh:
                runs.extend(json.load(fh)["runs"])
        print(table(runs))
    else:
        m = measure(args.episodes, args.seed)
        _write_json(args.out, m)
        print(_describe(m))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
