"""Training settings: one frozen dataclass, every default written once, here.

``TrainConfig()`` is the paper's algorithm (MAGIC §4.4, eq. 10): synchronous REINFORCE with a
value baseline, Monte-Carlo returns with gamma = 1, RMSprop(lr 1e-3, alpha 0.97, eps 1e-6),
backpropagation through time cut every 10 steps. ``TrainConfig.for_algo("mappo", **overrides)``
starts from the named algorithm's settings in :data:`ALGORITHMS` (the only other table of values)
and applies ``overrides`` on top. Unknown field names raise ``ValueError``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Optional

from .._checks import positive_int
from ..nn.comm_budget import CommBudget

ALGOS = ("paper", "a2c", "ppo", "mappo")


def _linear_decay(start: float, decay_steps: Optional[int], step: int) -> float:
    """``start * max(0, 1 - step / decay_steps)``; ``start`` itself when ``decay_steps`` is None."""
    if decay_steps is None:
        return start
    return start * max(0.0, 1.0 - step / decay_steps)


@dataclass(frozen=True)
class TrainConfig:
    # ---- algorithm -------------------------------------------------------------------------
    algo: str = "paper"
    """Update rule: ``"paper"`` (one gradient step of eq. 10 per batch), ``"a2c"`` (the same
    single step, usually with GAE, advantage normalisation and an entropy bonus), ``"ppo"``
    (clipped-ratio surrogate, ``ppo_epochs`` passes over each batch) or ``"mappo"`` (PPO with
    the settings of Yu et al. 2022: ``num_minibatches`` per pass, value normalisation and value
    clipping; see :data:`ALGORITHMS`)."""
    gamma: float = 1.0
    """Discount factor of the returns (the paper: 1)."""
    gae_lambda: Optional[float] = None
    """``None``: Monte-Carlo returns and advantage ``R - V`` (the paper). A float in [0, 1]:
    generalised advantage estimation with this lambda; the value target is then ``A + V``."""
    team_return: bool = False
    """Replace each agent's return by the mean over alive agents of its environment (CommNet's
    baseline in the paper); MAGIC trains on per-agent returns."""
    value_coef: float = 0.01
    """beta of eq. 10: weight of the squared value error (the paper: 0.01, 0.015 for PP-5)."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus (action entropy plus the policy's internal decisions')."""
    entropy_coef_decay_steps: Optional[int] = None
    """Decay ``entropy_coef`` linearly to 0 over this many env steps (``None``: constant): explore
    early, let the policy sharpen before the end of a fixed budget."""
    normalize_advantage: bool = False
    """Standardise advantages over the alive agent-steps of the batch (per process)."""
    loss_normalizer: str = "env_steps"
    """Divide the summed loss by ``"env_steps"`` (t_max of eq. 10: env steps in the batch over
    all processes, the paper) or by ``"agent_steps"`` (alive agent-steps: a plain mean)."""
    max_grad_norm: Optional[float] = None
    """Clip the global gradient norm to this value (``None``: no clipping, the paper)."""
    ppo_clip: float = 0.2
    """PPO: clip range epsilon of the probability ratio."""
    ppo_epochs: int = 4
    """PPO: optimisation passes over each batch."""
    num_minibatches: int = 1
    """PPO: each pass splits the batch into this many minibatches of environments (a fresh
    random split per pass), one optimiser step each. A minibatch keeps its environments' whole
    rollout, so every TBPTT chunk is replayed whole from the recurrent state at its start; the
    policy's Gumbel noise is replayed from the collection (``magicgnn.nn.noise_tape``). Must not
    exceed the environments per process."""
    value_clip: Optional[float] = None
    """PPO: clip the new value to ``V_old +- value_clip`` and take the larger of the clipped and
    unclipped squared errors, ``max((V - R)^2, (V_old + clip(V - V_old) - R)^2)`` (``None``: plain
    squared error). With ``value_norm`` the clip applies in the normalised scale."""
    value_norm: bool = False
    """Train the value head on normalised returns: targets ``(R - mu) / sigma`` with running,
    debiased estimates of the returns' mean and variance (``value_norm_beta``), and
    ``V = mu + sigma * v`` wherever the value enters returns and advantages (Yu et al. 2022,
    "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games", §4.1). The
    statistics are in the checkpoint."""
    value_norm_beta: float = 0.99999
    """Decay of the running return statistics per update: ``m <- beta m + (1 - beta) mean(R)``,
    debiased by ``1 - beta^k`` after ``k`` updates (so early on, the mean of all batches)."""
    min_action_prob: float = 0.0
    """Exploration floor ``p_min`` (0: none, the paper). Adds
    ``min_action_prob_coef * sum_a relu(log p_min - log pi(a | o))^2`` per alive agent-step to
    the loss, which keeps every env action's probability near ``p_min`` or above, so the policy
    cannot saturate on one action before it has explored the others (the policy gradient of an
    action whose probability is ~0 vanishes, so a saturated policy never recovers). Must be
    below ``1 / A`` for ``A`` actions. Evaluation is unaffected."""
    min_action_prob_coef: float = 1.0
    """Weight of the exploration-floor penalty (see ``min_action_prob``)."""
    min_action_prob_decay_steps: Optional[int] = None
    """Decay ``min_action_prob`` linearly to 0 over this many env steps (``None``: constant)."""
    comm_cost: float = 0.0
    """Communication budget (not in the paper): add ``comm_cost * mean p_ij`` to the loss, the
    expected density of the learned graphs (``p_ij`` = P(edge) before the Gumbel noise, over alive
    pairs, diagonal included, and rounds), differentiated through the probabilities
    (:mod:`magicgnn.nn.comm_budget`). With ``target_density`` and ``density_control="lambda"``:
    the starting value of lambda (0: 1e-3). Needs a policy with a learned graph (``magic``)."""
    target_density: Optional[float] = None
    """Hold the expected density at this value in (0, 1] (``None``: no target), by
    ``density_control``. Logged: ``comm/expected_density`` and ``comm/lambda`` or
    ``comm/edge_offset``; both are checkpointed (lambda with the trainer, the offset in the
    weights)."""
    density_control: str = "lambda"
    """How ``target_density`` is held: ``"lambda"``, dual ascent on the cost's lambda,
    ``log lambda += comm_cost_lr * (density - target)`` after every update; ``"offset"``, every
    learned scheduler's edge offset, ``b += comm_cost_lr * (logit density - logit target)``, no
    loss term (lambda stays ``comm_cost``). Dual ascent can oscillate where the task's gain is
    about linear in the density (:mod:`magicgnn.nn.comm_budget`)."""
    comm_cost_lr: float = 0.05
    """The step of ``density_control`` per update: in log lambda per unit of density, or in
    offset per unit of logit density."""
    teacher: Optional[str] = None
    """A scripted policy to learn from (not in the paper): a registered name (``highway_yield``,
    ``soccer_run_and_shoot``, ``soccer_passing``, or :func:`magicgnn.rl.teachers.register`'s) or
    ``"module:function"`` (:mod:`magicgnn.rl.teachers`). Alone it only logs the student's
    agreement with it (``teacher/agreement``); ``bc_coef``, ``dagger_beta`` and
    ``teacher_pretrain_steps`` make the student learn from it."""
    bc_coef: float = 0.0
    """Behaviour cloning: add ``bc_coef * mean(-log pi(a_teacher | o))`` over the alive
    agent-steps of each batch to the loss (logged: ``teacher/bc_loss``)."""
    bc_decay_steps: Optional[int] = None
    """Decay ``bc_coef`` linearly to 0 over this many env steps after the pre-training
    (``None``: constant)."""
    dagger_beta: float = 0.0
    """DAgger mixing: the probability, per alive agent-step, that the teacher's action is
    executed instead of the student's (the student's choices alone feed the policy gradient)."""
    dagger_beta_decay_steps: Optional[int] = None
    """Decay ``dagger_beta`` linearly to 0 over this many env steps after the pre-training
    (``None``: constant)."""
    teacher_pretrain_steps: int = 0
    """Env steps at the start in which the teacher acts everywhere (beta = 1): the student
    learns by cloning alone and its value head the teacher's returns."""
    bootstrap_rollout_end: bool = True
    """Episodes still running when a batch ends are bootstrapped with V of the next observation
    (they continue in the next batch). ``False`` treats the batch end as the episode end."""

    # ---- optimiser -------------------------------------------------------------------------
    optimizer: str = "rmsprop"
    """``"rmsprop"`` (the paper) or ``"adam"``."""
    lr: float = 1e-3
    """Learning rate (the paper: 1e-3, 3e-4 for PP-10)."""
    lr_decay_steps: Optional[int] = None
    """Decay ``lr`` linearly to 0 over this many env steps (``None``: constant, the paper), so
    the last updates of a fixed budget move the policy less (it stops changing at the horizon)."""
    rmsprop_alpha: float = 0.97
    """RMSprop smoothing constant (the paper: 0.97)."""
    eps: float = 1e-6
    """Optimiser epsilon (the paper: 1e-6)."""

    # ---- collection --------------------------------------------------------------------------
    num_envs: int = 200
    """Environments stepped in lockstep, summed over all processes (each of W processes steps
    ``num_envs / W``). The paper's 16 workers x 500 steps = ``num_envs * rollout_steps`` 8000."""
    rollout_steps: int = 40
    """Steps of every environment per update; one update uses ``num_envs * rollout_steps`` env
    steps. Episodes run across update boundaries."""
    tbptt: int = 10
    """Backpropagation through time is cut every this many steps (the paper: 10)."""
    total_steps: int = 2_000_000
    """Environment steps of the whole run (over all processes); rounded up to whole updates."""

    time_limit_s: Optional[float] = None
    """Stop (with a checkpoint) once ``wall_time`` (seconds spent in updates, summed over resumed
    sessions) reaches this; ``None``: no limit. A resumed run past its limit stops at once."""

    # ---- run -------------------------------------------------------------------------------
    seed: int = 0
    """Seed of torch, numpy and the environments (process r uses ``seed + 1000 * r``)."""
    deterministic: bool = True
    """``torch.use_deterministic_algorithms(True, warn_only=True)`` for the run."""
    torch_threads: Optional[int] = 1
    """``torch.set_num_threads`` per process (``None``: leave torch's default). One thread: the
    per-step matrices are small, and on a busy 2-core machine two intra-op threads per process
    measured 5-8x slower (benchmarks/bench_training.py); use more processes for more cores."""
    device: str = "cpu"
    """Torch device of the policy."""
    checkpoint_every: int = 50
    """Save a checkpoint every this many updates (and at the end); 0: only at the end."""
    log_every: int = 1
    """Write a metrics row every this many updates."""
    tensorboard: bool = True
    """Also write TensorBoard event files (``RUN_DIR/tb``)."""
    progress: bool = True
    """Show a tqdm progress bar (process 0 only)."""

    def __post_init__(self):
        def bad(name, expected):
            raise ValueError(f"{name}: expected {expected}, got {getattr(self, name)!r}")

        if self.algo not in ALGOS:
            bad("algo", f"one of {ALGOS}")
        if not 0.0 <= self.gamma <= 1.0:
            bad("gamma", "a float in [0, 1]")
        if self.gae_lambda is not None and not 0.0 <= self.gae_lambda <= 1.0:
            bad("gae_lambda", "None or a float in [0, 1]")
        if self.loss_normalizer not in ("env_steps", "agent_steps"):
            bad("loss_normalizer", "'env_steps' or 'agent_steps'")
        if self.optimizer not in ("rmsprop", "adam"):
            bad("optimizer", "'rmsprop' or 'adam'")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            bad("max_grad_norm", "None or a positive float")
        for name in ("lr", "eps", "ppo_clip"):
            if not getattr(self, name) > 0:
                bad(name, "a positive float")
        for name in ("num_envs", "rollout_steps", "tbptt", "total_steps", "ppo_epochs", "log_every",
                     "num_minibatches"):
            # stored as int (a numpy integer too): the settings are written to run.json
            object.__setattr__(self, name, positive_int(name, getattr(self, name)))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            bad("seed", "an int >= 0")
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 0:
            bad("checkpoint_every", "an int >= 0")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            bad("time_limit_s", "None or a positive number of seconds")
        if not 0.0 <= self.min_action_prob < 0.5:
            bad("min_action_prob", "a float in [0, 0.5) (and below 1 / number of actions)")
        for name in ("min_action_prob_decay_steps", "entropy_coef_decay_steps", "lr_decay_steps"):
            object.__setattr__(self, name, positive_int(name, getattr(self, name), optional=True))
        self._check_teacher(bad)
        if self.value_clip is not None and not self.value_clip > 0:
            bad("value_clip", "None or a positive float")
        if not 0.0 < self.value_norm_beta < 1.0:
            bad("value_norm_beta", "a float in (0, 1)")
        if self.num_minibatches > 1 and self.algo not in ("ppo", "mappo"):
            bad("num_minibatches", "1 unless algo is 'ppo' or 'mappo' (one gradient step per batch)")
        if self.value_clip is not None and self.algo not in ("ppo", "mappo"):
            bad("value_clip", "None unless algo is 'ppo' or 'mappo' (it clips against the "
                "value of the collection, which a single gradient step does not move)")
        if self.num_minibatches > self.num_envs:
            bad("num_minibatches", f"at most num_envs ({self.num_envs})")
        # names a bad one
        CommBudget(self.comm_cost, self.target_density, self.comm_cost_lr, self.density_control)
        for name in ("value_coef", "entropy_coef", "min_action_prob_coef"):
            if getattr(self, name) < 0:
                bad(name, "a float >= 0")

    def _check_teacher(self, bad) -> None:
        if self.teacher is not None and (not isinstance(self.teacher, str) or not self.teacher):
            bad("teacher", "None, a teacher name or 'module:function'")
        if not self.bc_coef >= 0:
            bad("bc_coef", "a float >= 0")
        if not 0.0 <= self.dagger_beta <= 1.0:
            bad("dagger_beta", "a float in [0, 1]")
        for name in ("bc_decay_steps", "dagger_beta_decay_steps"):
            object.__setattr__(self, name, positive_int(name, getattr(self, name), optional=True))
        steps = self.teacher_pretrain_steps
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
            bad("teacher_pretrain_steps", "an int >= 0")
        if self.teacher is None:
            for name in ("bc_coef", "dagger_beta", "teacher_pretrain_steps"):
                if getattr(self, name):
                    bad(name, "0 without a teacher (set teacher to learn from one)")

    def bc_coef_at(self, global_step: int) -> float:
        """The behaviour-cloning weight after ``global_step`` env steps."""
        after = max(0, global_step - self.teacher_pretrain_steps)
        return _linear_decay(self.bc_coef, self.bc_decay_steps, after)

    def dagger_beta_at(self, global_step: int) -> float:
        """The probability that the teacher acts, after ``global_step`` env steps (1 during the
        pre-training)."""
        if global_step < self.teacher_pretrain_steps:
            return 1.0
        after = global_step - self.teacher_pretrain_steps
        return _linear_decay(self.dagger_beta, self.dagger_beta_decay_steps, after)

    @property
    def steps_per_update(self) -> int:
        """Env steps of one update over all processes."""
        return self.num_envs * self.rollout_steps

    def min_action_prob_at(self, global_step: int) -> float:
        """The exploration floor ``min_action_prob`` after ``global_step`` env steps."""
        return _linear_decay(self.min_action_prob, self.min_action_prob_decay_steps, global_step)

    def entropy_coef_at(self, global_step: int) -> float:
        """The entropy bonus weight ``entropy_coef`` after ``global_step`` env steps."""
        return _linear_decay(self.entropy_coef, self.entropy_coef_decay_steps, global_step)

    def lr_at(self, global_step: int) -> float:
        """The learning rate after ``global_step`` env steps."""
        return _linear_decay(self.lr, self.lr_decay_steps, global_step)

    @property
    def num_updates(self) -> int:
        return -(-self.total_steps // self.steps_per_update)

    def replace(self, **overrides) -> "TrainConfig":
        return from_dict(overrides, base=self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def for_algo(cls, algo: str, **overrides) -> "TrainConfig":
        """The settings of ``ALGORITHMS[algo]`` with ``overrides`` applied."""
        if algo not in ALGORITHMS:
            raise ValueError(f"algo: expected one of {sorted(ALGORITHMS)}, got {algo!r}")
        return from_dict({**ALGORITHMS[algo], "algo": algo, **overrides})


#: The named algorithms, as differences from the dataclass defaults (which are "paper").
ALGORITHMS: dict[str, dict[str, Any]] = {
    "paper": {},
    "a2c": dict(gae_lambda=0.95, gamma=0.99, normalize_advantage=True, entropy_coef=0.01,
                value_coef=0.5, loss_normalizer="agent_steps", max_grad_norm=0.5,
                optimizer="adam", lr=7e-4, eps=1e-5),
    "ppo": dict(gae_lambda=0.95, gamma=0.99, normalize_advantage=True, entropy_coef=0.01,
                value_coef=0.5, loss_normalizer="agent_steps", max_grad_norm=0.5,
                optimizer="adam", lr=3e-4, eps=1e-5, ppo_epochs=4, ppo_clip=0.2),
    # Yu et al. 2022 (MAPPO), their published settings for the particle-world tasks: GAE(0.95),
    # gamma 0.99, Adam 7e-4 / eps 1e-5, value loss weight 1, gradient norm 10, clip 0.2 for the
    # ratio and the value, value normalisation, 10 epochs (they use 5-15), and smaller, more
    # frequent batches than the paper's 8000 steps: 64 envs x 20 steps, in 2 minibatches. On
    # the 5x5 / 3-predator Predator-Prey these reached 99% training success in ~50k env steps
    # (median 48.6k over 3 seeds; docs/benchmarks.md, "Samples to target").
    "mappo": dict(gae_lambda=0.95, gamma=0.99, normalize_advantage=True, entropy_coef=0.01,
                  value_coef=1.0, loss_normalizer="agent_steps", max_grad_norm=10.0,
                  optimizer="adam", lr=7e-4, eps=1e-5, ppo_epochs=10, ppo_clip=0.2,
                  num_minibatches=2, value_clip=0.2, value_norm=True, num_envs=64,
                  rollout_steps=20),
}


def from_dict(values: Mapping[str, Any], base: Optional[TrainConfig] = None) -> TrainConfig:
    """Build a ``TrainConfig`` from ``values`` (on top of ``base``); unknown keys raise."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown TrainConfig field(s) {unknown}; expected some of {sorted(names)}")
    if base is None:
        return TrainConfig(**values)
    return dataclasses.replace(base, **values)


# Why only these: they change how long the run goes and how it reports, never what it computes
# per update, so a resumed run still equals the uninterrupted one with the same settings. Every
# other field is the run's identity: a resume refuses to change it (rather than ignore it unseen).
RESUMABLE = ("total_steps", "time_limit_s", "checkpoint_every", "progress", "torch_threads",
             "log_every", "tensorboard")


def coerce_ints(values: Mapping[str, Any]) -> dict:
    """``values`` with integral floats made ints where the field is an int: JSON (``--set``,
    ``run.json`` edited by hand) gives ``2e6`` as a float."""
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    out = {}
    for k, v in values.items():
        d = defaults.get(k)
        if isinstance(v, float) and (isinstance(d, int) and not isinstance(d, bool)) and v.is_integer():
            v = int(v)
        out[k] = v
    return out


def field_docs() -> dict[str, str]:
    """Field name -> its docstring (parsed from this file; printed by ``magicgnn fields``)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(TrainConfig))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(
            getattr(nxt, "value", None), ast.Constant
        ):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs
