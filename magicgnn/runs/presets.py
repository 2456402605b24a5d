"""Run presets: named bundles of an environment + its overrides + policy + its options +
training settings (``magicgnn train --preset NAME``). Not to be confused with the environment
names of ``magicgnn.envs.PRESETS``: a run preset names one of those and adds the rest.

The paper presets reproduce the published runs' settings (paper §4.4, §6 and the run scripts
of the original code, ``run_*.sh`` of the MAGIC repository): the paper's algorithm, RMSprop
(lr 1e-3, 3e-4 for PP-10, alpha 0.97, eps 1e-6), gamma 1, truncated BPTT of 10 steps, and one
update per 8000 env steps (the paper's 16 workers x 500 steps; here ``num_envs=200`` environments
x ``rollout_steps=40``, over all processes). ``total_steps`` = epochs x 10 updates x 8000.

==================  =========================  ===============================================
preset              environment                what it sets beyond the defaults
==================  =========================  ===============================================
pp5                 predator_prey_5            beta 0.015; scheduler GAT encoder 8 heads;
                                               500 epochs (40M steps)
pp10                predator_prey_10           lr 3e-4; encoder 4 heads; 1000 epochs (80M)
tj_easy/medium/hard traffic_junction_*         complete graphs both rounds (Scheduler off),
                                               self-loops forced, message decoder;
                                               1500 / 2000 / 3000 epochs (120M / 160M / 240M)
soccer              soccer_3v2                 1 head per GAT round, GAT hidden 128, round 2
                                               reuses round 1's graph, message encoder and
                                               decoder; 500 epochs (40M)
highway_junction    highway_junction,          not a paper run: MAPPO (see ``ALGORITHMS``)
                    p_arrive 0.03              with 5 epochs of 2 minibatches, lr 7e-4 and
                                               entropy decayed to 0, 64 envs x 20 steps,
                                               learned graphs (scheduler encoder 2 heads),
                                               200k steps
table4              predator_prey 5x5, 3 pred. the paper's Table 4 protocol (§6.4): vision 0,
                    vision 0, 20 steps         20 steps, MAGIC with one learned round
==================  =========================  ===============================================

Each paper run except soccer also has a ``<name>_mappo`` preset: the same environment and
model, trained with the MAPPO recipe (``TrainConfig.for_algo("mappo")``, not the paper's
algorithm) and a budget of env steps that the recipe targets (4M for PP-5, TJ easy and
Table 4, 20M for PP-10 and TJ medium; the paper used 40M-160M).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Optional

from ..rl.config import ALGORITHMS, TrainConfig, field_docs, from_dict

STEPS_PER_EPOCH = 10 * 8000  # 10 updates of the paper's 16 x 500 steps
# fields an algorithm sets; a preset's values of these belong to the preset's own algorithm
ALGORITHM_FIELDS = {"algo"}.union(*ALGORITHMS.values())


@dataclass(frozen=True)
class RunPreset:
    """A named run bundle of ``--preset``: the environment, the policy, their options and
    ``train``, fields of :class:`~magicgnn.rl.TrainConfig` (:meth:`config` builds it)."""

    name: str
    env: str
    env_options: Dict[str, Any] = field(default_factory=dict)
    policy: str = "magic"
    policy_options: Dict[str, Any] = field(default_factory=dict)
    train: Dict[str, Any] = field(default_factory=dict)  # TrainConfig fields
    description: str = ""

    def config(self, **overrides) -> TrainConfig:
        """The preset's :class:`TrainConfig` with ``overrides`` applied.

        When ``overrides`` choose another algorithm than the preset's (``algo="a2c"`` on a paper
        preset), the preset's algorithm hyper-parameters (those that :data:`ALGORITHMS` sets,
        such as ``lr``, ``gamma`` and ``value_coef``) give way to the chosen algorithm's; only its
        collection and budget fields (``num_envs``, ``rollout_steps``, ``tbptt``,
        ``total_steps``, ...) carry over."""
        preset_algo = self.train.get("algo", "paper")
        algo = overrides.get("algo", preset_algo)
        base = dict(self.train)
        if algo != preset_algo:
            base = {k: v for k, v in base.items() if k not in ALGORITHM_FIELDS}
        values = {**base, **overrides}
        values.pop("algo", None)
        return TrainConfig.for_algo(algo, **values)


_PAPER = dict(algo="paper", num_envs=200, rollout_steps=40, tbptt=10, gamma=1.0, lr=1e-3,
              value_coef=0.01)
_PP_MAGIC = dict(rounds=2, heads=[4, 1], gat_hidden_size=32, graphs=["learned", "learned"],
                 scheduler_encoder=True, scheduler_encoder_channels=32, scheduler_encoder_heads=8,
                 directed=True, self_loops="keep")
_TJ_MAGIC = dict(rounds=2, heads=[4, 1], gat_hidden_size=32, graphs=["complete", "complete"],
                 self_loops="add", message_decoder=True)

#: the named run bundles of ``--preset``, by name
RUN_PRESETS: Dict[str, RunPreset] = {p.name: p for p in [
    RunPreset("pp5", "predator_prey_5", policy_options=_PP_MAGIC,
           train={**_PAPER, "value_coef": 0.015, "total_steps": 500 * STEPS_PER_EPOCH},
           description="Predator-Prey 10x10, 5 predators (paper Table 1)"),
    RunPreset("pp10", "predator_prey_10", policy_options={**_PP_MAGIC, "scheduler_encoder_heads": 4},
           train={**_PAPER, "lr": 3e-4, "total_steps": 1000 * STEPS_PER_EPOCH},
           description="Predator-Prey 20x20, 10 predators (paper Table 1)"),
    RunPreset("tj_easy", "traffic_junction_easy", policy_options=_TJ_MAGIC,
           train={**_PAPER, "total_steps": 1500 * STEPS_PER_EPOCH},
           description="Traffic Junction easy (paper Table 2)"),
    RunPreset("tj_medium", "traffic_junction_medium", policy_options=_TJ_MAGIC,
           train={**_PAPER, "total_steps": 2000 * STEPS_PER_EPOCH},
           description="Traffic Junction medium (paper Table 2)"),
    RunPreset("tj_hard", "traffic_junction_hard", policy_options=_TJ_MAGIC,
           train={**_PAPER, "total_steps": 3000 * STEPS_PER_EPOCH},
           description="Traffic Junction hard (paper Table 2)"),
    RunPreset("soccer", "soccer_3v2",
           policy_options=dict(rounds=2, heads=[1, 1], gat_hidden_size=128,
                               graphs=["learned", "shared"], scheduler_encoder=True,
                               scheduler_encoder_heads=8, message_encoder=True,
                               message_decoder=True, self_loops="keep"),
           train={**_PAPER, "total_steps": 500 * STEPS_PER_EPOCH},
           description="3 attackers vs defender + keeper (paper Table 3, our simulator)"),
    # light traffic (p_arrive 0.03: always-gas succeeds 81 %, a scripted yield rule 98 %) and
    # a 10-minute MAPPO recipe with 5 epochs (10 cost too much CPU), lr and entropy decayed to
    # 0 over the run; PPO's 4 epochs plateaued at 0.82-0.87. The scheduler's encoder has 2
    # heads, not 8: 16 % less CPU per step buys 200k steps instead of 160k in the same
    # minutes (0.895 on 500 episodes, 3 seeds, against 0.87 at 160k; docs/results/notes.md)
    RunPreset("highway_junction", "highway_junction", env_options=dict(p_arrive=0.03),
           policy_options={**_PP_MAGIC, "scheduler_encoder_heads": 2},
           train=dict(algo="mappo", num_envs=64, rollout_steps=20, num_minibatches=2,
                      ppo_epochs=5, total_steps=200_000, lr_decay_steps=200_000,
                      entropy_coef_decay_steps=200_000),
           description="the junction task on highway-env, light traffic (not a paper run)"),
    RunPreset("table4", "predator_prey", env_options=dict(dim=5, n_predators=3, vision=0, max_steps=20),
           policy_options=dict(rounds=1, heads=[1], graphs=["learned"], scheduler_encoder=True,
                               scheduler_encoder_heads=8, directed=True, self_loops="keep"),
           train={**_PAPER, "total_steps": 100 * STEPS_PER_EPOCH},
           description="Predator-Prey 5x5, 3 predators, one round (paper Table 4)"),
]}

# the MAPPO recipe on the paper's runs: same env and model, MAPPO's algorithm and collection
_MAPPO_STEPS = {"pp5": 4_000_000, "tj_easy": 4_000_000, "table4": 4_000_000,
                "pp10": 20_000_000, "tj_medium": 20_000_000}
for _name, _steps in _MAPPO_STEPS.items():
    _p = RUN_PRESETS[_name]
    RUN_PRESETS[f"{_name}_mappo"] = RunPreset(
        f"{_name}_mappo", _p.env, _p.env_options, _p.policy, _p.policy_options,
        train={"algo": "mappo", "total_steps": _steps},
        description=f"{_p.description}, MAPPO recipe (not the paper's algorithm)")


def get(name: str) -> RunPreset:
    if name not in RUN_PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(RUN_PRESETS)}")
    return RUN_PRESETS[name]


def available() -> list:
    return sorted(RUN_PRESETS)


# every preset's settings must build (unknown keys fail at import, not at train time)
for _p in RUN_PRESETS.values():
    from_dict(_p.train)


def print_presets() -> None:
    """The table of ``magicgnn presets``."""
    print(f"{'preset':<17}{'environment':<25}{'policy':<8}{'algo':<6}{'env steps':>12}        description")
    for name in available():
        p = get(name)
        cfg = p.config()
        print(f"{name:<17}{p.env:<25}{p.policy:<8}{cfg.algo:<6}{cfg.total_steps:>12,} steps  {p.description}")
    print("use one with: magicgnn train --preset NAME [--total-steps N] [--run-dir DIR]")


def print_fields(preset: Optional[str] = None, algo: Optional[str] = None) -> None:
    """Every TrainConfig field (what ``--set FIELD=VALUE`` takes), its value for ``algo`` or
    ``preset`` (with ``algo``: switched to it), and its docstring (``magicgnn fields``)."""
    import textwrap

    if preset:
        cfg = get(preset).config(**({"algo": algo} if algo else {}))
    else:
        cfg = TrainConfig.for_algo(algo or "paper")
    values = cfg.to_dict()
    for name, doc in field_docs().items():
        print(f"{name} = {values[name]!r}")
        print(textwrap.fill(doc, width=96, initial_indent="    ", subsequent_indent="    "))
