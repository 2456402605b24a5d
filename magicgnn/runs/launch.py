"""Starting a training run: the one place that reads a stored run for a resume, merges what a
resume may change, takes the run folder's training lock, prepares the folder, writes
``run.json`` (:meth:`RunSpec.save`) and hands the trainer its checkpoint path.

Why one place: a resumed run read, merged, locked and checked in two layers (the command line,
then the trainer) made every rule a pair to keep in step. Here each step happens once per run:

1. the run: built from a preset and overrides (a fresh run), or ``run.json`` read and merged with
   the options a resume may change (:data:`magicgnn.rl.config.RESUMABLE`), every other differing
   option refused in one message;
2. the folder (:func:`run_folder`): locked (:func:`~magicgnn.runs.run_dir.training_lock`) and
   checked (``magicgnn.runs.run_dir.prepare_train``) before anything is built, and removed
   again if a fresh run fails before writing anything;
3. the environment and policy built, ``run.json`` written, the :class:`~magicgnn.rl.Trainer`
   run with ``RUN_DIR/checkpoint.pt``.

:func:`train` takes a :class:`RunSpec`, :func:`train_run` names, :func:`train_command` a
:class:`TrainRequest` (what ``magicgnn train`` parsed).
"""
from __future__ import annotations

import contextlib
import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Callable, Iterator, Optional

import torch

from ..rl.checkpoint import CHECKPOINT
from ..rl.config import RESUMABLE, TrainConfig
from ..rl.distributed import DistContext
from ..rl.teachers import module_of
from ..rl.trainer import Trainer, rank_seed
from .loading import cwd_importable, import_user_code, run_imports, stored_form
from .run_dir import check_folder, prepare_train, remove_if_unused, training_lock
from .run_spec import RunSpec


# ---------------------------------------------------------------------- the library entry points
def train(spec: RunSpec, run_dir: Optional[str] = None, *, resume: bool = False,
          force: bool = False, dist_ctx: Optional[DistContext] = None,
          policy_factory=None) -> dict:
    """Train the run ``spec`` describes; returns the trainer's final metrics
    (:meth:`Trainer.train`).

    Args:
        spec: the run (:meth:`RunSpec.build`, or :meth:`RunSpec.load` for a stored one).
        run_dir: logs, ``checkpoint.pt`` and ``run.json`` (``None``: none of them).
        resume: continue the run in ``run_dir`` from its checkpoint: ``spec`` must name the
            stored run's env, policy and options (empty options mean "the run's"), and its
            ``train`` may differ from the stored one only in ``RESUMABLE`` fields
            (``ValueError`` naming each conflict otherwise).
        force: a fresh run may replace a run already in ``run_dir`` (else refused).
        dist_ctx: the process group (default: one process).
        policy_factory: called as ``factory(name, obs_dim, num_actions, **options)`` instead of
            ``magicgnn.policies.make``.
    """
    if not isinstance(spec, RunSpec):
        raise ValueError(f"spec: expected a RunSpec, got {type(spec).__name__}")
    merge = (lambda: _merged_with_stored(run_dir, spec, explicit=True)) if resume else (lambda: spec)
    return _launch(run_dir, merge, resume=resume, force=force, dist_ctx=dist_ctx,
                   policy_factory=policy_factory)


def train_run(env: str, policy: str = "magic", env_options: Optional[dict] = None,
              policy_options: Optional[dict] = None, config: Optional[TrainConfig] = None,
              run_dir: Optional[str] = None, resume: bool = False,
              dist_ctx: Optional[DistContext] = None, policy_factory=None,
              imports: tuple = (), force: bool = False) -> dict:
    """Build a run by name and train it (:func:`train` with the :class:`RunSpec` of these names).

    Args:
        env: environment name (``magicgnn.envs.make``), with ``env_options`` its overrides.
        policy: policy name (``magicgnn.policies.make``); policy_options: its keyword options.
        config: :class:`TrainConfig` (default: the paper's settings). On ``resume`` it may change
            only the fields in ``config.RESUMABLE``; without it the stored run's settings apply.
        imports: user modules the run needs (stored in ``run.json`` for ``eval`` / resume).
        run_dir, resume, dist_ctx, policy_factory, force: as for :func:`train`.
    """
    if isinstance(env, RunSpec):  # the old form, train_run(spec, ...)
        warnings.warn("train_run(spec, ...) with a RunSpec is deprecated and goes in the next "
                      "release; use magicgnn.runs.train(spec, ...)", DeprecationWarning, stacklevel=2)
        if env_options or policy_options or config is not None or imports or policy != "magic":
            raise ValueError("train_run: a RunSpec carries the policy, options, config and "
                             "imports; pass them inside it")
        return train(env, run_dir, resume=resume, force=force, dist_ctx=dist_ctx,
                     policy_factory=policy_factory)
    spec = RunSpec(env, policy, env_options or {}, policy_options or {}, config or TrainConfig(),
                   tuple(imports))
    merge = ((lambda: _merged_with_stored(run_dir, spec, explicit=config is not None))
             if resume else (lambda: spec))
    return _launch(run_dir, merge, resume=resume, force=force, dist_ctx=dist_ctx,
                   policy_factory=policy_factory)


def _merged_with_stored(run_dir: str, spec: RunSpec, explicit: bool) -> RunSpec:
    """The stored run of ``run_dir`` with ``spec``'s training settings (``explicit``: given by
    the caller, else the stored ones stay), refusing another env, policy or options."""
    stored = RunSpec.load(run_dir)
    stored.check_same_run(spec)
    return stored.resumed(spec.train.to_dict() if explicit else None)


# ---------------------------------------------------------------------- the procedure
@contextlib.contextmanager
def run_folder(run_dir: Optional[str], *, resume: bool = False, force: bool = False,
               dist_ctx: Optional[DistContext] = None) -> Iterator[None]:
    """Hold ``run_dir`` for a training: its lock (main process) from the checks to the end, so
    no other process trains in it (or ``--force`` clears it) meanwhile; the checks of
    ``magicgnn.runs.run_dir.prepare_train``; and, when a fresh run fails before writing
    anything (a bad option, a missing package), no empty folder left behind."""
    ctx = dist_ctx or DistContext()
    if resume and run_dir is None:
        raise ValueError("resume: expected a run_dir")
    if run_dir is None:
        yield
        return
    lock = training_lock(run_dir, create=not resume) if ctx.is_main else contextlib.nullcontext()
    created = ctx.is_main and not os.path.exists(run_dir)
    try:
        with lock:
            if ctx.is_main:  # before anything is built (a file, a read-only folder, ...)
                prepare_train(run_dir, resume, force)
            ctx.barrier()
            yield
    except BaseException:
        if created:
            remove_if_unused(run_dir)
        raise


def _launch(run_dir: Optional[str], make_spec: Callable[[], RunSpec], *, resume: bool,
            force: bool, dist_ctx: Optional[DistContext], policy_factory) -> dict:
    """Hold the folder, then make the run's spec (a resume reads ``run.json`` here, after the
    folder's checks) and train it."""
    ctx = dist_ctx or DistContext()
    with run_folder(run_dir, resume=resume, force=force, dist_ctx=ctx):
        return _build_and_train(make_spec(), run_dir, resume, ctx, policy_factory)


def _build_and_train(spec: RunSpec, run_dir: Optional[str], resume: bool, ctx: DistContext,
                     policy_factory) -> dict:
    config = spec.train
    if config.num_envs % ctx.world_size:
        raise ValueError(f"num_envs: expected a multiple of the world size {ctx.world_size}, "
                         f"got {config.num_envs}")
    env = spec.make_env(num_envs=config.num_envs // ctx.world_size,
                        seed=rank_seed(config.seed, ctx.rank))
    torch.manual_seed(config.seed)  # the same initial parameters on every process
    policy = spec.make_policy(env, policy_factory)
    try:
        if spec.init_from is not None and not resume:
            spec.load_initial_weights(policy)
        checkpoint = os.path.join(run_dir, CHECKPOINT) if run_dir else None
        trainer = Trainer(env, policy, config, run_dir, ctx, spec.to_dict(), checkpoint=checkpoint)
        if run_dir and not resume and ctx.is_main:
            spec.save(run_dir)
        return trainer.train(resume=resume)
    finally:
        env.close()


# ---------------------------------------------------------------------- magicgnn train
# the TrainConfig fields ``magicgnn train`` may change on --resume through its own flags
_RESUME_FLAGS = ("--total-steps, --time-limit, --checkpoint-every, --threads, --no-progress and "
                 "--set of ")


@dataclass
class TrainRequest:
    """What ``magicgnn train`` asks for, as its arguments give it (nothing read or built yet).

    ``train`` holds the ``TrainConfig`` fields that make the run (``--set``, ``--algo``,
    ``--seed``, ...: a resume refuses them where they differ from the run's), ``budget`` those a
    resume may change (``total_steps``, ``time_limit_s``, ``checkpoint_every``,
    ``torch_threads``); ``names`` says how the user wrote each (a flag), for the messages."""

    env: Optional[str] = None
    policy: Optional[str] = None
    preset: Optional[str] = None
    run_dir: Optional[str] = None
    resume: bool = False
    force: bool = False
    init_from: Optional[str] = None
    env_options: dict = field(default_factory=dict)
    policy_options: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)
    budget: dict = field(default_factory=dict)
    no_progress: bool = False
    imports: list = field(default_factory=list)
    trust_imports: bool = False
    names: dict = field(default_factory=dict)


def train_command(request: TrainRequest) -> dict:
    """``magicgnn train``: the run of ``request`` (a fresh one, or the resumed run of
    ``request.run_dir``), trained with a line before and after; returns the final metrics."""
    from ..rl import distributed

    ctx = distributed.init()
    try:
        if request.resume:
            spec, run_dir = _resumed_spec(request), request.run_dir
            if ctx.is_main:
                _rounding_note(spec.train)
        else:
            spec, run_dir = _fresh_spec(request), request.run_dir
            run_dir = run_dir or _default_run_dir(request, spec)
            check_folder(run_dir)
            if ctx.is_main:
                print(f"magicgnn train: {spec.env} / {spec.policy} -> {run_dir} "
                      f"({spec.train.num_updates} updates x {spec.train.steps_per_update} env "
                      f"steps, {ctx.world_size} process(es))", flush=True)
                _rounding_note(spec.train)
        result = _launch(run_dir, lambda: spec, resume=request.resume, force=request.force,
                         dist_ctx=ctx, policy_factory=None)
        if ctx.is_main:
            _report(result, run_dir)
        return result
    finally:
        ctx.close()


def _default_run_dir(request: TrainRequest, spec: RunSpec) -> str:
    name = f"{request.preset or spec.env}_{spec.policy}_seed{spec.train.seed}"
    # (a colon, as in pettingzoo:MODULE, is not a valid file name character everywhere)
    return os.path.join("runs", name.replace(":", "_"))


def _fresh_spec(request: TrainRequest) -> RunSpec:
    """The new run: the user's imports first (they may register the env or policy named)."""
    import_user_code(request.imports)
    teacher = request.train.get("teacher")
    if str(request.env or "").startswith("pettingzoo:") or (teacher and module_of(teacher)):
        cwd_importable()  # a module the user named here (the env's, or the teacher's)
    if not (request.env or request.preset):
        raise ValueError("train: expected an environment name or --preset")
    overrides = {**request.train, **request.budget}
    if request.no_progress:
        overrides["progress"] = False
    try:
        return RunSpec.build(preset=request.preset, env=request.env, policy=request.policy,
                             env_options=request.env_options,
                             policy_options=request.policy_options, train=overrides,
                             imports=[stored_form(i) for i in request.imports],
                             init_from=request.init_from)
    except ValueError as err:
        raise ValueError(f"train: {err}") from None


def _resumed_spec(request: TrainRequest) -> RunSpec:
    """The stored run of ``request.run_dir`` with what a resume may change applied
    (:meth:`RunSpec.resumed`); any other option that differs from the run is refused, in one
    line naming each as the user wrote it."""
    if not request.run_dir:
        raise ValueError("--resume: expected --run-dir of the run to continue")
    if request.force:
        raise ValueError("--resume and --force: choose one (continue the run, or replace it)")
    if request.init_from:
        raise ValueError("--resume and --init-from: choose one (a resumed run continues from "
                         "its own checkpoint)")
    stored = RunSpec.load(request.run_dir)
    import_user_code(run_imports(stored.to_dict(), request.run_dir, request.imports,
                                 request.trust_imports))
    name = lambda key: request.names.get(key, key)
    # what may change is RunSpec's rule (resume_conflicts / resumed); here only the names
    conflicts = [f"{name(key)} {value!r} (the run has {have!r})" for key, value, have in
                 stored.resume_conflicts(train=request.train, env=request.env,
                                         policy=request.policy, env_options=request.env_options,
                                         policy_options=request.policy_options)]
    if request.preset:
        conflicts.append(f"{name('preset')} {request.preset!r} (the run's settings are in its "
                         f"run.json)")
    if conflicts:
        raise ValueError("--resume keeps the run's settings, but got " + "; ".join(conflicts)
                         + ". Only " + _RESUME_FLAGS + ", ".join(RESUMABLE) + " apply; start a "
                         "new run (another --run-dir, or --force) to change the others")
    keep = {"progress": not request.no_progress, **request.train, **request.budget}
    try:
        return stored.resumed(keep)
    except ValueError as err:
        raise ValueError(f"--resume: {err}") from None


def _rounding_note(cfg: TrainConfig) -> None:
    done = cfg.num_updates * cfg.steps_per_update
    if done != cfg.total_steps:
        print(f"note: total steps {cfg.total_steps:,} rounded up to {done:,} "
              f"({cfg.num_updates} whole update{'' if cfg.num_updates == 1 else 's'} of "
              f"{cfg.steps_per_update:,} env steps)", flush=True)


def _report(result: dict, run_dir: str) -> None:
    state = {"signal": "interrupted; checkpoint saved (continue with --resume)",
             "time_limit": "time limit reached; checkpoint saved"}.get(result.get("stopped_by"), "done")
    print(f"{state}: update {result.get('update')}, env steps {result.get('global_step')}, "
          f"success {result.get('charts/success', math.nan):.3f}, "
          f"steps taken {result.get('charts/steps_taken', math.nan):.2f}  [{run_dir}]", flush=True)
    tb = os.path.join(run_dir, "tb")  # named only if written (tensorboard may be off or absent)
    print(f"results in {run_dir}/: metrics.csv (curves: magicgnn plot {run_dir}), "
          f"checkpoint.pt (magicgnn eval {run_dir})"
          + (f", tb/ (tensorboard --logdir {tb})" if os.path.isdir(tb) else ""), flush=True)
