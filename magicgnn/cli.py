"""The command line: ``magicgnn train``, ``eval``, ``export``, ``plot``, ``presets`` and ``fields``.

This is the one place that wires environments, policies and the trainer together by name::

    magicgnn train predator_prey_5 --policy magic --preset pp5 --total-steps 2e6 --run-dir runs/pp5
    magicgnn train --run-dir runs/pp5 --resume
    torchrun --nproc_per_node=2 -m magicgnn train --preset pp5 --run-dir runs/pp5_ddp
    magicgnn eval runs/pp5 --episodes 200
    magicgnn export runs/pp5 models/pp5_magic          # weights + run.json, for eval only
    magicgnn plot runs/pp5_magic_seed0 runs/pp5_magic_seed1 --metric charts/success

``--set FIELD=VALUE`` sets any ``TrainConfig`` field, ``--env-opt`` / ``--policy-opt KEY=VALUE``
the environment's / policy's options (values parsed as JSON, else kept as strings).
``--import FILE_OR_MODULE`` imports user code first (e.g. a module that registers a policy); it is
stored in ``run.json``. Why ``--trust-imports``: importing a module runs its code, and run folders
travel (downloaded, shared), so ``eval`` and ``--resume`` import what a ``run.json`` lists only
with ``--trust-imports``, or what the user names again with ``--import``.

Errors a user can make (an unknown name, a missing run folder, a bad ``run.json``, a damaged
checkpoint, conflicting options) print one line to stderr and exit with status 2; ``--debug``
(anywhere on the line) shows the traceback instead.

Nothing heavy is imported at module level, so ``magicgnn --help`` starts without torch.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import json
import math
import os
import sys
from typing import Any, Optional, Sequence

from ._optional import MissingExtra, available, message, require


class CLIError(Exception):
    """A user mistake: printed as one line, exit status 2."""


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _pairs(items: Optional[Sequence[str]], what: str) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise CLIError(f"{what}: expected KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip().replace("-", "_")] = _value(v)
    return out


def _coerce_train(values: dict) -> dict:
    """JSON gives 2e6 as a float: make integral floats ints where the field is an int."""
    from .rl.config import TrainConfig

    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    out = {}
    for k, v in values.items():
        d = defaults.get(k)
        if isinstance(v, float) and (isinstance(d, int) and not isinstance(d, bool)) and v.is_integer():
            v = int(v)
        out[k] = v
    return out


def _is_file_spec(spec: str) -> bool:
    return spec.endswith(".py") or os.path.sep in spec


def _norm(spec: str) -> str:
    return os.path.abspath(spec) if _is_file_spec(spec) else spec


def cwd_importable() -> None:
    """Put the working directory on ``sys.path`` (after the installed packages), as ``python -m``
    would, so that ``--import NAME`` and ``pettingzoo:NAME`` find a module in the current folder.
    Called only for modules the user named on the command line, or a run folder trusted with
    ``--trust-imports``."""
    here = os.getcwd()
    if not any(os.path.abspath(p or os.curdir) == here for p in sys.path):
        sys.path.append(here)


def _installed(module: str) -> bool:
    """Whether ``module``'s top-level package is installed code (site-packages or the standard
    library), found without importing it; a loose file (in a run folder, the working directory)
    is not. A module that cannot be found counts as installed: its import fails by itself."""
    import sysconfig

    try:
        spec = importlib.util.find_spec(module.split(".")[0])
    except (ImportError, ValueError):
        return True
    if spec is None:
        return True
    origin = spec.origin if spec.origin not in (None, "namespace") else next(
        iter(spec.submodule_search_locations or []), None)
    if origin in (None, "built-in", "frozen"):
        return True
    path = os.path.realpath(origin)
    roots = {os.path.realpath(p) for k, p in sysconfig.get_paths().items()
             if k in ("purelib", "platlib", "stdlib", "platstdlib")}
    return any(path.startswith(r + os.sep) for r in roots)


def import_user_code(specs: Sequence[str]) -> None:
    """Import each ``path/to/file.py`` or ``package.module`` (registers user policies and
    environments); a module name is also looked up in the working directory."""
    if any(not _is_file_spec(s) for s in specs or []):
        cwd_importable()
    for spec in specs or []:
        if _is_file_spec(spec):
            path = os.path.abspath(spec)
            if not os.path.isfile(path):
                raise CLIError(f"--import: no file {spec!r}")
            name = "magicgnn_user_" + os.path.splitext(os.path.basename(path))[0]
            if name in sys.modules:
                continue
            mod_spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(mod_spec)
            sys.modules[name] = module
            mod_spec.loader.exec_module(module)
        else:
            try:
                importlib.import_module(spec)
            except ModuleNotFoundError as err:
                if err.name != spec.split(".")[0] and err.name != spec:
                    raise  # the module exists and fails inside: its traceback matters
                raise CLIError(f"--import: no module {spec!r}") from err


def run_imports(spec: dict, run_dir: str, explicit: Sequence[str], trust: bool) -> list:
    """The modules to import for a stored run: its ``run.json`` ``imports`` only if ``trust``
    (``--trust-imports``) or named again in ``explicit`` (``--import``), then ``explicit``."""
    stored = [_norm(s) for s in spec.get("imports", [])]
    explicit = [_norm(s) for s in explicit or []]
    untrusted = [s for s in stored if s not in explicit]
    if untrusted and not trust:
        raise CLIError(f"{os.path.join(run_dir, 'run.json')} asks to import {untrusted}, and "
                       f"importing runs that code: pass --trust-imports if you trust this run "
                       f"folder, or --import the module(s) yourself")
    # a module named by the env field (pettingzoo:MODULE) runs code too: the same rule, unless
    # it is installed code (a loose MODULE.py beside run.json or in this folder is not)
    env = str(spec.get("env", ""))
    prefix, colon, module = env.partition(":")
    if colon and prefix == "pettingzoo" and module:
        if not (trust or module in explicit or _installed(module)):
            raise CLIError(f"{os.path.join(run_dir, 'run.json')} names the environment {env!r}, "
                           f"whose module {module!r} is not installed code, and importing it runs "
                           f"that code: pass --trust-imports if you trust this run folder, or "
                           f"--import {module} yourself")
        if trust or module in explicit:
            cwd_importable()
    out = []
    for s in (stored if trust else []) + explicit:
        if s not in out:
            out.append(s)
    return out


def _rounding_note(cfg) -> None:
    done = cfg.num_updates * cfg.steps_per_update
    if done != cfg.total_steps:
        print(f"note: total steps {cfg.total_steps:,} rounded up to {done:,} "
              f"({cfg.num_updates} whole update{'' if cfg.num_updates == 1 else 's'} of {cfg.steps_per_update:,} env steps)", flush=True)


# ---------------------------------------------------------------------- train
# CLI flag -> TrainConfig field, for the options that must not change on --resume
_FIXED_FLAGS = (("--algo", "algo"), ("--seed", "seed"), ("--num-envs", "num_envs"),
                ("--rollout-steps", "rollout_steps"), ("--lr", "lr"))


def _resume_spec(args, stored):
    """The stored run (a ``RunSpec``) with the options that may change applied
    (``RunSpec.resumed``); any other option that differs from the run is refused, in one line
    naming each by its flag."""
    from .rl.config import RESUMABLE

    # every TrainConfig field the command line gives, and the flag that gave it
    given, flag_of = {}, {"env": "ENV", "policy": "--policy"}
    for k, v in _coerce_train(_pairs(args.set, "--set")).items():
        given[k], flag_of[k] = v, f"--set {k}="
    for flag, name in _FIXED_FLAGS:
        if getattr(args, name) is not None:
            given[name], flag_of[name] = getattr(args, name), flag
    options = {}
    for flag, name, text in (("--env-opt", "env_options", args.env_opt),
                             ("--policy-opt", "policy_options", args.policy_opt)):
        options[name] = _pairs(text, flag)
        flag_of.update({f"{name}.{k}": f"{flag} {k}=" for k in options[name]})
    # what may change is RunSpec's rule (resume_conflicts / resumed); here only the flags' names
    conflicts = [f"{flag_of[name]} {value!r} (the run has {have!r})" for name, value, have in
                 stored.resume_conflicts(train=given, env=args.env, policy=args.policy, **options)]
    if args.preset:
        conflicts.append(f"--preset {args.preset!r} (the run's settings are in its run.json)")
    keep = {"progress": not args.no_progress, **given}
    if conflicts:
        raise CLIError("--resume keeps the run's settings, but got " + "; ".join(conflicts)
                       + ". Only --total-steps, --time-limit, --checkpoint-every, --threads, "
                       "--no-progress and --set of " + ", ".join(RESUMABLE) + " apply; start a "
                       "new run (another --run-dir, or --force) to change the others")
    for name, value in (("total_steps", _steps(args.total_steps)), ("time_limit_s", args.time_limit),
                        ("checkpoint_every", args.checkpoint_every), ("torch_threads", args.threads)):
        if value is not None:
            keep[name] = value
    try:
        return stored.resumed(keep)
    except ValueError as err:
        raise CLIError(f"--resume: {err}") from None


def _steps(text: Optional[str]) -> Optional[int]:
    if text is None:
        return None
    try:
        return int(float(text))
    except ValueError:
        raise CLIError(f"--total-steps: expected a number of env steps (e.g. 2e6), got {text!r}")


def cmd_train(args) -> int:
    from .rl import distributed
    from .rl.run_dir import check_folder
    from .rl.run_spec import RunSpec
    from .rl.trainer import train_run

    ctx = distributed.init()
    try:
        if args.resume:
            if not args.run_dir:
                raise CLIError("--resume: expected --run-dir of the run to continue")
            if args.force:
                raise CLIError("--resume and --force: choose one (continue the run, or replace it)")
            if args.init_from:
                raise CLIError("--resume and --init-from: choose one (a resumed run continues from "
                               "its own checkpoint)")
            stored = RunSpec.load(args.run_dir)
            import_user_code(run_imports(stored.to_dict(), args.run_dir, args.imports,
                                         args.trust_imports))
            spec = _resume_spec(args, stored)
            if ctx.is_main:
                _rounding_note(spec.train)
            result = train_run(spec, run_dir=args.run_dir, resume=True, dist_ctx=ctx)
            return _report(result, args.run_dir, ctx)
        imports = list(args.imports or [])
        import_user_code(imports)
        if str(args.env or "").startswith("pettingzoo:"):  # a module the user named here
            cwd_importable()
        if not (args.env or args.preset):
            raise CLIError("train: expected an environment name or --preset")
        overrides = _coerce_train(_pairs(args.set, "--set"))
        for name, value in (("algo", args.algo), ("seed", args.seed), ("num_envs", args.num_envs),
                            ("rollout_steps", args.rollout_steps), ("lr", args.lr),
                            ("checkpoint_every", args.checkpoint_every),
                            ("torch_threads", args.threads), ("time_limit_s", args.time_limit)):
            if value is not None:
                overrides[name] = value
        if args.total_steps is not None:
            overrides["total_steps"] = _steps(args.total_steps)
        if args.no_progress:
            overrides["progress"] = False
        try:
            spec = RunSpec.build(preset=args.preset, env=args.env, policy=args.policy,
                                 env_options=_pairs(args.env_opt, "--env-opt"),
                                 policy_options=_pairs(args.policy_opt, "--policy-opt"),
                                 train=overrides, imports=[_norm(i) for i in imports],
                                 init_from=args.init_from)
        except ValueError as err:
            raise CLIError(f"train: {err}")
        env, policy, cfg = spec.env, spec.policy, spec.train
        # (a colon, as in pettingzoo:MODULE, is not a valid file name character everywhere)
        run_dir = args.run_dir or os.path.join(
            "runs", f"{args.preset or env}_{policy}_seed{cfg.seed}".replace(":", "_"))
        check_folder(run_dir)
        if ctx.is_main:
            print(f"magicgnn train: {env} / {policy} -> {run_dir} "
                  f"({cfg.num_updates} updates x {cfg.steps_per_update} env steps, "
                  f"{ctx.world_size} process(es))", flush=True)
            _rounding_note(cfg)
        result = train_run(spec, run_dir=run_dir, dist_ctx=ctx, force=args.force)
        return _report(result, run_dir, ctx)
    finally:
        ctx.close()


def _report(result: dict, run_dir: str, ctx) -> int:
    if ctx.is_main:
        state = {"signal": "interrupted; checkpoint saved (continue with --resume)",
                 "time_limit": "time limit reached; checkpoint saved"}.get(result.get("stopped_by"), "done")
        print(f"{state}: update {result.get('update')}, env steps {result.get('global_step')}, "
              f"success {result.get('charts/success', math.nan):.3f}, "
              f"steps taken {result.get('charts/steps_taken', math.nan):.2f}  [{run_dir}]", flush=True)
        tb = os.path.join(run_dir, "tb")  # named only if written (tensorboard may be off or absent)
        print(f"results in {run_dir}/: metrics.csv (curves: magicgnn plot {run_dir}), "
              f"checkpoint.pt (magicgnn eval {run_dir})"
              + (f", tb/ (tensorboard --logdir {tb})" if os.path.isdir(tb) else ""), flush=True)
    return 0


# ---------------------------------------------------------------------- eval
def load_trained(run_dir: str, num_envs: int, seed: int, checkpoint: Optional[str] = None,
                 imports: Sequence[str] = (), trust_imports: bool = False,
                 env: Optional[str] = None, env_options: Optional[dict] = None,
                 policy_options: Optional[dict] = None):
    """Rebuild a run's environment (``num_envs`` copies) and policy, load its weights: the
    ``checkpoint`` given, else the run folder's ``checkpoint.pt``, else a model folder's
    ``model.pt`` (``magicgnn export``).

    ``env`` evaluates the policy on another environment (transfer, e.g. a ``soccer_3v2``
    policy on ``grf_3v2``) built with ``env_options`` only; without it ``env_options`` are
    merged over the run's; ``policy_options`` are merged over the run's (options that keep the
    weights' shapes, such as MAGIC's ``attention_topk``). The policy is built for the run's own environment, so the two must
    agree on the observation size and the number of actions (``CLIError`` otherwise). The
    returned ``spec`` names the environment evaluated.

    The imports ``run.json`` lists are imported only with ``trust_imports`` (or when named in
    ``imports``); see the module docstring."""
    from .rl.model_folder import load_model_payload, weights_path
    from .rl.run_spec import RunSpec

    run = RunSpec.load(run_dir)
    import_user_code(run_imports(run.to_dict(), run_dir, imports, trust_imports))
    ck = load_model_payload(weights_path(run_dir, checkpoint))
    own = run.to_dict()  # what the weights must fit: the run's own policy and env
    if env:
        run = dataclasses.replace(run, env=env, env_options=dict(env_options or {}))
    elif env_options:
        run = dataclasses.replace(run, env_options={**run.env_options, **env_options})
    target = run.make_env(num_envs=num_envs, seed=seed)
    if policy_options:
        run = dataclasses.replace(run, policy_options={**run.policy_options, **policy_options})
    policy = run.make_policy(target)
    from .rl.checkpoint import CheckpointError, load_weights

    try:
        load_weights(policy, ck["model"], weights_path(run_dir, checkpoint), ck, own)
    except CheckpointError as e:  # sized for other observations or actions than the run's
        target.close()
        if not (env or env_options) or "other sizes" not in str(e):
            raise
        raise CLIError(f"eval: {run.env} {dict(run.env_options)}: its observation size "
                       f"{target.obs_dim} or {target.num_actions} actions differ from the run's "
                       f"(the weights do not fit); the policy cannot act in it") from None
    return run.to_dict(), target, policy, ck


def cmd_eval(args) -> int:
    import torch

    from . import envs
    from .rl.evaluate import (communication_efficiency, evaluate, plot_graph_heatmaps,
                              record_episode, save_gif)
    from .rl.progress import EpisodeProgress
    from .rl.run_dir import check_writable

    if args.episodes < 1 or args.num_envs < 1 or args.threads < 1:
        raise CLIError(f"eval: --episodes, --num-envs and --threads must be >= 1, got "
                       f"{args.episodes}, {args.num_envs} and {args.threads}")
    # deliberately few: beside trainings, torch's default (every core) oversubscribes the cores
    # and its spinning threads made a 30-second evaluation take 15 minutes
    torch.set_num_threads(args.threads)
    out_dir = args.out or args.run_dir
    if not os.path.isdir(args.run_dir):
        raise CLIError(f"eval: no run folder {args.run_dir!r}")
    env_options = _pairs(args.env_opt, "--env-opt")
    policy_options = _pairs(args.policy_opt, "--policy-opt")
    from .rl.model_folder import WEIGHTS

    if (not args.out and os.path.isfile(os.path.join(args.run_dir, WEIGHTS))
            and not os.path.isfile(os.path.join(args.run_dir, "checkpoint.pt"))):
        # a model folder is a release: its eval.json holds the figures recorded with it
        raise CLIError(f"eval: {args.run_dir!r} is a model folder ({WEIGHTS}): its eval.json "
                       f"holds the recorded figures and is not replaced; give --out FOLDER "
                       f"for this evaluation's results")
    if (args.env or env_options) and not args.out:  # keep the run's own eval.json
        raise CLIError("eval: --env / --env-opt evaluate elsewhere than the run's environment; "
                       "give --out for the results")
    if policy_options and not args.out:
        raise CLIError("eval: --policy-opt evaluates another policy than the run's; give --out "
                       "for the results")
    check_writable(out_dir, "--out" if args.out else "run folder")  # before minutes of evaluation
    torch.manual_seed(args.seed)
    spec, env, policy, ck = load_trained(args.run_dir, args.num_envs, args.seed, args.checkpoint,
                                         args.imports, args.trust_imports, env=args.env,
                                         env_options=env_options, policy_options=policy_options)
    report = {"run_dir": args.run_dir, "env": spec["env"], "policy": spec["policy"],
              "update": ck["update"], "global_step": ck["global_step"]}
    if policy_options:
        report["policy_options"] = policy_options
    if args.env or env_options:  # a transfer evaluation says what it ran on
        report["env_options"] = spec["env_options"]
    # a bar per evaluation (minutes on a big run); off with --no-progress or when not a terminal
    progress = EpisodeProgress(env, args.episodes, enabled=False if args.no_progress else None)
    rows = []
    try:
        for mode, det in (("stochastic", False), ("deterministic", True)):
            progress.phase(mode)
            r = evaluate(policy, progress, args.episodes, deterministic=det, seed=args.seed)
            report[mode] = r.to_dict()
            rows.append((mode, r))
        communicates = bool(report["stochastic"]["density"])
        if communicates:
            for mode, det in (("stochastic", False), ("deterministic", True)):
                progress.phase(f"{mode}: with, then without messages", runs=2)
                report[f"efficiency_{mode}"] = communication_efficiency(
                    policy, progress, args.episodes, deterministic=det, seed=args.seed)
    finally:
        progress.finish()
    print(f"{spec['env']} / {spec['policy']}  (update {ck['update']}, {ck['global_step']} env steps)")
    print(f"{'mode':<15}{'episodes':>9}{'success':>9}{'steps':>9}{'return':>10}  density per round")
    for mode, r in rows:
        dens = " ".join(f"{d:.3f}" for d in r.density) or "-"
        print(f"{mode:<15}{r.episodes:>9}{r.success:>9.3f}{r.steps_taken:>9.2f}{r.episodic_return:>10.3f}  {dens}")
        if r.event and r.density_before:  # Fig. 4: before / from the first task event
            fmt = lambda xs: " ".join(f"{d:.3f}" for d in xs)
            print(f"{'':<15}density per round before the {r.event} {fmt(r.density_before)}, "
                  f"from it {fmt(r.density_after)} ({r.event_episodes} episodes with one)")
        if r.density_candidates:  # a policy on a candidate graph: the share of its edges kept
            print(f"{'':<15}density per round over the candidate edges "
                  + " ".join(f"{d:.3f}" for d in r.density_candidates))
        if r.events:  # per-episode counters the env reports (e.g. cars through a junction)
            print(f"{'':<15}per episode: " + ", ".join(f"{k} {v:.2f}" for k, v in r.events.items()))
    for mode in ("stochastic", "deterministic"):
        e = report.get(f"efficiency_{mode}")
        if e:
            print(f"comm-blocked ({mode}): steps {e['blocked_steps']:.2f} vs {e['steps']:.2f}, "
                  f"improvement {e['improvement']:.3f}, density {e['density']:.3f}, "
                  f"efficiency {e['efficiency']:.3f}; success {e['blocked_success']:.3f} -> "
                  f"{e['success']:.3f}, per density {e['success_efficiency']:.3f}")
    from .rl.checkpoint import write_atomic

    # the figures first, before any media: an optional package missing or a failing renderer
    # cannot lose minutes of evaluation
    path = os.path.join(out_dir, "eval.json")
    write_atomic(path, json.dumps(report, indent=2, default=float).encode())
    media = {"heatmap": "matplotlib", "gif": "imageio"}
    missing = [pkg for pkg in media.values() if not available(pkg)]
    if not args.no_media and missing:
        print(f"magicgnn eval: {message('the graph heatmap and episode GIF', missing[0], 'viz')}; "
              f"skipped (--no-media leaves them out)", file=sys.stderr, flush=True)
    elif not args.no_media:
        single = envs.make(spec["env"], num_envs=1, seed=args.seed, **spec["env_options"])
        try:
            ep = record_episode(policy, single, seed=args.seed, deterministic=True, frames=True)
        except NotImplementedError:
            ep = record_episode(policy, single, seed=args.seed, deterministic=True, frames=False)
        what = (f"{spec['env']} / {spec['policy']}, update {ck['update']}: one deterministic "
                f"episode (greedy actions, graphs by argmax), seed {args.seed}")
        if communicates:
            report["heatmap"] = plot_graph_heatmaps(ep["graphs"], os.path.join(out_dir, "graphs.png"),
                                                    title=what)
        if ep["frames"]:
            report["gif"] = save_gif(ep["frames"], os.path.join(out_dir, "episode.gif"),
                                     legend=single.render_legend() if hasattr(single, "render_legend") else (),
                                     title=f"{spec['env']} / {spec['policy']}")
        single.close()
        for key in media:
            if key in report:
                print(f"wrote {report[key]}")
        write_atomic(path, json.dumps(report, indent=2, default=float).encode())  # + media paths
    print(f"wrote {path}")
    return 0


# ---------------------------------------------------------------------- plot
def cmd_export(args) -> int:
    from .rl.model_folder import export_model, state_dict_bytes
    from .rl.checkpoint import load_checkpoint

    if not os.path.isdir(args.run_dir):
        raise CLIError(f"export: no run folder {args.run_dir!r}")
    path = export_model(args.run_dir, args.out_dir, force=args.force)
    size = state_dict_bytes(load_checkpoint(path)["model"])
    print(f"wrote {path} ({size / 1e6:.2f} MB of float32 weights) and run.json; evaluate with "
          f"magicgnn eval {args.out_dir}")
    return 0


def cmd_plot(args) -> int:
    from .rl.plotting import plot_learning_curves
    from .rl.run_dir import check_writable

    require("matplotlib", "viz", "magicgnn plot")
    for d in args.run_dirs:
        if not os.path.isfile(os.path.join(d, "metrics.csv")):
            raise CLIError(f"plot: no metrics.csv in {d!r} (not a run folder, or no update yet)")
    out = args.out or os.path.join(args.run_dirs[0], "learning_curves.png")
    check_writable(os.path.dirname(os.path.abspath(out)), "--out")
    labels = args.labels.split(",") if args.labels else None
    path = plot_learning_curves(args.run_dirs, out, metric=args.metric, x=args.x,
                                labels=labels, smooth=args.smooth, title=args.title)
    print(f"wrote {path}")
    return 0


def cmd_presets(args) -> int:
    from .rl import presets

    print(f"{'preset':<17}{'environment':<25}{'policy':<8}{'algo':<6}{'env steps':>12}        description")
    for name in presets.available():
        p = presets.get(name)
        cfg = p.config()
        print(f"{name:<17}{p.env:<25}{p.policy:<8}{cfg.algo:<6}{cfg.total_steps:>12,} steps  {p.description}")
    print("use one with: magicgnn train --preset NAME [--total-steps N] [--run-dir DIR]")
    return 0


def cmd_fields(args) -> int:
    """Every TrainConfig field (what ``--set FIELD=VALUE`` takes), its value for ``--algo`` or
    ``--preset``, and its docstring."""
    import textwrap

    from .rl import presets
    from .rl.config import TrainConfig, field_docs

    if args.preset:
        try:
            cfg = presets.get(args.preset).config(**({"algo": args.algo} if args.algo else {}))
        except ValueError as err:
            raise CLIError(str(err)) from None
    else:
        cfg = TrainConfig.for_algo(args.algo or "paper")
    values = cfg.to_dict()
    for name, doc in field_docs().items():
        print(f"{name} = {values[name]!r}")
        print(textwrap.fill(doc, width=96, initial_indent="    ", subsequent_indent="    "))
    return 0


# ---------------------------------------------------------------------- parser
def _import_options(parser, when: str = "") -> None:
    """``--import`` and ``--trust-imports`` (train and eval)."""
    parser.add_argument("--import", dest="imports", nargs="*", action="extend", metavar="FILE_OR_MODULE",
                        help="user code to import first (e.g. the module registering a policy)")
    parser.add_argument("--trust-imports", action="store_true",
                        help=f"{when}import the user code the run folder's run.json lists (it runs)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="magicgnn", description="Train and evaluate communication policies.")
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of an error (may also come after the command)")
    sub = ap.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a policy on an environment")
    t.add_argument("env", nargs="?", help="environment name (magicgnn.envs.PRESETS), pettingzoo:MODULE "
                                          "or vmas:SCENARIO; optional with --preset")
    t.add_argument("--policy", help="policy name (magicgnn.policies.available()); default: the preset's or magic")
    t.add_argument("--preset", help="named run settings (magicgnn presets)")
    t.add_argument("--total-steps", help="env steps of the run (e.g. 2e6), rounded up to whole updates")
    t.add_argument("--run-dir", help="logs and checkpoints (default: runs/<preset|env>_<policy>_seed<S>)")
    t.add_argument("--seed", type=int)
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --run-dir (its settings; only --total-steps, "
                        "--time-limit, --checkpoint-every, --threads may change)")
    t.add_argument("--force", action="store_true",
                   help="replace a run already in --run-dir (otherwise refused)")
    t.add_argument("--algo", choices=["paper", "a2c", "ppo", "mappo"])  # config.ALGOS
    t.add_argument("--num-envs", type=int, help="environments over all processes")
    t.add_argument("--rollout-steps", type=int, help="steps per environment and update")
    t.add_argument("--lr", type=float, help="learning rate")
    t.add_argument("--checkpoint-every", type=int, help="updates between checkpoints")
    t.add_argument("--threads", type=int, help="torch threads per process (default 1)")
    t.add_argument("--time-limit", type=float, help="stop with a checkpoint after this many seconds of training")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    # action="extend": a repeated flag adds to the earlier ones (the last value of a key wins)
    t.add_argument("--set", nargs="*", action="extend", metavar="FIELD=VALUE",
                   help="any TrainConfig field (list them: magicgnn fields [--algo A] [--preset P])")
    t.add_argument("--env-opt", nargs="*", action="extend", metavar="KEY=VALUE", help="environment overrides")
    t.add_argument("--policy-opt", nargs="*", action="extend", metavar="KEY=VALUE", help="policy options")
    t.add_argument("--init-from", metavar="RUN_OR_MODEL_DIR",
                   help="start from the policy weights of this run or model folder (same policy "
                        "and options; e.g. a curriculum from a smaller grid)")
    _import_options(t, "--resume: ")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="evaluate a trained run",
                       description="Evaluate a run (stochastic and deterministic, with messages "
                                   "blocked, communication efficiency) and write eval.json, "
                                   "graphs.png and episode.gif into the run folder or --out.")
    e.add_argument("run_dir", help="the run folder (run.json and checkpoint.pt) or a model folder "
                                   "(run.json and model.pt, from magicgnn export)")
    e.add_argument("--episodes", type=int, default=100,
                   help="episodes per mode, rounded up to a multiple of --num-envs (default 100)")
    e.add_argument("--num-envs", type=int, default=20, help="environments stepped together (default 20)")
    e.add_argument("--seed", type=int, default=12345, help="seed of the envs and the sampling (default 12345)")
    e.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    e.add_argument("--checkpoint", help="checkpoint file (default: RUN_DIR/checkpoint.pt)")
    e.add_argument("--out", help="output folder (default: RUN_DIR)")
    e.add_argument("--env", help="evaluate on this environment instead of the run's (same observation "
                                 "size and actions; e.g. grf_3v2 for a soccer_3v2 run); needs --out")
    e.add_argument("--env-opt", nargs="*", action="extend", metavar="KEY=VALUE",
                   help="environment options: merged over the run's, or with --env the only ones; needs --out")
    e.add_argument("--policy-opt", nargs="*", action="extend", metavar="KEY=VALUE",
                   help="policy options merged over the run's, keeping its weights (e.g. MAGIC's "
                        "attention_topk=2); needs --out")
    e.add_argument("--no-media", action="store_true", help="skip the heatmap PNG and the GIF")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    _import_options(e)
    e.set_defaults(func=cmd_eval)

    x = sub.add_parser("export", help="write a run's weights as a model folder (to ship, or commit)",
                       description="Write OUT_DIR/model.pt (the policy's float32 weights, checksummed) "
                                   "and OUT_DIR/run.json, plus the run's eval.json if it has one: "
                                   "what magicgnn eval needs, a fraction of checkpoint.pt's size.")
    x.add_argument("run_dir", help="the run folder (holds run.json and checkpoint.pt)")
    x.add_argument("out_dir", help="the model folder to write (e.g. models/tj_easy_magic)")
    x.add_argument("--force", action="store_true", help="replace a model already in OUT_DIR")
    x.set_defaults(func=cmd_export)

    p = sub.add_parser("plot", help="learning curves of several runs (mean and standard error)")
    p.add_argument("run_dirs", nargs="+", help="run folders; *_seed<k> folders are one curve")
    p.add_argument("--metric", default="charts/steps_taken", help="a metrics.csv column (default charts/steps_taken)")
    p.add_argument("--x", default="global_step", choices=["global_step", "wall_time", "update"],
                   help="x axis (default global_step)")
    p.add_argument("--out", help="PNG path (default: learning_curves.png in the first run folder)")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window in rows")
    p.add_argument("--labels", help="comma-separated label per run (default: folder name without seed)")
    p.add_argument("--title", help="figure title (default: the metric and the runs)")
    p.set_defaults(func=cmd_plot)

    s = sub.add_parser("presets", help="list the named run presets")
    s.set_defaults(func=cmd_presets)

    f = sub.add_parser("fields", help="the training settings (--set FIELD=VALUE): values and meaning")
    f.add_argument("--algo", choices=["paper", "a2c", "ppo", "mappo"], help="values of this algorithm")
    f.add_argument("--preset", help="values of this preset (with --algo: switched to it)")
    f.set_defaults(func=cmd_fields)
    return ap


def _user_error(err: BaseException) -> Optional[str]:
    """The one-line message of a user mistake, or None for a bug (keep its traceback)."""
    if isinstance(err, (CLIError, MissingExtra)):  # MissingExtra: names the install step
        return str(err)
    if isinstance(err, SystemExit) and isinstance(err.code, str):
        return err.code
    if isinstance(err, OSError) and err.strerror:  # (errno, message[, file]): no "[Errno N]"
        return f"{err.strerror}: {err.filename!r}" if err.filename else err.strerror
    if isinstance(err, (ValueError, OSError)):  # CheckpointError is a ValueError
        return str(err) or type(err).__name__
    return None


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("MAGICGNN_DEBUG") == "1"
    argv = [a for a in argv if a != "--debug"]
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:  # a second Ctrl-C (the first one saves a checkpoint and stops)
        if debug:
            raise
        print(f"magicgnn {args.command}: interrupted again: stopped at once, without saving; "
              f"a run folder keeps its last checkpoint", file=sys.stderr, flush=True)
        return 130
    except (Exception, SystemExit) as err:
        message = _user_error(err)
        if message is None or debug:
            raise
        first = " ".join(message.split())
        print(f"magicgnn {args.command}: error: {first}  (--debug for the traceback)",
              file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
