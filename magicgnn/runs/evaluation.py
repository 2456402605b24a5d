"""The evaluation of a trained run, as ``magicgnn eval`` and ``experiments/reproduce.py`` run it.

:func:`evaluate_run` measures the policy in both modes (stochastic: the training-time behaviour;
deterministic: greedy actions, graphs by argmax), with messages blocked where it communicates
(the paper's communication efficiency, Table 4), prints the figures, writes ``eval.json`` and
then the media (``graphs.png``, ``episode.gif``), and returns the figures.

Why ``eval.json`` comes before any media: an optional package missing or a failing renderer
cannot lose minutes of evaluation. Why a model folder is refused without ``out``: it is a
release, and its ``eval.json`` holds the figures recorded with it.
"""
from __future__ import annotations

import json
import os
import sys
from typing import Optional, Sequence

import torch

from .._optional import available, message
from ..rl.checkpoint import CHECKPOINT, write_atomic
from ..rl.progress import EpisodeProgress
from .loading import load_trained
from .model_folder import WEIGHTS
from .run_dir import check_writable

MODES = (("stochastic", False), ("deterministic", True))
MEDIA = {"heatmap": "matplotlib", "gif": "imageio"}  # report key -> the package drawing it


def evaluate_run(run_dir: str, *, episodes: int = 100, num_envs: int = 20, seed: int = 12345,
                 threads: int = 1, checkpoint: Optional[str] = None, out: Optional[str] = None,
                 env: Optional[str] = None, env_options: Optional[dict] = None,
                 policy_options: Optional[dict] = None, media: bool = True,
                 progress: Optional[bool] = None, imports: Sequence[str] = (),
                 trust_imports: bool = False) -> dict:
    """Evaluate the run or model folder ``run_dir``; returns the report written to
    ``OUT/eval.json`` (``out``, default ``run_dir``).

    ``episodes`` per mode (rounded up to a multiple of ``num_envs``), ``seed`` of the envs and
    the sampling, ``threads`` torch threads. ``env`` / ``env_options`` / ``policy_options``
    evaluate elsewhere or another policy (:func:`~magicgnn.runs.loading.load_trained`) and need
    ``out``, so the run's own ``eval.json`` stays. ``media``: the graph heatmap and episode GIF;
    ``progress``: a bar per evaluation (``None``: when a terminal). Mistakes raise ``ValueError``
    before minutes of evaluation."""
    env_options, policy_options = dict(env_options or {}), dict(policy_options or {})
    _check(run_dir, episodes, num_envs, threads, out, env, env_options, policy_options)
    # deliberately few: beside trainings, torch's default (every core) oversubscribes the cores
    # and its spinning threads made a 30-second evaluation take 15 minutes
    torch.set_num_threads(threads)
    out_dir = out or run_dir
    check_writable(out_dir, "--out" if out else "run folder")
    torch.manual_seed(seed)
    spec, target, policy, ck = load_trained(run_dir, num_envs, seed, checkpoint, imports,
                                            trust_imports, env=env, env_options=env_options,
                                            policy_options=policy_options)
    report = {"run_dir": run_dir, "env": spec["env"], "policy": spec["policy"],
              "update": ck["update"], "global_step": ck["global_step"]}
    if policy_options:
        report["policy_options"] = policy_options
    if env or env_options:  # a transfer evaluation says what it ran on
        report["env_options"] = spec["env_options"]
    rows = _measure(policy, target, report, episodes, seed, progress)
    print_figures(report, rows)
    path = os.path.join(out_dir, "eval.json")
    write_atomic(path, json.dumps(report, indent=2, default=float).encode())
    if media and _media_available():
        _write_media(report, spec, policy, out_dir, seed)
        write_atomic(path, json.dumps(report, indent=2, default=float).encode())  # + media paths
    print(f"wrote {path}")
    return report


def _check(run_dir, episodes, num_envs, threads, out, env, env_options, policy_options) -> None:
    if episodes < 1 or num_envs < 1 or threads < 1:
        raise ValueError(f"eval: --episodes, --num-envs and --threads must be >= 1, got "
                         f"{episodes}, {num_envs} and {threads}")
    if not os.path.isdir(run_dir):
        raise ValueError(f"eval: no run folder {run_dir!r}")
    if (not out and os.path.isfile(os.path.join(run_dir, WEIGHTS))
            and not os.path.isfile(os.path.join(run_dir, CHECKPOINT))):
        raise ValueError(f"eval: {run_dir!r} is a model folder ({WEIGHTS}): its eval.json "
                         f"holds the recorded figures and is not replaced; give --out FOLDER "
                         f"for this evaluation's results")
    if (env or env_options) and not out:  # keep the run's own eval.json
        raise ValueError("eval: --env / --env-opt evaluate elsewhere than the run's environment; "
                         "give --out for the results")
    if policy_options and not out:
        raise ValueError("eval: --policy-opt evaluates another policy than the run's; give --out "
                         "for the results")


def _measure(policy, env, report: dict, episodes: int, seed: int, progress: Optional[bool]) -> list:
    """Both modes into ``report`` (and, for a policy that communicates, the efficiency of each);
    returns ``[(mode, EvalResult)]``."""
    from ..rl.evaluate import communication_efficiency, evaluate  # (read when called: patchable)

    # a bar per evaluation (minutes on a big run); off when asked or when not a terminal
    bar = EpisodeProgress(env, episodes, enabled=progress)
    rows = []
    try:
        for mode, det in MODES:
            bar.phase(mode)
            r = evaluate(policy, bar, episodes, deterministic=det, seed=seed)
            report[mode] = r.to_dict()
            rows.append((mode, r))
        if report["stochastic"]["density"]:
            for (mode, det), (_, full) in zip(MODES, rows):
                bar.phase(f"{mode}: without messages")
                report[f"efficiency_{mode}"] = communication_efficiency(
                    policy, bar, episodes, deterministic=det, seed=seed, full=full)
    finally:
        bar.finish()
    return rows


def print_figures(report: dict, rows: list) -> None:
    """The table ``magicgnn eval`` prints: a line per mode, then the efficiency of each."""
    print(f"{report['env']} / {report['policy']}  (update {report['update']}, "
          f"{report['global_step']} env steps)")
    print(f"{'mode':<15}{'episodes':>9}{'success':>9}{'steps':>9}{'return':>10}  density per round")
    fmt = lambda xs: " ".join(f"{d:.3f}" for d in xs)
    for mode, r in rows:
        print(f"{mode:<15}{r.episodes:>9}{r.success:>9.3f}{r.steps_taken:>9.2f}"
              f"{r.episodic_return:>10.3f}  {fmt(r.density) or '-'}")
        if r.event and r.density_before:  # Fig. 4: before / from the first task event
            print(f"{'':<15}density per round before the {r.event} {fmt(r.density_before)}, "
                  f"from it {fmt(r.density_after)} ({r.event_episodes} episodes with one)")
        if r.density_candidates:  # a policy on a candidate graph: the share of its edges kept
            print(f"{'':<15}density per round over the candidate edges "
                  + fmt(r.density_candidates))
        if r.events:  # per-episode counters the env reports (e.g. cars through a junction)
            print(f"{'':<15}per episode: " + ", ".join(f"{k} {v:.2f}" for k, v in r.events.items()))
    for mode, _ in MODES:
        e = report.get(f"efficiency_{mode}")
        if e:
            print(f"comm-blocked ({mode}): steps {e['blocked_steps']:.2f} vs {e['steps']:.2f}, "
                  f"improvement {e['improvement']:.3f}, density {e['density']:.3f}, "
                  f"efficiency {e['efficiency']:.3f}; success {e['blocked_success']:.3f} -> "
                  f"{e['success']:.3f}, per density {e['success_efficiency']:.3f}")


def _media_available() -> bool:
    missing = [pkg for pkg in MEDIA.values() if not available(pkg)]
    if missing:
        print(f"magicgnn eval: {message('the graph heatmap and episode GIF', missing[0], 'viz')}; "
              f"skipped (--no-media leaves them out)", file=sys.stderr, flush=True)
    return not missing


def _write_media(report: dict, spec: dict, policy, out_dir: str, seed: int) -> None:
    """One deterministic episode: its graphs as heatmaps (a policy that communicates) and its
    frames as a GIF (an env that renders); their paths go into ``report``."""
    from .. import envs
    from ..rl.evaluate import record_episode
    from .plotting import plot_graph_heatmaps, save_gif

    single = envs.make(spec["env"], num_envs=1, seed=seed, **spec["env_options"])
    try:
        ep = record_episode(policy, single, seed=seed, deterministic=True, frames=True)
    except NotImplementedError:
        ep = record_episode(policy, single, seed=seed, deterministic=True, frames=False)
    what = (f"{spec['env']} / {spec['policy']}, update {report['update']}: one deterministic "
            f"episode (greedy actions, graphs by argmax), seed {seed}")
    if report["stochastic"]["density"]:
        report["heatmap"] = plot_graph_heatmaps(ep["graphs"], os.path.join(out_dir, "graphs.png"),
                                                title=what)
    if ep["frames"]:
        legend = single.render_legend() if hasattr(single, "render_legend") else ()
        report["gif"] = save_gif(ep["frames"], os.path.join(out_dir, "episode.gif"),
                                 legend=legend, title=f"{spec['env']} / {spec['policy']}")
    single.close()
    for key in MEDIA:
        if key in report:
            print(f"wrote {report[key]}")
