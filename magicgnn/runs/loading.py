"""Loading a trained run, and the rules for the user code a run asks to import.

``--import FILE_OR_MODULE`` (``magicgnn train`` / ``eval``) imports user code first, e.g. a module
that registers a policy; ``run.json`` stores it. Why the trust rule: importing a module runs its
code, and run folders travel (downloaded, shared), so :func:`run_imports` lets a stored run's
imports through only with ``trust_imports`` (``--trust-imports``) or when the user names them
again (``--import``). A mistake raises ``ValueError`` naming the file or module; the command line
prints it as its one-line error.
"""
from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys
from typing import Optional, Sequence


def _is_file_spec(spec: str) -> bool:
    return spec.endswith(".py") or os.path.sep in spec


def stored_form(spec: str) -> str:
    """How ``run.json`` records an import: a file by its absolute path, a module by its name."""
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
                raise ValueError(f"--import: no file {spec!r}")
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
                raise ValueError(f"--import: no module {spec!r}") from err


def run_imports(spec: dict, run_dir: str, explicit: Sequence[str], trust: bool,
                training: bool = True) -> list:
    """The modules to import for a stored run: its ``run.json`` ``imports`` only if ``trust``
    (``--trust-imports``) or named again in ``explicit`` (``--import``), then ``explicit``.
    ``training``: the run is resumed, so its teacher's module is checked too (an evaluation
    does not import it)."""
    stored = [stored_form(s) for s in spec.get("imports", [])]
    explicit = [stored_form(s) for s in explicit or []]
    untrusted = [s for s in stored if s not in explicit]
    if untrusted and not trust:
        raise ValueError(f"{os.path.join(run_dir, 'run.json')} asks to import {untrusted}, and "
                         f"importing runs that code: pass --trust-imports if you trust this run "
                         f"folder, or --import the module(s) yourself")
    # a module named by the env field (pettingzoo:MODULE) or by the teacher (MODULE:FUNCTION)
    # runs code too: the same rule, unless it is installed code (a loose MODULE.py beside
    # run.json or in this folder is not)
    from ..rl.teachers import module_of

    env = str(spec.get("env", ""))
    prefix, colon, module = env.partition(":")
    teacher = (spec.get("train") or {}).get("teacher")
    named = [(f"the environment {env!r}", module)] if colon and prefix == "pettingzoo" and module else []
    if training and teacher and module_of(teacher):
        named.append((f"the teacher {teacher!r}", module_of(teacher)))
    for what, module in named:
        if not (trust or module in explicit or _installed(module)):
            raise ValueError(f"{os.path.join(run_dir, 'run.json')} names {what}, whose module "
                             f"{module!r} is not installed code, and importing it runs that code: "
                             f"pass --trust-imports if you trust this run folder, or --import "
                             f"{module} yourself")
        if trust or module in explicit:
            cwd_importable()
    out = []
    for s in (stored if trust else []) + explicit:
        if s not in out:
            out.append(s)
    return out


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
    agree on the observation size and the number of actions (``ValueError`` otherwise). The
    returned ``spec`` names the environment evaluated.

    The imports ``run.json`` lists are imported only with ``trust_imports`` (or when named in
    ``imports``; see the module docstring)."""
    from .model_folder import load_model_payload, weights_path
    from .run_spec import RunSpec

    run = RunSpec.load(run_dir)
    import_user_code(run_imports(run.to_dict(), run_dir, imports, trust_imports, training=False))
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
    from ..rl.checkpoint import CheckpointError, load_weights

    try:
        load_weights(policy, ck["model"], weights_path(run_dir, checkpoint), ck, own)
    except CheckpointError as e:  # sized for other observations or actions than the run's
        target.close()
        if not (env or env_options) or "other sizes" not in str(e):
            raise
        raise ValueError(f"eval: {run.env} {dict(run.env_options)}: its observation size "
                         f"{target.obs_dim} or {target.num_actions} actions differ from the run's "
                         f"(the weights do not fit); the policy cannot act in it") from None
    return run.to_dict(), target, policy, ck
