"""The examples' recipe in two calls: build a preset's run, then train it and compare the policy
before and after training on the same evaluation episodes.

    run = from_preset("tj_easy", num_envs=64, seed=0, eval_envs=20, total_steps=300_000)
    before, after, trainer = train_and_compare(run.env, run.policy, run.config, run.test_env,
                                               episodes=100, run_dir="runs/tj", run_spec=run.run_spec)

Both are thin: the same steps written out are ``envs.make``, ``policies.make``, :func:`evaluate`
and :class:`Trainer` (see ``examples/``). :func:`comparison_line` is the examples' summary line.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Optional

import torch

from ..rl.config import TrainConfig
from ..rl.evaluate import EvalResult, evaluate
from ..rl.trainer import Trainer
from . import presets
from .launch import run_folder
from .run_spec import RunSpec


@dataclass
class PresetRun:
    """What :func:`from_preset` builds: the training ``env``, the ``policy``, the ``config``, a
    separate ``test_env`` for evaluation and the :class:`RunSpec` ``spec`` (``run_spec``, its
    env and policy part, goes to ``RUN_DIR/run.json``, so that ``magicgnn eval RUN_DIR`` can
    rebuild the run)."""

    preset: presets.RunPreset
    env: Any
    policy: Any
    config: TrainConfig
    test_env: Any
    spec: RunSpec

    @property
    def run_spec(self) -> dict:
        d = self.spec.to_dict()
        return {k: d[k] for k in ("env", "env_options", "policy", "policy_options")}


def from_preset(name: str, *, num_envs: int, seed: int = 0, eval_envs: int = 20,
                eval_seed: int = 1234, policy_options: Optional[dict] = None,
                env_options: Optional[dict] = None, **config_overrides) -> PresetRun:
    """Build the run of preset ``name`` (see ``magicgnn.runs.presets``).

    Args:
        name (str): a preset name, e.g. ``"tj_easy"``.
        num_envs (int): training environments stepped together (overrides the preset's).
        seed (int, optional): seed of the training env, the policy's initial parameters (the
            global torch RNG is seeded with it before the policy is built) and the config.
            (default: :obj:`0`)
        eval_envs (int, optional): environments of the test env. (default: :obj:`20`)
        eval_seed (int, optional): seed of the test env. (default: :obj:`1234`)
        policy_options (dict, optional): policy options on top of the preset's, e.g.
            ``{"head_hidden": 128}``. (default: :obj:`None`)
        env_options (dict, optional): environment options on top of the preset's, e.g.
            ``{"p_arrive": 0.1}``. (default: :obj:`None`)
        **config_overrides: other :class:`TrainConfig` fields, e.g. ``total_steps``.
    """
    preset = presets.get(name)
    spec = RunSpec.build(preset=name, policy_options=policy_options, env_options=env_options,
                         train=dict(num_envs=num_envs, seed=seed, **config_overrides))
    env = spec.make_env()
    torch.manual_seed(seed)
    policy = spec.make_policy(env)
    test_env = spec.make_env(num_envs=eval_envs, seed=eval_seed)
    return PresetRun(preset, env, policy, spec.train, test_env, spec)


class Comparison(NamedTuple):
    """The result of :func:`train_and_compare` (unpacks as ``before, after, trainer``)."""

    before: EvalResult
    after: EvalResult
    trainer: Trainer


def train_and_compare(env, policy, config: TrainConfig, test_env, *, episodes: int = 100,
                      seed: int = 1234, run_dir: Optional[str] = None,
                      run_spec: Optional[dict] = None,
                      on_before: Optional[Callable[[EvalResult], None]] = None,
                      force: bool = False) -> Comparison:
    """Evaluate ``policy`` on ``test_env``, train it on ``env`` with a :class:`Trainer`, and
    evaluate it again on the same episodes (same ``seed``), so ``after`` - ``before`` is what
    training changed.

    Args:
        env: the batched training environment (``config.num_envs`` copies).
        policy: the ``CommPolicy`` to train (trained in place).
        config (TrainConfig): the training settings.
        test_env: a batched environment for the evaluations (not ``env``, whose episodes the
            trainer continues).
        episodes (int, optional): evaluation episodes, before and after. (default: :obj:`100`)
        seed (int, optional): seed of both evaluations. (default: :obj:`1234`)
        run_dir (str, optional): logs and checkpoints of the trainer (``None``: neither).
            (default: :obj:`None`)
        run_spec (dict, optional): the run's ``env``, ``policy`` and their options
            (``PresetRun.run_spec``), written with ``config`` to ``RUN_DIR/run.json`` so that
            ``magicgnn eval RUN_DIR`` can rebuild the run. (default: :obj:`None`)
        on_before (callable, optional): called with the ``before`` result as soon as it is
            known, before training starts (e.g. to print it). (default: :obj:`None`)

        force (bool, optional): replace a run already in ``run_dir`` (else refused).
            (default: :obj:`False`)
    Returns:
        :class:`Comparison` ``(before, after, trainer)``: two :class:`EvalResult` and the
        trainer (``trainer.global_step``: env steps trained).
    """
    before = evaluate(policy, test_env, episodes=episodes, seed=seed)
    if on_before is not None:
        on_before(before)
    spec = _spec_of(run_spec, config)
    with run_folder(run_dir, force=force):
        trainer = Trainer(env, policy, config, run_dir, description=run_spec)
        if run_dir and spec:
            spec.save(run_dir)
        trainer.train()
    after = evaluate(policy, test_env, episodes=episodes, seed=seed)
    return Comparison(before, after, trainer)


def _spec_of(run_spec: Optional[dict], config: TrainConfig) -> Optional[RunSpec]:
    if not run_spec:
        return None
    return RunSpec(run_spec["env"], run_spec.get("policy", "magic"), run_spec.get("env_options", {}),
                   run_spec.get("policy_options", {}), config, tuple(run_spec.get("imports", ())))


# what comparison_line can print: EvalResult attribute -> label
_MEASURES = {"success": "success", "steps_taken": "steps taken", "episodic_return": "return"}


def comparison_line(name: str, result: Comparison,
                    measures: tuple = ("success", "steps_taken")) -> str:
    """One line ``NAME: before: M1 x, M2 y | after S env steps (T s): M1 x', M2 y'`` of a
    :func:`train_and_compare` result; ``measures`` are :class:`EvalResult` fields among
    ``success``, ``steps_taken`` and ``episodic_return``."""
    unknown = [m for m in measures if m not in _MEASURES]
    if unknown:
        raise ValueError(f"measures: expected some of {tuple(_MEASURES)}, got {unknown}")

    def values(r: EvalResult) -> str:
        return ", ".join(f"{_MEASURES[m]} {getattr(r, m):.2f}" for m in measures)

    t = result.trainer
    return (f"{name}: before: {values(result.before)} | after {t.global_step:,} env steps "
            f"({t.wall_time:.0f} s): {values(result.after)}")
