"""Teachers: scripted policies a student learns from (behaviour cloning, DAgger).

A teacher is any callable ``teacher(env, obs, alive) -> actions [B, N]`` (integers in
``[0, env.num_actions)``), called on the batched environment of this process just before each
step, with the observation the student acts on (``obs`` [B, N, D] float32 numpy) and its alive
mask (``alive`` [B, N] bool numpy). It may read privileged state from ``env`` (every car's
position, the ball); the student sees only its observation and its messages. A teacher should
be a function of the env's state (no random draws of its own), so that a resumed run equals
the uninterrupted one.

Teachers are found by name (:func:`make`):

* a registered name: the built-ins ``highway_yield`` (the highway junction's yield rule,
  ``magicgnn.envs.highway_scripted.yield_rule``), ``soccer_run_and_shoot`` and
  ``soccer_passing`` (``magicgnn.envs.soccer_scripted``), or one added by
  :func:`register` (also from a module given to ``--import``);
* ``"module:function"``: the function ``function`` of the importable ``module``. Importing runs
  the module's code, so a stored run (``run.json``) that names a module which is not installed
  code is resumed only with ``--trust-imports`` (``magicgnn.runs.loading``).

How the trainer uses one (``TrainConfig.teacher`` and the ``bc_*`` / ``dagger_*`` fields):

* behaviour cloning, ``bc_coef * mean over alive agent-steps of -log pi(a_teacher | o)`` added to
  the loss at the states the collector visits, its weight decayed linearly to 0 over
  ``bc_decay_steps`` env steps;
* DAgger mixing: with probability ``beta`` per agent-step (``dagger_beta``, decayed over
  ``dagger_beta_decay_steps``) the teacher's action is executed instead of the student's. The
  policy-gradient term counts only the actions the student chose: their log-probabilities and
  PPO ratios are the student's own, so the ratio is exactly 1 at PPO's first epoch, and a step
  the teacher took teaches through the cloning term only;
* pre-training, ``teacher_pretrain_steps``: for the first env steps the teacher acts everywhere
  (beta = 1): the policy learns by cloning alone and the value head learns the teacher's
  returns; the decays start after it.
"""
from __future__ import annotations

import importlib
from typing import Callable, Dict

import numpy as np

Teacher = Callable[[object, np.ndarray, np.ndarray], object]


# the built-in teachers live beside their simulators (magicgnn.envs) and are imported on first
# use, by name, so that the trainer's layer never imports a concrete env
_BUILTIN: Dict[str, str] = {
    "highway_yield": "magicgnn.envs.highway_scripted:yield_teacher",
    "soccer_run_and_shoot": "magicgnn.envs.soccer_scripted:run_and_shoot_teacher",
    "soccer_passing": "magicgnn.envs.soccer_scripted:passing_teacher",
}
_USER: Dict[str, Teacher] = {}


def register(name: str, teacher: Teacher) -> None:
    """Make ``teacher`` (``teacher(env, obs, alive) -> actions [B, N]``) available by ``name``."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"name: expected a teacher name without ':', got {name!r}")
    if name in _BUILTIN:
        raise ValueError(f"name: {name!r} is a built-in teacher")
    if not callable(teacher):
        raise ValueError(f"teacher: expected a callable teacher(env, obs, alive), got {teacher!r}")
    _USER[name] = teacher


def available() -> list:
    """The teacher names :func:`make` accepts (besides ``module:function``)."""
    return sorted((*_BUILTIN, *_USER))


def module_of(name: str):
    """The module a ``"module:function"`` teacher imports, else ``None``."""
    module, colon, func = str(name).partition(":")
    return module if colon and module and func else None


def make(name: str) -> Teacher:
    """The teacher called ``name`` (see the module docstring); ``ValueError`` naming
    ``teacher`` when there is none."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"teacher: expected a teacher name or 'module:function', got {name!r}")
    if name in _USER:
        return _USER[name]
    if name in _BUILTIN:
        return _import_function(_BUILTIN[name])
    if module_of(name) is None:
        raise ValueError(f"teacher: no teacher {name!r}; expected one of {available()} or "
                         f"'module:function'")
    return _import_function(name)


def _import_function(name: str) -> Teacher:
    """The function of ``"module:function"``, imported."""
    module = module_of(name)
    func = name.partition(":")[2]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name != module.split(".")[0] and err.name != module:
            raise
        raise ValueError(f"teacher: {name!r}: no module {module!r}") from None
    teacher = getattr(mod, func, None)
    if not callable(teacher):
        raise ValueError(f"teacher: {name!r}: module {module!r} has no function {func!r}")
    return teacher


def teacher_actions(teacher: Teacher, env, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """``teacher(env, obs, alive)`` as an int64 array [B, N], checked against the env."""
    acts = np.asarray(teacher(env, obs, alive))
    if acts.shape != np.shape(alive) or not np.issubdtype(acts.dtype, np.integer):
        raise ValueError(f"teacher: expected integer actions of shape {tuple(np.shape(alive))}, "
                         f"got {acts.dtype} {acts.shape}")
    if acts.size and (acts.min() < 0 or acts.max() >= env.num_actions):
        raise ValueError(f"teacher: expected actions in [0, {env.num_actions}), got "
                         f"{int(acts.min())}..{int(acts.max())}")
    return acts.astype(np.int64, copy=False)
