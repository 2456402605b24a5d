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

``measure``: the game's physical quantities from GRF's raw observations recorded by ``run
--trace`` (the episodes of the reference scripts): ball speed (pitch units per 0.1 s step) in the steps
after a shot and after a short pass, its loss of speed per step while rolling, the defender's,
keeper's and attackers' speeds, how many steps the keeper takes to start moving after a shot,
and how the episodes end after a shot::

    python experiments/sim_vs_grf.py run --env grf_3v2 --out grf.json --trace grf_trace.npz
    python experiments/sim_vs_grf.py measure grf_trace.npz --out grf_measure.json
"""
from __future__ import annotations

import argparse
import io
import json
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
    from magicgnn.rl.checkpoint import write_atomic

    arrays = {k: np.stack([row[k] for row in trace]) for k in trace[0]}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(path, buf.getvalue())


def _write_json(path: str, payload) -> None:
    from magicgnn.rl.checkpoint import write_atomic

    write_atomic(path, json.dumps(payload, indent=1).encode())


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


def play_batched(env_name: str, policies, episodes: int, seed: int, calibrated: bool = False,
                 num_envs: int = 50) -> list[dict]:
    """:func:`play` for the batched simulator: ``num_envs`` copies (seed ``seed``), each
    contributing its first ``episodes / num_envs`` episodes (so short episodes are not
    over-represented)."""
    from magicgnn.envs import make

    if episodes % num_envs:
        raise ValueError(f"episodes: expected a multiple of {num_envs}, got {episodes}")
    per = episodes // num_envs
    overrides = {}
    if calibrated:
        from magicgnn.envs.soccer import GRF_CALIBRATED

        overrides = dict(GRF_CALIBRATED)
    runs = []
    for policy in policies:
        env = make(env_name, num_envs=num_envs, seed=seed, include_sticky_actions=True, **overrides)
        act = _policy(policy)
        obs, _ = env.reset(seed=seed)
        count = np.zeros(num_envs, int)
        success, length, reason = [], [], []
        t0 = time.perf_counter()
        steps = 0
        while (count < per).any():
            obs, _, _, _, info = env.step(act(obs))
            steps += num_envs
            take = info["episode_done"] & (count < per)
            success += info["episode_success"][take].astype(int).tolist()
            length += info["episode_length"][take].astype(int).tolist()
            reason += info["end_reason"][take].astype(int).tolist()
            count += info["episode_done"]
        wall = time.perf_counter() - t0
        runs.append(dict(env=env_name, policy=policy, calibrated=calibrated, seed=seed, episodes=len(success),
                         num_envs=num_envs, steps=steps, wall_s=round(wall, 2), steps_per_s=round(steps / wall, 1),
                         success=success, length=length, end_reason=reason))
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


def measure(trace_path: str) -> dict:
    """Physical quantities of the real game from a ``run --trace`` file (GRF's raw
    observations before every step, the step's actions and how the episode ended). GRF's
    ``*_direction`` vectors are displacements per step (checked: ``ball_direction`` against the
    next step's change of ``ball``, ``ratio_direction_to_displacement``)."""
    from magicgnn.envs.soccer import SHORT_PASS, SHOT

    t = np.load(trace_path)
    ep, acts = t["episode"], t["actions"]
    n = len(ep)
    nxt_same = np.r_[ep[1:] == ep[:-1], False]             # row i + 1 is the same episode
    bd = t["ball_direction"]
    speed_xy = np.linalg.norm(bd[:, :2], axis=1)
    disp = np.r_[np.linalg.norm(np.diff(t["ball"][:, :2], axis=0), axis=1), np.nan]
    moving = nxt_same & (disp > 0.003)
    m = {"ratio_direction_to_displacement": (speed_xy[1:][moving[:-1]] / disp[:-1][moving[:-1]]).tolist()}
    rd = np.linalg.norm(t["right_dir"], axis=2)
    ld = np.linalg.norm(t["left_dir"], axis=2)
    m["defender_speed"] = rd[:, 1].tolist()
    m["keeper_speed"] = rd[:, 0].tolist()
    owner_left = t["owner_team"] == 0
    carrier_speed = ld[np.arange(n), np.clip(t["owner_player"], 0, 3)]
    m["carrier_speed"] = carrier_speed[owner_left].tolist()
    m["attacker_speed"] = ld[:, 1:].ravel().tolist()
    m["ball_height_at_rest"] = t["ball"][owner_left, 2].tolist()
    # the carrier's command at each step: agent i controls left player active[i]
    carrier_act = np.full(n, -1)
    for i in range(acts.shape[1]):
        mine = owner_left & (t["active"][:, i] == t["owner_player"])
        carrier_act[mine] = acts[mine, i]
    for kind, code in (("shot", SHOT), ("pass", SHORT_PASS)):
        speeds, speeds_z, react, decel, outcome, dist = [], [], [], [], [], []
        for i in np.flatnonzero(carrier_act == code):
            # the ball leaves the foot within a few steps (GRF plays a kick animation)
            j, k = i + 1, None
            while j < n and ep[j] == ep[i] and j <= i + 6:
                if t["owner_team"][j] == -1:
                    k = j
                    break
                j += 1
            if k is None:
                continue
            run = [k]
            while run[-1] + 1 < n and ep[run[-1] + 1] == ep[i] and t["owner_team"][run[-1] + 1] == -1 and len(run) < 12:
                run.append(run[-1] + 1)
            sp = speed_xy[run]
            speeds.append(float(sp[:2].max()))
            speeds_z.append(float(bd[run[0], 2]))
            if len(sp) >= 4:
                decel.extend((sp[1:-1] - sp[2:]).tolist())
            outcome.append(int(t["end_reason"][ep == ep[i]][-1]))
            dist.append(float(np.linalg.norm(t["ball"][i, :2] - [1.0, 0.0])))
            if kind == "shot":
                moved = [r - i for r in run if rd[r, 0] > 0.004]
                react.append(moved[0] if moved else None)
            if kind == "shot":
                m.setdefault("shot_kick_delay_steps", []).append(k - i)
        m[f"{kind}_speed"] = speeds
        m[f"{kind}_speed_z"] = speeds_z
        m[f"{kind}_rolling_speed_loss"] = decel
        m[f"{kind}_end_reason"] = outcome
        m[f"{kind}_distance_to_goal"] = dist
        if kind == "shot":
            m["keeper_reaction_steps"] = react
    return m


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
    p_meas = sub.add_parser("measure", help="the game's quantities from a run --trace file")
    p_meas.add_argument("trace")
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

        if args.env == "soccer_3v2" and args.episodes % 50 == 0:
            runs = play_batched(args.env, args.policies, args.episodes, args.seed, args.calibrated)
        else:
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
        m = measure(args.trace)
        _write_json(args.out, m)
        print(_describe(m))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
