"""The command line: ``magicgnn train``, ``magicgnn eval``, ``magicgnn plot``, ``magicgnn presets``.

This is the one place that wires environments, policies and the trainer together by name::

    magicgnn train predator_prey_5 --policy magic --preset pp5 --total-steps 2e6 --run-dir runs/pp5
    magicgnn train --run-dir runs/pp5 --resume
    torchrun --nproc_per_node=2 -m magicgnn train --preset pp5 --run-dir runs/pp5_ddp
    magicgnn eval runs/pp5 --episodes 200
    magicgnn plot runs/pp5_magic_seed0 runs/pp5_magic_seed1 --metric charts/success

``--set FIELD=VALUE`` sets any ``TrainConfig`` field, ``--env-opt`` / ``--policy-opt KEY=VALUE``
the environment's / policy's options (values parsed as JSON, else kept as strings).
``--import FILE_OR_MODULE`` imports user code first (e.g. a module that registers a policy); it is
stored in the run folder so that ``--resume`` and ``eval`` import it again.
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


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _pairs(items: Optional[Sequence[str]], what: str) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SystemExit(f"{what}: expected KEY=VALUE, got {item!r}")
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


def import_user_code(specs: Sequence[str]) -> None:
    """Import each ``path/to/file.py`` or ``package.module`` (registers user policies)."""
    for spec in specs or []:
        if spec.endswith(".py") or os.path.sep in spec:
            path = os.path.abspath(spec)
            if not os.path.isfile(path):
                raise SystemExit(f"--import: no file {spec!r}")
            name = "magicgnn_user_" + os.path.splitext(os.path.basename(path))[0]
            if name in sys.modules:
                continue
            mod_spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(mod_spec)
            sys.modules[name] = module
            mod_spec.loader.exec_module(module)
        else:
            importlib.import_module(spec)


# ---------------------------------------------------------------------- train
def cmd_train(args) -> int:
    from .rl import distributed, presets
    from .rl.config import TrainConfig, from_dict
    from .rl.trainer import load_run_spec, train_run

    ctx = distributed.init()
    try:
        imports = list(args.imports or [])
        if args.resume:
            if not args.run_dir:
                raise SystemExit("--resume: expected --run-dir of the run to continue")
            stored = load_run_spec(args.run_dir)
            import_user_code(stored.get("imports", []) + imports)
            keep = dict(total_steps=stored["train"]["total_steps"], progress=not args.no_progress,
                        checkpoint_every=stored["train"]["checkpoint_every"])
            if args.total_steps is not None:
                keep["total_steps"] = int(float(args.total_steps))
            if args.time_limit is not None:
                keep["time_limit_s"] = args.time_limit
            cfg = from_dict({**stored["train"], **keep})  # unknown (stale) fields: a clear error
            result = train_run(stored["env"], stored["policy"], config=cfg, run_dir=args.run_dir,
                               resume=True, dist_ctx=ctx)
            return _report(result, args.run_dir, ctx)
        import_user_code(imports)
        preset = presets.get(args.preset) if args.preset else None
        env = args.env or (preset.env if preset else None)
        if env is None:
            raise SystemExit("train: expected an environment name or --preset")
        policy = args.policy or (preset.policy if preset else "magic")
        env_opts = {**(preset.env_options if preset and env == preset.env else {}),
                    **_pairs(args.env_opt, "--env-opt")}
        pol_opts = {**(preset.policy_options if preset and policy == preset.policy else {}),
                    **_pairs(args.policy_opt, "--policy-opt")}
        overrides = _coerce_train(_pairs(args.set, "--set"))
        for name, value in (("algo", args.algo), ("seed", args.seed), ("num_envs", args.num_envs),
                            ("rollout_steps", args.rollout_steps), ("lr", args.lr),
                            ("checkpoint_every", args.checkpoint_every),
                            ("torch_threads", args.threads), ("time_limit_s", args.time_limit)):
            if value is not None:
                overrides[name] = value
        if args.total_steps is not None:
            overrides["total_steps"] = int(float(args.total_steps))
        if args.no_progress:
            overrides["progress"] = False
        try:
            if preset:
                cfg = preset.config(**overrides)
            else:
                cfg = TrainConfig.for_algo(overrides.pop("algo", "paper"), **overrides)
        except ValueError as err:
            raise SystemExit(f"train: {err}")
        run_dir = args.run_dir or os.path.join(
            "runs", f"{args.preset or env}_{policy}_seed{cfg.seed}")
        if ctx.is_main:
            print(f"magicgnn train: {env} / {policy} -> {run_dir} "
                  f"({cfg.num_updates} updates x {cfg.steps_per_update} env steps, "
                  f"{ctx.world_size} process(es))", flush=True)
        imports = [os.path.abspath(i) if i.endswith(".py") else i for i in imports]
        result = train_run(env, policy, env_options=env_opts, policy_options=pol_opts, config=cfg,
                           run_dir=run_dir, dist_ctx=ctx, imports=imports)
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
    return 0


# ---------------------------------------------------------------------- eval
def load_trained(run_dir: str, num_envs: int, seed: int, checkpoint: Optional[str] = None):
    """Rebuild a run's environment (``num_envs`` copies) and policy, load its checkpoint."""
    from . import envs, policies
    from .rl.checkpoint import load_checkpoint
    from .rl.trainer import CHECKPOINT, load_run_spec

    spec = load_run_spec(run_dir)
    import_user_code(spec.get("imports", []))
    env = envs.make(spec["env"], num_envs=num_envs, seed=seed, **spec["env_options"])
    policy = policies.make(spec["policy"], env.obs_dim, env.num_actions, **spec["policy_options"])
    ck = load_checkpoint(checkpoint or os.path.join(run_dir, CHECKPOINT))
    policy.load_state_dict(ck["model"])
    return spec, env, policy, ck


def cmd_eval(args) -> int:
    import torch

    from . import envs
    from .rl.evaluate import (communication_efficiency, evaluate, plot_graph_heatmaps,
                              record_episode, save_gif)

    torch.manual_seed(args.seed)
    spec, env, policy, ck = load_trained(args.run_dir, args.num_envs, args.seed, args.checkpoint)
    out_dir = args.out or args.run_dir
    os.makedirs(out_dir, exist_ok=True)
    report = {"run_dir": args.run_dir, "env": spec["env"], "policy": spec["policy"],
              "update": ck["update"], "global_step": ck["global_step"]}
    rows = []
    for mode, det in (("stochastic", False), ("deterministic", True)):
        r = evaluate(policy, env, args.episodes, deterministic=det, seed=args.seed)
        report[mode] = r.to_dict()
        rows.append((mode, r))
    communicates = bool(report["stochastic"]["density"])
    if communicates:
        for mode, det in (("stochastic", False), ("deterministic", True)):
            report[f"efficiency_{mode}"] = communication_efficiency(policy, env, args.episodes,
                                                                    deterministic=det, seed=args.seed)
    print(f"{spec['env']} / {spec['policy']}  (update {ck['update']}, {ck['global_step']} env steps)")
    print(f"{'mode':<15}{'episodes':>9}{'success':>9}{'steps':>9}{'return':>10}  density per round")
    for mode, r in rows:
        dens = " ".join(f"{d:.3f}" for d in r.density) or "-"
        print(f"{mode:<15}{r.episodes:>9}{r.success:>9.3f}{r.steps_taken:>9.2f}{r.episodic_return:>10.3f}  {dens}")
    for mode in ("stochastic", "deterministic"):
        e = report.get(f"efficiency_{mode}")
        if e:
            print(f"comm-blocked ({mode}): steps {e['blocked_steps']:.2f} vs {e['steps']:.2f}, "
                  f"improvement {e['improvement']:.3f}, density {e['density']:.3f}, "
                  f"efficiency {e['efficiency']:.3f}; success {e['blocked_success']:.3f} -> "
                  f"{e['success']:.3f}, per density {e['success_efficiency']:.3f}")
    if not args.no_media:
        single = envs.make(spec["env"], num_envs=1, seed=args.seed, **spec["env_options"])
        try:
            ep = record_episode(policy, single, seed=args.seed, deterministic=True, frames=True)
        except NotImplementedError:
            ep = record_episode(policy, single, seed=args.seed, deterministic=True, frames=False)
        if communicates:
            report["heatmap"] = plot_graph_heatmaps(ep["graphs"], os.path.join(out_dir, "graphs.png"),
                                                    title=f"{spec['env']} / {spec['policy']}")
        if ep["frames"]:
            report["gif"] = save_gif(ep["frames"], os.path.join(out_dir, "episode.gif"))
        for key in ("heatmap", "gif"):
            if key in report:
                print(f"wrote {report[key]}")
    with open(os.path.join(out_dir, "eval.json"), "w") as f:
        json.dump(report, f, indent=2, default=float)
    print(f"wrote {os.path.join(out_dir, 'eval.json')}")
    return 0


# ---------------------------------------------------------------------- plot
def cmd_plot(args) -> int:
    from .rl.plotting import plot_learning_curves

    labels = args.labels.split(",") if args.labels else None
    path = plot_learning_curves(args.run_dirs, args.out, metric=args.metric, x=args.x,
                                labels=labels, smooth=args.smooth, title=args.title or "")
    print(f"wrote {path}")
    return 0


def cmd_presets(args) -> int:
    from .rl import presets

    for name in presets.available():
        p = presets.get(name)
        cfg = p.config()
        print(f"{name:<17}{p.env:<25}{p.policy:<8}{cfg.algo:<6}{cfg.total_steps:>12,} steps  {p.description}")
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="magicgnn", description="Train and evaluate communication policies.")
    sub = ap.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a policy on an environment")
    t.add_argument("env", nargs="?", help="environment name (magicgnn.envs.PRESETS); optional with --preset")
    t.add_argument("--policy", help="policy name (magicgnn.policies.available()); default: the preset's or magic")
    t.add_argument("--preset", help="named run settings (magicgnn presets)")
    t.add_argument("--total-steps", help="env steps of the run (e.g. 2e6)")
    t.add_argument("--run-dir", help="logs and checkpoints (default: runs/<preset|env>_<policy>_seed<S>)")
    t.add_argument("--seed", type=int)
    t.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    t.add_argument("--algo", choices=["paper", "a2c", "ppo"])
    t.add_argument("--num-envs", type=int, help="environments over all processes")
    t.add_argument("--rollout-steps", type=int, help="steps per environment and update")
    t.add_argument("--lr", type=float)
    t.add_argument("--checkpoint-every", type=int, help="updates between checkpoints")
    t.add_argument("--threads", type=int, help="torch threads per process (default 1)")
    t.add_argument("--time-limit", type=float, help="stop with a checkpoint after this many seconds of training")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help="any TrainConfig field")
    t.add_argument("--env-opt", nargs="*", metavar="KEY=VALUE", help="environment overrides")
    t.add_argument("--policy-opt", nargs="*", metavar="KEY=VALUE", help="policy options")
    t.add_argument("--import", dest="imports", nargs="*", metavar="FILE_OR_MODULE",
                   help="user code to import first (e.g. registering a policy)")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="evaluate a trained run")
    e.add_argument("run_dir")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--num-envs", type=int, default=20)
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--checkpoint", help="checkpoint file (default: RUN_DIR/checkpoint.pt)")
    e.add_argument("--out", help="output folder (default: RUN_DIR)")
    e.add_argument("--no-media", action="store_true", help="skip the heatmap PNG and the GIF")
    e.set_defaults(func=cmd_eval)

    p = sub.add_parser("plot", help="learning curves of several runs (mean and standard error)")
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--metric", default="charts/steps_taken")
    p.add_argument("--x", default="global_step", choices=["global_step", "wall_time", "update"])
    p.add_argument("--out", default="learning_curves.png")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window in rows")
    p.add_argument("--labels", help="comma-separated label per run (default: folder name without seed)")
    p.add_argument("--title")
    p.set_defaults(func=cmd_plot)

    s = sub.add_parser("presets", help="list the named run presets")
    s.set_defaults(func=cmd_presets)
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
