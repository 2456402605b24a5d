"""Sim-to-game transfer: a MAGIC policy trained on the soccer simulator (``soccer_3v2``)
evaluated on the real Google Research Football (``grf_3v2``), beside MAGIC trained on the game
itself for about the same time (the anchor).

The two trainings on the results page ("Transfer: trained on the simulator, played on the
game"; SIM and GAME are run folders)::

    magicgnn train --preset soccer --seed 0 --time-limit 6600 --run-dir SIM \\
        --set entropy_coef=0.01 entropy_coef_decay_steps=6000000 \\
        --env-opt ball_deceleration=0.0005 pass_arrival_speed=0.01 own_keeper_line=-0.83 \\
        own_keeper_speed=0.012 carried_ball_leaves=true tackle_recovery_steps=40 \\
        'intercept_prob=[0.6,0.4]' control_radius=0.035          # = GRF_CALIBRATED
    magicgnn train grf_3v2 --preset soccer --algo mappo --num-envs 16 --seed 0 \\
        --time-limit 3600 --run-dir GAME                          # needs gfootball

``eval``: one trained run or model folder on each environment of ``--envs`` (``sim`` = the
run's own simulator settings, ``v0`` = the simulator's defaults, ``calibrated`` = ``soccer_3v2``
with ``GRF_CALIBRATED``, ``grf`` = the game), sampled and greedy actions, the same seed on all;
success, episode length and the end reasons, written atomically to ``--out`` (JSON)::

    python experiments/soccer_transfer.py eval SIM --envs sim v0 grf --episodes 200 \\
        --out docs/results/soccer_transfer.json
    python experiments/soccer_transfer.py eval GAME --envs sim --episodes 200 \\
        --out docs/results/soccer_anchor.json

``plot``: training success against trainer minutes of the simulator run and of the game run,
with the transfer figures of ``eval`` files as points at the end of the simulator run::

    python experiments/soccer_transfer.py plot --sim SIM --grf GAME \\
        --evals docs/results/soccer_transfer.json docs/results/soccer_anchor.json \\
        --out docs/figures/soccer_transfer.png

``table``: the Markdown table of ``eval`` files.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ENVS = ("sim", "v0", "calibrated", "grf")
REASONS = {1: "goal", 2: "out", 3: "possession", 4: "cap"}


def _target(name: str):
    """``(env, env_options)`` for ``magicgnn.runs.load_trained``; ``(None, None)``: the run's."""
    if name == "sim":
        return None, None
    if name == "v0":
        return "soccer_3v2", {}
    if name == "calibrated":
        from magicgnn.envs.soccer import GRF_CALIBRATED

        return "soccer_3v2", dict(GRF_CALIBRATED)
    if name == "grf":
        return "grf_3v2", {}
    raise ValueError(f"--envs: expected some of {ENVS}, got {name!r}")


def evaluate_on(run_dir: str, env_name: str, episodes: int, num_envs: int, seed: int) -> dict:
    """Sampled and greedy evaluations of ``run_dir``'s policy on ``env_name`` (see ``ENVS``)
    with the end reasons of the finished episodes."""
    from magicgnn.runs import load_trained
    from magicgnn.rl.evaluate import evaluate

    env, options = _target(env_name)
    spec, target, policy, ck = load_trained(run_dir, num_envs, seed, env=env, env_options=options)
    reasons = []
    step = target.step

    def recording_step(actions):  # the end reason of each episode that finishes
        out = step(actions)
        info = out[-1]
        done = np.asarray(info["episode_done"])
        reasons.extend(int(r) for r in np.asarray(info["end_reason"])[done])
        return out

    target.step = recording_step
    row = {"run_dir": run_dir, "env": spec["env"], "env_options": spec["env_options"],
           "global_step": ck["global_step"], "episodes": episodes, "seed": seed}
    for mode, det in (("stochastic", False), ("deterministic", True)):
        reasons.clear()  # evaluate seeds the env, the sampling and the policy's draws itself
        r = evaluate(policy, target, episodes=episodes, deterministic=det, seed=seed)
        # evaluate keeps each env's first episodes / num_envs; the reasons cover every finished
        # episode, so they are shares, not the exact counts behind `success`
        counts = np.bincount(np.asarray(reasons, int), minlength=5)[1:]
        row[mode] = {"success": r.success, "length": r.steps_taken, "n": r.episodes,
                     "end_share": {REASONS[k + 1]: float(c / max(1, counts.sum()))
                                   for k, c in enumerate(counts)}}
    target.close()
    return row


def _write_json(path: str, payload) -> None:
    from magicgnn.rl.checkpoint import write_atomic

    write_atomic(path, json.dumps(payload, indent=1).encode())


def _label(row: dict) -> str:
    if row["env"] == "grf_3v2":
        return "grf_3v2 (the game)"
    from magicgnn.envs.soccer import GRF_CALIBRATED

    opts = row["env_options"]
    return "soccer_3v2 (calibrated)" if opts and all(
        opts.get(k) == v or (isinstance(v, tuple) and list(v) == opts.get(k))
        for k, v in GRF_CALIBRATED.items()) else "soccer_3v2 (v0)"


def table(files) -> str:
    out = ["| trained on | run | evaluated on | episodes | success % sampled | greedy | length (sampled) "
           "| goal / out / possession / cap % (sampled) |", "|---|---|---|---|---|---|---|---|"]
    for path in files:
        for row in json.load(open(path))["rows"]:
            s, d = row["stochastic"], row["deterministic"]
            se = 100 * np.sqrt(s["success"] * (1 - s["success"]) / s["n"])
            ends = " / ".join(f"{100 * s['end_share'][k]:.0f}" for k in REASONS.values())
            out.append(f"| {row.get('trained_on', '?')} | {os.path.basename(row['run_dir'].rstrip('/'))} "
                       f"| {_label(row)} | {s['n']} | {100 * s['success']:.1f} ± {se:.1f} "
                       f"| {100 * d['success']:.1f} | {s['length']:.1f} | {ends} |")
    return "\n".join(out)


def plot(sim: str, grf: str, evals, out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magicgnn.rl.logger import read_metrics
    from magicgnn.runs.plotting import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    end = {}  # trainer minutes at the end of each run: where its evaluations are drawn
    for env, run, colour in (("soccer_3v2", sim, "tab:blue"), ("grf_3v2", grf, "tab:red")):
        m = read_metrics(run)
        t, y = np.asarray(m["wall_time"], float) / 60, np.asarray(m["charts/success"], float)
        ok = ~np.isnan(y)
        k = max(1, ok.sum() // 40)  # smooth over ~1/40 of the run
        ys = np.convolve(y[ok], np.ones(k) / k, mode="valid")
        ax.plot(t[ok][k - 1:], 100 * ys, color=colour, label=f"trained on {env}, its training success")
        end[env] = t[-1]
    markers = {"grf_3v2 (the game)": ("*", "black"), "soccer_3v2 (calibrated)": ("o", "tab:blue"),
               "soccer_3v2 (v0)": ("s", "tab:cyan")}
    for path in evals:
        for row in json.load(open(path))["rows"]:
            where = _label(row)
            marker, colour = markers[where]
            anchor = row.get("trained_on") == "grf_3v2"  # drawn at the end of its own run
            x, colour = (end["grf_3v2"], "tab:red") if anchor else (end["soccer_3v2"], colour)
            ax.scatter([x], [100 * row["stochastic"]["success"]], marker=marker, color=colour,
                       s=90, zorder=3, label=f"{row.get('trained_on')} policy on {where} (eval)")
    ax.set_xlabel("trainer minutes (one process, one thread, 2-core machine)")
    ax.set_ylabel("success % (goal)")
    ax.set_title("MAGIC on 3-vs-1 with keeper: simulator, game, transfer")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    return save_figure(fig, out, dpi=110, bbox_inches="tight")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval")
    e.add_argument("run_dir")
    e.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS))
    e.add_argument("--episodes", type=int, default=200)
    e.add_argument("--num-envs", type=int, default=8)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--out", required=True)
    p = sub.add_parser("plot")
    p.add_argument("--sim", required=True)
    p.add_argument("--grf", required=True)
    p.add_argument("--evals", nargs="*", default=[])
    p.add_argument("--out", required=True)
    t = sub.add_parser("table")
    t.add_argument("files", nargs="+")
    a = ap.parse_args(argv)
    if a.cmd == "eval":
        import torch

        from magicgnn.runs import RunSpec

        torch.set_num_threads(1)
        trained_on = RunSpec.load(a.run_dir).env
        rows = []
        for name in a.envs:
            row = evaluate_on(a.run_dir, name, a.episodes, a.num_envs, a.seed)
            row["trained_on"] = trained_on
            rows.append(row)
            print(f"{name}: sampled {row['stochastic']['success']:.3f}, greedy "
                  f"{row['deterministic']['success']:.3f}", flush=True)
            _write_json(a.out, {"rows": rows})  # each env as soon as it is measured
        print(table([a.out]))
    elif a.cmd == "plot":
        print(f"wrote {plot(a.sim, a.grf, a.evals, a.out)}")
    else:
        print(table(a.files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
