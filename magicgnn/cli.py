"""The command line: ``magicgnn train``, ``eval``, ``export``, ``plot``, ``presets`` and ``fields``.

It parses arguments and calls one function of :mod:`magicgnn.runs` per command::

    magicgnn train predator_prey_5 --policy magic --preset pp5 --total-steps 2e6 --run-dir runs/pp5
    magicgnn train --run-dir runs/pp5 --resume
    torchrun --nproc_per_node=2 -m magicgnn train --preset pp5 --run-dir runs/pp5_ddp
    magicgnn eval runs/pp5 --episodes 200
    magicgnn export runs/pp5 models/pp5_magic          # weights + run.json, for eval only
    magicgnn plot runs/pp5_magic_seed0 runs/pp5_magic_seed1 --metric charts/success

``--set FIELD=VALUE`` sets any ``TrainConfig`` field, ``--env-opt`` / ``--policy-opt KEY=VALUE``
the environment's / policy's options (values parsed as JSON, else kept as strings);
``--import FILE_OR_MODULE`` imports user code first (the trust rule: :mod:`magicgnn.runs.loading`).

Errors a user can make (an unknown name, a missing run folder, a bad ``run.json``, a damaged
checkpoint, conflicting options: ``ValueError`` / ``OSError`` from below, :class:`CLIError` here)
print one line to stderr and exit with status 2; ``--debug`` (anywhere) shows the traceback.
Nothing heavy is imported at module level, so ``magicgnn --help`` starts without torch.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Optional, Sequence

from ._optional import MissingExtra


class CLIError(Exception):
    """A user mistake: printed as one line, exit status 2."""


def _pairs(items: Optional[Sequence[str]], what: str) -> dict:
    """``KEY=VALUE`` items as a dict, each value parsed as JSON, else kept as a string."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise CLIError(f"{what}: expected KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip().replace("-", "_")] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip().replace("-", "_")] = v
    return out


def _algo(text: str) -> str:
    """``--algo``: one of ``config.ALGOS``, read when the flag is given (``--help`` stays
    torch-free), in argparse's own words for a wrong one."""
    from .rl.config import ALGOS

    if text not in ALGOS:
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from "
                                         + ", ".join(repr(a) for a in ALGOS) + ")")
    return text


# ---------------------------------------------------------------------- train
# flag -> TrainConfig field of the run (refused on --resume where they differ); then those a resume may change
_RUN_FLAGS = (("--algo", "algo"), ("--seed", "seed"), ("--num-envs", "num_envs"),
              ("--rollout-steps", "rollout_steps"), ("--lr", "lr"))
_BUDGET_FLAGS = (("checkpoint_every", "checkpoint_every"), ("threads", "torch_threads"),
                 ("time_limit", "time_limit_s"))  # (argument, field)


def train_request(args):
    """The :class:`~magicgnn.runs.launch.TrainRequest` of ``magicgnn train``'s arguments."""
    from .rl.config import coerce_ints
    from .runs.launch import TrainRequest

    train, names = {}, {"env": "ENV", "policy": "--policy", "preset": "--preset"}
    for k, v in coerce_ints(_pairs(args.set, "--set")).items():
        train[k], names[k] = v, f"--set {k}="
    for flag, name in _RUN_FLAGS:
        if getattr(args, name) is not None:
            train[name], names[name] = getattr(args, name), flag
    budget = {name: getattr(args, arg) for arg, name in _BUDGET_FLAGS
              if getattr(args, arg) is not None}
    if args.total_steps is not None:
        try:
            budget["total_steps"] = int(float(args.total_steps))
        except ValueError:
            raise CLIError(f"--total-steps: expected a number of env steps (e.g. 2e6), got "
                           f"{args.total_steps!r}") from None
    options = {}
    for flag, name, text in (("--env-opt", "env_options", args.env_opt),
                             ("--policy-opt", "policy_options", args.policy_opt)):
        options[name] = _pairs(text, flag)
        names.update({f"{name}.{k}": f"{flag} {k}=" for k in options[name]})
    return TrainRequest(env=args.env, policy=args.policy, preset=args.preset,
                        run_dir=args.run_dir, resume=args.resume, force=args.force,
                        init_from=args.init_from, train=train, budget=budget,
                        no_progress=args.no_progress, imports=list(args.imports or []),
                        trust_imports=args.trust_imports, names=names, **options)


def cmd_train(args) -> int:
    from .runs.launch import train_command

    train_command(train_request(args))
    return 0


# ---------------------------------------------------------------------- the other commands
def cmd_eval(args) -> int:
    from .runs.evaluation import evaluate_run

    evaluate_run(args.run_dir, episodes=args.episodes, num_envs=args.num_envs, seed=args.seed,
                 threads=args.threads, checkpoint=args.checkpoint, out=args.out, env=args.env,
                 env_options=_pairs(args.env_opt, "--env-opt"),
                 policy_options=_pairs(args.policy_opt, "--policy-opt"), media=not args.no_media,
                 progress=False if args.no_progress else None, imports=args.imports,
                 trust_imports=args.trust_imports)
    return 0


def cmd_export(args) -> int:
    from .runs.model_folder import export_command

    export_command(args.run_dir, args.out_dir, force=args.force)
    return 0


def cmd_plot(args) -> int:
    from .runs.plotting import plot_command

    plot_command(args.run_dirs, args.out, metric=args.metric, x=args.x, labels=args.labels,
                 smooth=args.smooth, title=args.title)
    return 0


def cmd_presets(args) -> int:
    from .runs import presets

    presets.print_presets()
    return 0


def cmd_fields(args) -> int:
    from .runs import presets

    presets.print_fields(preset=args.preset, algo=args.algo)
    return 0


# ---------------------------------------------------------------------- parser
_ALGO_HELP = "an algorithm of magicgnn.rl.config.ALGOS (its settings: magicgnn fields --algo A)"


def _options(parser, *flags_and_help) -> None:
    """Repeatable ``KEY=VALUE`` options; ``action="extend"``: a repeated flag adds to the
    earlier ones (the last value of a key wins)."""
    for flag, metavar, text in flags_and_help:
        parser.add_argument(flag, nargs="*", action="extend", metavar=metavar, help=text)


def _import_options(parser, when: str = "") -> None:
    """``--import`` and ``--trust-imports`` (train and eval)."""
    parser.add_argument("--import", dest="imports", nargs="*", action="extend", metavar="FILE_OR_MODULE",
                        help="user code to import first (e.g. the module registering a policy)")
    parser.add_argument("--trust-imports", action="store_true",
                        help=f"{when}import the user code the run folder's run.json lists (it runs)")


def _train_parser(sub) -> None:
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
    t.add_argument("--algo", type=_algo, help=_ALGO_HELP)
    t.add_argument("--num-envs", type=int, help="environments over all processes")
    t.add_argument("--rollout-steps", type=int, help="steps per environment and update")
    t.add_argument("--lr", type=float, help="learning rate")
    t.add_argument("--checkpoint-every", type=int, help="updates between checkpoints")
    t.add_argument("--threads", type=int, help="torch threads per process (default 1)")
    t.add_argument("--time-limit", type=float, help="stop with a checkpoint after this many seconds of training")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    _options(t, ("--set", "FIELD=VALUE", "any TrainConfig field (list them: magicgnn fields "
                                         "[--algo A] [--preset P])"),
             ("--env-opt", "KEY=VALUE", "environment overrides"),
             ("--policy-opt", "KEY=VALUE", "policy options"))
    t.add_argument("--init-from", metavar="RUN_OR_MODEL_DIR",
                   help="start from the policy weights of this run or model folder (same policy "
                        "and options; e.g. a curriculum from a smaller grid)")
    _import_options(t, "--resume: ")
    t.set_defaults(func=cmd_train)


def _eval_parser(sub) -> None:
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
    _options(e, ("--env-opt", "KEY=VALUE", "environment options: merged over the run's, or with "
                                           "--env the only ones; needs --out"),
             ("--policy-opt", "KEY=VALUE", "policy options merged over the run's, keeping its "
                                           "weights (e.g. MAGIC's attention_topk=2); needs --out"))
    e.add_argument("--no-media", action="store_true", help="skip the heatmap PNG and the GIF")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    _import_options(e)
    e.set_defaults(func=cmd_eval)


def _other_parsers(sub) -> None:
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

    sub.add_parser("presets", help="list the named run presets").set_defaults(func=cmd_presets)

    f = sub.add_parser("fields", help="the training settings (--set FIELD=VALUE): values and meaning")
    f.add_argument("--algo", type=_algo, help="values of this algorithm (" + _ALGO_HELP + ")")
    f.add_argument("--preset", help="values of this preset (with --algo: switched to it)")
    f.set_defaults(func=cmd_fields)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="magicgnn", description="Train and evaluate communication policies.")
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of an error (may also come after the command)")
    sub = ap.add_subparsers(dest="command", required=True)
    _train_parser(sub)
    _eval_parser(sub)
    _other_parsers(sub)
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
