"""What a run *is*: the environment and its options, the policy and its options, the training
settings, and the user modules it needs. One :class:`RunSpec` is built from a preset plus
overrides (:meth:`RunSpec.build`), saved to and loaded from ``RUN_DIR/run.json``
(:meth:`save` / :meth:`load`), and merged with the settings a resumed run may change
(:meth:`resumed`). The trainer, ``magicgnn eval``, the quick-start helpers and the experiments
all take one; the command line only parses its arguments into one.

The rules, written once here:

* **A preset's options go with its own env and policy.** ``build(preset="pp5",
  policy="commnet")`` trains CommNet on the preset's environment with the preset's env options
  and training settings, but not with MAGIC's policy options.
* **Overrides win**, field by field: env options, policy options, ``TrainConfig`` fields.
  Choosing another algorithm than the preset's (``train={"algo": "mappo"}``) gives the preset's
  algorithm hyper-parameters up to that algorithm's (:meth:`RunPreset.config`).
* **A resumed run keeps what it is.** Only the fields of :data:`magicgnn.rl.config.RESUMABLE`
  (budget, reporting) may change; anything else is refused with every conflict named.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

from ..rl.checkpoint import write_atomic
from ..rl.config import RESUMABLE, TrainConfig, from_dict
from .run_dir import RUN_SPEC, load_run_spec


@dataclass(frozen=True)
class RunSpec:
    """A run: the environment, the policy, their options, the training settings and the user
    code to import.

    Args:
        env: environment name (``magicgnn.envs.make``).
        policy: policy name (``magicgnn.policies.make``).
        env_options, policy_options: their keyword options.
        train: the :class:`TrainConfig`.
        imports: user modules or files the run needs (imported before building it).
        init_from: a run folder or model folder (``magicgnn export``) whose policy weights
            start this run instead of a random initialisation: fine-tuning, or a curriculum
            (a Predator-Prey policy with ``observation="coordinates"`` has the same inputs on
            every grid size). The policy and its options must be the source's; the optimizer
            and the step counters start afresh. A resumed run ignores it (its weights are in
            its checkpoint).
    """

    env: str
    policy: str = "magic"
    env_options: Mapping[str, Any] = field(default_factory=dict)
    policy_options: Mapping[str, Any] = field(default_factory=dict)
    train: TrainConfig = field(default_factory=TrainConfig)
    imports: tuple = ()
    init_from: Optional[str] = None

    def __post_init__(self):
        if not isinstance(self.env, str) or not self.env:
            raise ValueError(f"env: expected an environment name, got {self.env!r}")
        if not isinstance(self.policy, str) or not self.policy:
            raise ValueError(f"policy: expected a policy name, got {self.policy!r}")
        for name in ("env_options", "policy_options"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"{name}: expected a dict, got {getattr(self, name)!r}")
        if self.init_from is not None and (not isinstance(self.init_from, str) or not self.init_from):
            raise ValueError(f"init_from: expected a run or model folder, got {self.init_from!r}")
        if not isinstance(self.train, TrainConfig):
            raise ValueError(f"train: expected a TrainConfig, got {type(self.train).__name__}")
        object.__setattr__(self, "env_options", dict(self.env_options))
        object.__setattr__(self, "policy_options", dict(self.policy_options))
        object.__setattr__(self, "imports", tuple(self.imports))

    # ------------------------------------------------------------------ building
    @classmethod
    def build(cls, preset: Optional[str] = None, env: Optional[str] = None,
              policy: Optional[str] = None, env_options: Optional[Mapping] = None,
              policy_options: Optional[Mapping] = None, train: Optional[Mapping] = None,
              imports: Sequence[str] = (), init_from: Optional[str] = None) -> "RunSpec":
        """A run from a preset (optional) plus overrides, with the rules of the module docstring.

        ``train`` holds ``TrainConfig`` field overrides (``algo`` among them); without a preset
        they apply to ``TrainConfig.for_algo(algo)`` (default ``"paper"``)."""
        from . import presets

        p = presets.get(preset) if preset else None
        env = env or (p.env if p else None)
        if env is None:
            raise ValueError("env: expected an environment name or a preset")
        policy = policy or (p.policy if p else "magic")
        env_opts = {**(p.env_options if p and env == p.env else {}), **(env_options or {})}
        pol_opts = {**(p.policy_options if p and policy == p.policy else {}),
                    **(policy_options or {})}
        overrides = dict(train or {})
        if p:
            cfg = p.config(**overrides)
        else:
            cfg = TrainConfig.for_algo(overrides.pop("algo", "paper"), **overrides)
        return cls(env, policy, env_opts, pol_opts, cfg, tuple(imports), init_from)

    def make_env(self, num_envs: Optional[int] = None, seed: Optional[int] = None):
        """The run's environment: ``num_envs`` (default ``train.num_envs``) copies, ``seed``
        (default ``train.seed``)."""
        from .. import envs

        return envs.make(self.env, num_envs=self.train.num_envs if num_envs is None else num_envs,
                         seed=self.train.seed if seed is None else seed, **self.env_options)

    def make_policy(self, env, factory=None):
        """The run's policy for ``env`` (``factory(name, obs_dim, num_actions, **options)``,
        default ``magicgnn.policies.make``)."""
        from .. import policies

        return (factory or policies.make)(self.policy, env.obs_dim, env.num_actions,
                                          **self.policy_options)

    def load_initial_weights(self, policy) -> None:
        """Load the policy weights of ``init_from`` into ``policy`` (this run's, just built);
        ``ValueError`` naming ``init_from`` when the source is another policy or its weights
        do not fit (other options, observation size or number of actions)."""
        from .model_folder import load_model_payload, weights_path

        src = self.init_from
        try:
            source = load_run_spec(src)
            payload = load_model_payload(weights_path(src))
        except (OSError, ValueError) as err:
            raise ValueError(f"init_from: {src!r}: expected a run folder (run.json and "
                             f"checkpoint.pt) or a model folder (run.json and model.pt): {err}") from None
        if source["policy"] != self.policy:
            raise ValueError(f"init_from: {src!r} holds a {source['policy']!r} policy, this run "
                             f"trains {self.policy!r}")
        try:
            policy.load_state_dict(payload["model"])
        except RuntimeError as err:
            first = str(err).strip().splitlines()[1:3]
            raise ValueError(f"init_from: {src!r}: its {source['policy']} weights do not fit this "
                             f"run's (policy options {dict(source['policy_options'])} there, "
                             f"{dict(self.policy_options)} here; {' '.join(s.strip() for s in first)})") from None

    # ------------------------------------------------------------------ resume
    def resumed(self, train: Optional[Mapping] = None) -> "RunSpec":
        """This (stored) run with the ``TrainConfig`` fields in ``train`` changed; only the
        fields of ``RESUMABLE`` may differ from the stored ones (``ValueError`` naming each
        conflict otherwise)."""
        train = dict(train or {})
        unknown = sorted(set(train) - set(self.train.to_dict()))
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}")
        conflicts = self.resume_conflicts(train=train)
        if conflicts:
            raise ValueError("resume: " + ", ".join(f"{k}={b!r} differs from the run's {a!r}"
                                                    for k, b, a in conflicts)
                             + f" (only {', '.join(RESUMABLE)} may change)")
        return dataclasses.replace(self, train=from_dict(train, base=self.train))

    def resume_conflicts(self, train: Optional[Mapping] = None, env: Optional[str] = None,
                         policy: Optional[str] = None, env_options: Optional[Mapping] = None,
                         policy_options: Optional[Mapping] = None) -> list:
        """What a resume of this run asks to change but may not, as ``(name, given, the run's)``
        triples, the one statement of the merge rule: a given ``env`` or ``policy`` that differs;
        each key of ``env_options`` / ``policy_options`` whose value differs (named
        ``"env_options.KEY"``, the run's value ``"<unset>"`` where it has none); each
        ``TrainConfig`` field in ``train`` outside ``RESUMABLE`` whose value differs. ``None``
        means "not given"; unknown ``train`` fields are left to :meth:`resumed`."""
        out = []
        for name, given in (("env", env), ("policy", policy)):
            if given is not None and given != getattr(self, name):
                out.append((name, given, getattr(self, name)))
        for name, given in (("env_options", env_options), ("policy_options", policy_options)):
            have = getattr(self, name)
            out += [(f"{name}.{k}", v, have.get(k, "<unset>")) for k, v in (given or {}).items()
                    if v != have.get(k, "<unset>")]
        stored = self.train.to_dict()
        out += [(k, v, stored[k]) for k, v in (train or {}).items()
                if k in stored and k not in RESUMABLE and v is not None and v != stored[k]]
        return out

    def check_same_run(self, other: "RunSpec") -> None:
        """``ValueError`` if ``other`` names another environment, policy or options than this
        run (empty options in ``other`` mean "the run's")."""
        for name in ("env", "policy", "env_options", "policy_options"):
            mine, theirs = getattr(self, name), getattr(other, name)
            if theirs != mine and not (name.endswith("_options") and not theirs):
                raise ValueError(f"resume: {name} {theirs!r} differs from the run's {mine!r} "
                                 f"(a resumed run keeps its settings)")

    # ------------------------------------------------------------------ run.json
    def to_dict(self) -> dict:
        """The JSON form of ``run.json``."""
        out = {"env": self.env, "env_options": dict(self.env_options), "policy": self.policy,
               "policy_options": dict(self.policy_options), "train": self.train.to_dict(),
               "imports": list(self.imports)}
        if self.init_from is not None:  # written only when set: run.json holds what the run uses
            out["init_from"] = self.init_from
        return out

    @classmethod
    def from_dict(cls, spec: Mapping, source: str = "run spec") -> "RunSpec":
        try:
            train = from_dict(spec["train"])
        except ValueError as err:
            raise ValueError(f"{source}: field 'train': {err}") from None
        return cls(spec["env"], spec["policy"], spec["env_options"], spec["policy_options"],
                   train, tuple(spec.get("imports", ())), spec.get("init_from"))

    @classmethod
    def load(cls, run_dir: str) -> "RunSpec":
        """``RUN_DIR/run.json``, validated (``magicgnn.runs.run_dir.load_run_spec``)."""
        return cls.from_dict(load_run_spec(run_dir), source=os.path.join(run_dir, RUN_SPEC))

    def save(self, run_dir: str) -> None:
        """Write ``RUN_DIR/run.json`` atomically."""
        write_atomic(os.path.join(run_dir, RUN_SPEC), json.dumps(self.to_dict(), indent=2).encode())
