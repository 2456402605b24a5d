"""Reproduce the MAGIC paper's experiments with magicgnn: one subcommand per experiment.

Every run is ``python -m magicgnn train ...`` under a **wall-time budget** (the trainer's own
``wall_time``, i.e. seconds spent in updates, summed over sessions), and is resumable: running
the same command again continues each unfinished run from its checkpoint (``--resume``) until
its budget is spent, and skips finished ones. So a long experiment can be split across sittings::

    python -m experiments.reproduce list
    python -m experiments.reproduce pp5                       # MAGIC, CommNet, IC3Net, 3 seeds
    python -m experiments.reproduce pp5 --methods magic --seeds 0 --jobs 1
    python -m experiments.reproduce pp5 --variant paper       # the paper's algorithm unchanged
    python -m experiments.reproduce table4 --jobs 2
    python -m experiments.reproduce eval pp5                  # magicgnn eval on every finished run
    python -m experiments.reproduce pp5 --dry-run             # print the commands only
    python -m experiments.reproduce pp10_curriculum --seeds 0 # pp10_small (10x10) first, then 20x20

Run folders: ``$MAGICGNN_RUNS`` (default ``runs/``) ``/<experiment>/<method>_<variant>_seed<S>``.
Each holds the trainer's ``run.json``, ``metrics.csv``, ``checkpoint.pt`` and ``sessions.jsonl``
(one line per session: command, start and end time, elapsed seconds, exit status), and after
``eval`` the evaluator's ``eval.json``. ``experiments/build_results.py`` turns them into the
tables and figures of ``docs/results.md``.

A curriculum stage (``Experiment.init_from``, e.g. ``pp10_curriculum``) starts each new run from the
final weights of the same method and seed in its earlier-stage experiment (``pp10_small``), and
trains that run first, with the earlier stage's own variant and budget, where it is unfinished;
the later run's ``init.json`` records the earlier run's env steps and wall time at that point.

Variants (training settings, and one environment option, ``mappo_coords``; the same models):

* ``paper`` — the preset's paper algorithm unchanged (MAGIC §4.4: REINFORCE with a value
  baseline, Monte-Carlo returns with gamma 1, RMSprop lr 1e-3, 8000 env steps per update).
* ``a2c`` — the library's ``algo=a2c`` (GAE 0.95, gamma 0.99, advantage normalisation,
  entropy 0.01, value coefficient 0.5, Adam 7e-4, gradient clipping 0.5) with 128 environments
  x 20 steps per update (2560 env steps): about three times as many updates per env step as
  the paper's 8000-step batch. Used where the paper's algorithm needs more samples than
  30 minutes on a 2-core machine give (docs/results.md, "Choosing the settings").
* ``ppo`` — ``algo=ppo`` (clipped surrogate, 4 epochs, Adam 3e-4), 128 x 20.
* ``paper_floor`` — ``paper`` plus the exploration floor ``min_action_prob=0.05`` (not in the
  paper; docs/training.md). Traffic Junction's default: without it every setting collapsed to
  "always gas" (docs/results.md).
* ``paper_ent`` — ``paper`` plus an entropy bonus ``entropy_coef=0.01`` (the paper's runs use
  none). On PP-5 MAGIC's policy entropy fell to 0.2-0.3 nats within 2M env steps with the
  paper's algorithm and one seed in three stalled at 20 steps (docs/results.md).
* ``paper_entdecay`` — ``paper`` plus the entropy bonus 0.01 decayed linearly to 0 over the first
  6M env steps (``entropy_coef_decay_steps``): early exploration as ``paper_ent``, a sharp
  policy by the end of a 30-minute PP-5 run (about 8-9M env steps for MAGIC here).
* ``paper_entdecay_floor`` — ``paper_entdecay`` plus the exploration floor ``min_action_prob=0.01``
  (soccer: without it the policy collapsed to shooting at once after the bonus had decayed).
* ``paper_entdecay_lrdecay`` — ``paper_entdecay`` plus the learning rate decayed linearly to 0
  over 12M env steps (``lr_decay_steps``).
* ``mappo``, ``mappo_floor``, ``mappo_floordecay``, ``mappo_entdecay`` — ``algo=mappo`` (Yu et
  al. 2022's settings), alone or with the floor or entropy bonus; see the comments on ``VARIANTS``.
* ``mappo_coords`` — ``mappo`` on Predator-Prey with ``observation="coordinates"`` (an
  environment option, not in the paper: the predator's cell as two numbers).

Defaults: ``paper`` for PP-5 and Table 4, ``paper_floor`` for TJ easy, ``a2c`` elsewhere.
"""
from __future__ import annotations

import argparse
import dataclasses
import csv
import datetime as dt
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from experiments.common import REPO, RUNS, machine_description
from magicgnn.envs.soccer import GRF_CALIBRATED
from magicgnn.rl.checkpoint import write_atomic

PYTHON = sys.executable
# in a curriculum stage's run folder: its source run (relative to $MAGICGNN_RUNS) and that run's
# env steps and trainer wall time when this run started from its weights
INIT_RECORD = "init.json"
STARTUP_S = 25  # allowance for imports and env construction before the first update
MAX_SESSIONS = 6  # per invocation and run: a run that keeps stopping short is reported, not looped on

VARIANTS: Dict[str, List[str]] = {
    "paper": [],
    # the paper's algorithm plus an exploration floor (TrainConfig.min_action_prob): every
    # action keeps probability ~5% or more, so the policy cannot saturate on "gas" in Traffic
    # Junction before it has found the coordinated braking (docs/results.md)
    "paper_floor": ["--set", "min_action_prob=0.05"],
    # the paper's algorithm plus an entropy bonus, against premature collapse of the softmax
    # the floor decayed linearly to 0 over 10M env steps: explore early, then the greedy
    # coordination (a follower's braking) is no longer taxed by the floor's random actions
    "paper_floordecay": ["--set", "min_action_prob=0.05", "min_action_prob_decay_steps=10000000"],
    "paper_ent": ["--set", "entropy_coef=0.01"],
    # fine-tuning trained weights: the paper's algorithm at lr 3e-4, decayed linearly to 0 over
    # 6M env steps (about a 15-minute run on PP-5), no entropy bonus
    "paper_finetune": ["--lr", "3e-4", "--set", "lr_decay_steps=6000000"],
    "paper_entdecay": ["--set", "entropy_coef=0.01", "entropy_coef_decay_steps=6000000"],
    # the same plus a low exploration floor (1 % per action, 19 % of the probability on soccer's
    # 19 actions): on soccer, once the bonus had decayed, paper_entdecay's entropy fell from 2.6 to
    # 0.1 nats by 16M env steps into "shoot at once" (8 steps, 7.6 % success); the floor's
    # restoring force, unlike the bonus's gradient, does not vanish at saturation
    "paper_entdecay_floor": ["--set", "entropy_coef=0.01", "entropy_coef_decay_steps=6000000",
                             "min_action_prob=0.01"],
    # the same plus the learning rate decayed linearly to 0 over 12M env steps (a 30-minute PP-5
    # run is ~9M): late updates move a sharpened policy less, where the constant lr let it
    # fall back from 13 to 20+ steps for a few hundred thousand env steps (docs/results.md)
    "paper_entdecay_lrdecay": ["--set", "entropy_coef=0.01", "entropy_coef_decay_steps=6000000",
                               "lr_decay_steps=12000000"],
    # The a2c / ppo values are spelled out: with --preset, the preset's paper values (gamma 1,
    # lr 1e-3, value_coef 0.01 / 0.015) would otherwise override the algorithm's (see
    # docs/results.md, "Bugs found").
    "a2c": ["--algo", "a2c", "--num-envs", "128", "--rollout-steps", "20", "--lr", "7e-4",
            "--set", "gamma=0.99", "value_coef=0.5"],
    "ppo": ["--algo", "ppo", "--num-envs", "128", "--rollout-steps", "20", "--lr", "3e-4",
            "--set", "gamma=0.99", "value_coef=0.5"],
    # MAPPO (TrainConfig.for_algo("mappo"), Yu et al. 2022): minibatches, 10 epochs, value
    # normalisation and clipping, 64 envs x 20 steps; the preset's paper values give way to it
    "mappo": ["--algo", "mappo"],
    # the same plus the exploration floor: on TJ medium plain MAPPO's entropy fell to 0.06 within
    # 55k env steps at 3% success ("always gas", docs/results.md)
    "mappo_floor": ["--algo", "mappo", "--set", "min_action_prob=0.05"],
    # the floor decayed linearly to 0 over the first 1.5M env steps: it carries MAPPO past the
    # early "always gas" collapse, then lets the sampled policy sharpen (on TJ medium mappo_floor's
    # deterministic success sat at 93-94 % from 0.8M env steps on, its messages unused)
    "mappo_floordecay": ["--algo", "mappo", "--set", "min_action_prob=0.05",
                         "min_action_prob_decay_steps=1500000"],
    # a 5x entropy bonus decayed linearly to 0 over 3M env steps: on soccer plain MAPPO's entropy
    # fell from 2.9 to 1.7 nats within 0.23M env steps into "shoot at once" (7 steps, 7 %); the
    # floor does not fit 19 actions (0.05 each would reserve 95 % of the probability)
    "mappo_entdecay": ["--algo", "mappo", "--set", "entropy_coef=0.05", "entropy_coef_decay_steps=3000000"],
    # an environment option, not a trainer one (Predator-Prey only): each predator sees its own
    # cell as two numbers instead of absolute one-hots (29 inputs instead of 3636 on PP-10),
    # to test whether learning 400 cells' one-hots one by one is what keeps PP-10 at 72-76 steps
    "mappo_coords": ["--algo", "mappo", "--env-opt", "observation=coordinates"],
}


@dataclass(frozen=True)
class Method:
    policy: str
    policy_opts: Dict[str, object] = field(default_factory=dict)  # on top of the preset's
    settings: Dict[str, object] = field(default_factory=dict)  # TrainConfig fields (--set), after the variant's


@dataclass(frozen=True)
class Experiment:
    env: str
    budget_s: float  # trainer wall time per run
    methods: Dict[str, Method]
    preset: Optional[str] = None  # training settings (and MAGIC's policy options) of the paper run
    env_opts: Dict[str, object] = field(default_factory=dict)
    seeds: tuple = (0, 1, 2)
    variant: str = "a2c"
    max_steps: float = 1e9  # env-step cap; the wall-time budget normally binds first
    eval_episodes: int = 500
    # a curriculum: each new run starts from the final weights of the same method and seed in
    # this (earlier-stage) experiment, trained with that experiment's own variant and budget
    # (``magicgnn train --init-from``); ``reproduce.py`` runs that stage first where unfinished
    init_from: Optional[str] = None
    init_model: Optional[str] = None  # or a model folder of the repository (magicgnn export)
    note: str = ""


_BASELINES = {
    "commnet": Method("commnet"),
    "ic3net": Method("ic3net"),
    "tarmac_ic3net": Method("tarmac_ic3net"),
    "gacomm": Method("gacomm"),
}
# Table 4: one round of communication for every method (the paper's §6.4).
def _magic_1round(settings: Optional[Dict[str, object]] = None, **policy_opts) -> Method:
    """Table 4's MAGIC (one round, one head, a learned graph) with extra policy options and
    TrainConfig settings."""
    return Method("magic", dict(rounds=1, heads=[1], graphs=["learned"], scheduler_encoder=True,
                                scheduler_encoder_heads=8, directed=True, self_loops="keep", **policy_opts),
                  settings=settings or {})


_MAGIC_1ROUND = _magic_1round()


def _table4(budget_s: float, methods: Dict[str, Method], seeds: Tuple[int, ...], note: str) -> Experiment:
    """Table 4's task (5x5, 3 predators, vision 0, 20 steps) with the paper's algorithm."""
    return Experiment("predator_prey", budget_s, methods, env_opts=dict(dim=5, n_predators=3, vision=0, max_steps=20),
                      seeds=seeds, variant="paper", note=note)

# MAGIC with GATv2 scores in its Sub-Processors (not in the paper): per-receiver attention, so
# agents on a complete graph can each listen to a different sender (docs/results.md)
_MAGIC_GATV2 = Method("magic", dict(attention="gatv2"))
# MAGIC with a tanh layer of 128 before its heads (not in the paper): the action can depend on
# products of the agent's own state and its message, as the baselines' LSTM gives them
_MAGIC_HIDDEN_HEAD = Method("magic", dict(head_hidden=128))
# MAGIC with its expected density held at 0.45 by the schedulers' edge offset (issue 42, not in
# the paper): what sparse graphs cost in steps on PP-5
_MAGIC_SPARSE = Method("magic", settings=dict(target_density=0.45, density_control="offset",
                                              comm_cost_lr=1.0))
# the long runs (TJ medium, PP-10, soccer): MAGIC and the two baselines the paper ranks it against
_WITH_BASELINES = {"magic": Method("magic"), **{k: _BASELINES[k] for k in ("commnet", "ic3net")}}

# the teacher's schedule on soccer (issue 46; TrainConfig's teacher fields)
_SOCCER_TEACHER = dict(teacher="soccer_run_and_shoot", bc_coef=1.0, bc_decay_steps=3_000_000,
                       dagger_beta=0.5, dagger_beta_decay_steps=2_000_000,
                       teacher_pretrain_steps=500_000)
EXPERIMENTS: Dict[str, Experiment] = {
    "pp5": Experiment("predator_prey_5", 1800, {"magic": Method("magic"), "magic_gatv2": _MAGIC_GATV2,
                                                "magic_hidden_head": _MAGIC_HIDDEN_HEAD,
                                                "magic_sparse": _MAGIC_SPARSE,
                                                "magic_gate": Method("magic", dict(send_gate=True)),
                                                "magic_refgrad": Method("magic", dict(adjacency_grad="reference")),
                                                "magic_refgrad_off045": Method("magic", dict(adjacency_grad="reference"),
                                                                               settings=_MAGIC_SPARSE.settings), **{
        k: _BASELINES[k] for k in ("commnet", "ic3net", "tarmac_ic3net", "gacomm")}},
        preset="pp5", variant="paper",
        note="Table 1, 10x10, 5 predators; target <= 13.0 steps in 30 min"),
    # the shipped PP-5 MAGIC (models/pp5_magic, complete graphs) fine-tuned for 15 minutes with
    # its expected density held at 0.45 by the edge offset (issue 42)
    "pp5_sparse": Experiment("predator_prey_5", 900, {"magic_sparse": _MAGIC_SPARSE}, preset="pp5",
                             variant="paper_finetune", init_model="models/pp5_magic",
                             note="PP-5's MAGIC pruned to density 0.45 from models/pp5_magic; 15 min"),
    # MAGIC trained from the start with each receiver limited to its 2 most attended senders
    # (attention_topk=2, density 0.40 on 5 agents; issue 42): what a budget costs in steps on
    # PP-5 with the paper's preset. Capped by env steps (the complete rows reached 7.3-9.6M in
    # 30 min) rather than wall time, so a loaded machine gives the same runs, only later
    "pp5_top2": Experiment("predator_prey_5", 3600, {"magic_top2": Method("magic", dict(attention_topk=2))},
                           preset="pp5", variant="paper_entdecay_lrdecay", max_steps=9e6,
                           note="PP-5's MAGIC trained under a 2-sender budget; 9M env steps"),
    # the shipped PP-10 MAGIC (models/pp10_magic, the curriculum's complete graphs) fine-tuned
    # with the original's adjacency gradient and its expected density held at 0.45 by the edge
    # offset, as PP-5's budget model was trained (issue 42: Fig. 4 on PP-10 with a budget)
    # (capped by env steps, about 40 minutes of a process alone at PP-10's ~350 env steps/s)
    "pp10_budget": Experiment("predator_prey_10", 5400, {"magic_refgrad_off045": Method(
        "magic", dict(adjacency_grad="reference"), settings=_MAGIC_SPARSE.settings)},
        preset="pp10", env_opts=dict(observation="coordinates"), seeds=(0,), variant="mappo",
        init_model="models/pp10_magic", max_steps=8e5,
        note="PP-10's MAGIC from models/pp10_magic with a budget (density 0.45); 0.8M env steps"),
    "tj_easy": Experiment("traffic_junction_easy", 1800, {"magic": Method("magic"),
                                                          "magic_gatv2": _MAGIC_GATV2,
                                                          "magic_hidden_head": _MAGIC_HIDDEN_HEAD, **{
        k: _BASELINES[k] for k in ("commnet", "ic3net")}}, preset="tj_easy",
        variant="paper_floor", eval_episodes=1000, note="Table 2, easy; target >= 99% success in 30 min"),
    "tj_medium": Experiment("traffic_junction_medium", 7200, _WITH_BASELINES, preset="tj_medium",
                            seeds=(0,), note="Table 2, medium; 2-hour run"),
    "pp10": Experiment("predator_prey_10", 7200, _WITH_BASELINES, preset="pp10",
                       seeds=(0,), note="Table 1, 20x20, 10 predators; 2-hour run"),
    "soccer": Experiment("soccer_3v2", 7200, _WITH_BASELINES, preset="soccer",
                         seeds=(0,), note="Table 3 on our simulator; 2-hour run"),
    # issue 46: soccer on the calibrated simulator (the one models/soccer_magic was trained on)
    # with the run-and-shoot teacher (17.5 % there): 0.5M env steps of cloning with the teacher
    # driving, then DAgger (beta 0.5 -> 0 over 2M) and cloning (1.0 -> 0 over 3M) beside the
    # paper's algorithm; MAGIC also without the teacher, all capped at the same 16M env steps
    "soccer_teacher": Experiment("soccer_3v2", 4200, {
        "magic_teacher": Method("magic", settings=_SOCCER_TEACHER), "magic": Method("magic"),
        "commnet_teacher": Method("commnet", settings=_SOCCER_TEACHER),
        "ic3net_teacher": Method("ic3net", settings=_SOCCER_TEACHER)},
        preset="soccer", env_opts=dict(GRF_CALIBRATED), seeds=(0,), variant="paper_entdecay", max_steps=16e6,
        note="soccer (calibrated) with and without the run-and-shoot teacher; 16M env steps"),
    # the PP-10 curriculum (not in the paper): 10 predators first learn on a 10x10 grid with 40
    # steps, then go on to the paper's 20x20 grid from those weights; coordinates observations,
    # whose size does not depend on the grid, so the same network fits both
    "pp10_small": Experiment("predator_prey_10", 2100, _WITH_BASELINES, preset="pp10",
                             env_opts=dict(dim=10, max_steps=40, observation="coordinates"),
                             seeds=(0, 1), variant="mappo",
                             note="stage 1 of pp10_curriculum: PP-10's 10 predators on 10x10, 40 steps"),
    "pp10_curriculum": Experiment("predator_prey_10", 8700, _WITH_BASELINES, preset="pp10",
                                  env_opts=dict(observation="coordinates"), seeds=(0, 1),
                                  variant="mappo", init_from="pp10_small",
                                  note="Table 1, 20x20, 10 predators, from pp10_small's weights; "
                                       "35 + 145 min"),
    "table4": _table4(210, {"magic": _MAGIC_1ROUND, **{
        k: _BASELINES[k] for k in ("commnet", "ic3net", "tarmac_ic3net", "gacomm")}}, (0,),
        "Table 4: 5x5, 3 predators, vision 0, 20 steps, one round"),
    # the methods whose 15-minute Table 4 curves were still falling, given 40 minutes, in a
    # folder of their own so that the 15-minute runs stay as they are
    "table4_40min": _table4(2400, {"magic": _MAGIC_1ROUND, "gacomm": _BASELINES["gacomm"]}, (0, 1, 2),
                            "Table 4's MAGIC and GA-Comm for 40 minutes"),
    # GA-Comm's curves were still falling at 40 minutes, and its BiLSTM gets about a sixth of
    # MAGIC's env steps per minute: 90 minutes (our runs continued the 40-minute folders)
    "table4_90min": _table4(5400, {"gacomm": _BASELINES["gacomm"]}, (0, 1, 2),
                            "Table 4's GA-Comm for 90 minutes"),
    # Table 4's MAGIC with the original's adjacency gradient or a communication budget (issue 42,
    # not in the paper): the two candidate explanations of the paper's density 0.644
    # pruning (issue 42): complete MAGIC for 15 minutes (stage 1), then 15 more with the density
    # held at 0.25 by the edge offset, from those weights (stage 2)
    "table4_prune_stage1": _table4(900, {"magic_prune025": _MAGIC_1ROUND}, (0, 1, 2),
                                   "stage 1 of table4_prune: Table 4's complete MAGIC, 15 min"),
    "table4_prune": dataclasses.replace(_table4(900, {"magic_prune025": _magic_1round(settings=dict(
        target_density=0.25, density_control="offset", comm_cost_lr=1.0))}, (0, 1, 2),
        "Table 4's MAGIC pruned to density 0.25 (edge offset) from 15 minutes of complete MAGIC; "
        "15 + 15 min"), init_from="table4_prune_stage1"),
    "table4_budget": _table4(900, {
        # complete MAGIC (no budget) again: the reference for rows trained on a slower machine
        "magic_complete": _MAGIC_1ROUND,
        "magic_td025": _magic_1round(settings=dict(target_density=0.25)),
        "magic_td050": _magic_1round(settings=dict(target_density=0.5)),
        "magic_refgrad": _magic_1round(adjacency_grad="reference"),
        # the original's gradient (which schedules by itself) with the density held at 0.3
        "magic_refgrad_off030": _magic_1round(adjacency_grad="reference", settings=dict(
            target_density=0.3, density_control="offset", comm_cost_lr=1.0)),
        # the edges trained by REINFORCE (each credited with its receiver's advantage) instead
        # of the straight-through Gumbel-softmax, alone and with the density held at 0.3
        "magic_reinforce": _magic_1round(edge_gradient="reinforce"),
        "magic_reinforce_off030": _magic_1round(edge_gradient="reinforce", settings=dict(
            target_density=0.3, density_control="offset", comm_cost_lr=1.0)),
        # a per-agent send gate before the scheduler (IC3Net's gate, decided in the same step,
        # trained by REINFORCE with the sender's advantage): one decision per agent, not per pair
        "magic_gate": _magic_1round(send_gate=True),
        # the gate with a price on sending: the policy loss sums over agents per env step and the
        # cost is lambda x the mean P(sent) over pairs, so one gate's cost slope is about
        # lambda / 3 p(1 - p) against an advantage of order 0.1-1: lambda must be of order 0.1-1
        # (the comm_cost grid above, 1e-4 to 5e-3, is far too weak for a gate)
        # (0.3 closed every gate within 40 updates, before any message had paid off)
        "magic_gate_cc03": _magic_1round(send_gate=True, settings=dict(comm_cost=0.3)),
        "magic_gate_cc01": _magic_1round(send_gate=True, settings=dict(comm_cost=0.1)),
        "magic_gate_cc003": _magic_1round(send_gate=True, settings=dict(comm_cost=0.03)),
        # the gate credited with the team's mean advantage (a message changes the receivers'
        # returns, not the sender's), without and with a price
        "magic_gate_team": _magic_1round(send_gate=True, gate_credit="team"),
        "magic_gate_team_cc003": _magic_1round(send_gate=True, gate_credit="team",
                                               settings=dict(comm_cost=0.03)),
        "magic_gate_team_cc01": _magic_1round(send_gate=True, gate_credit="team",
                                              settings=dict(comm_cost=0.1)),
        "magic_cc1e-3": _magic_1round(settings=dict(comm_cost=1e-3)),
        "magic_cc5e-3": _magic_1round(settings=dict(comm_cost=5e-3)),
        "magic_cc1e-4": _magic_1round(settings=dict(comm_cost=1e-4)),
        # the density held by the schedulers' edge offset instead of lambda (dual ascent on
        # lambda swung the density between 0 and 1 on this task, docs/results.md), solved on
        # each batch's edge scores (the first two seeds of magic_off025step ran with the code
        # of c5f5430, whose logit-space step lagged behind the scores' spread)
        "magic_off025": _magic_1round(settings=dict(target_density=0.25, density_control="offset",
                                                    comm_cost_lr=1.0)),
        "magic_off050": _magic_1round(settings=dict(target_density=0.5, density_control="offset",
                                                    comm_cost_lr=1.0))}, (0, 1, 2),
        "Table 4's MAGIC with the reference adjacency gradient, comm_cost or target_density"),
}
# pruning a graph that schedules (issue 42): table4_budget's magic_refgrad (the original's
# adjacency gradient, 15 min; its graphs already thin after the first capture) as stage 1, then
# 15 more minutes with the density held at 0.3 by the edge offset, from those weights
EXPERIMENTS["table4_refgrad_prune"] = dataclasses.replace(_table4(900, {
    "magic_refgrad": _magic_1round(adjacency_grad="reference", settings=dict(
        target_density=0.3, density_control="offset", comm_cost_lr=1.0))}, (0, 1, 2),
    "Table 4's MAGIC with the original's gradient pruned to density 0.3 (edge offset) from "
    "table4_budget's magic_refgrad; 15 + 15 min"), init_from="table4_budget")
# the send gate pruned (issue 42): a price on sending from the start closes every gate within
# 20-40 updates (table4_budget magic_gate_cc*), before any message has paid off; here the price
# comes after 15 minutes of table4_budget's magic_gate (stage 1, no price)
EXPERIMENTS["table4_gate_prune"] = dataclasses.replace(_table4(900, {
    "magic_gate": _magic_1round(send_gate=True, settings=dict(comm_cost=0.03))}, (0, 1, 2),
    "Table 4's MAGIC with a send gate, priced (comm_cost 0.03) after 15 minutes without a price "
    "(table4_budget's magic_gate); 15 + 15 min"), init_from="table4_budget")
# the team-credited send gate (it thins the graph by itself: density 0.25 at 15 min) given the
# env steps of the 8.8M-step complete-MAGIC rows: 45 minutes on the ~3.5k env steps/s machine
# (seed 0 continued from its 15-minute table4_budget folder, copied)
EXPERIMENTS["table4_gate_long"] = _table4(2700, {
    "magic_gate_team": _magic_1round(send_gate=True, gate_credit="team")}, (0, 1, 2),
    "Table 4's MAGIC with a team-credited send gate for 45 minutes")
# the same pruning with the edges trained by REINFORCE in stage 2 (each credited with its
# receiver's advantage: which edges the return needs, not the straight-through slope)
EXPERIMENTS["table4_reinforce_prune"] = dataclasses.replace(_table4(900, {
    "magic_refgrad": _magic_1round(adjacency_grad="reference", edge_gradient="reinforce", settings=dict(
        target_density=0.3, density_control="offset", comm_cost_lr=1.0))}, (0, 1, 2),
    "Table 4's MAGIC with the original's gradient pruned to density 0.3 (edge offset) by "
    "REINFORCE-trained edges from table4_budget's magic_refgrad; 15 + 15 min"), init_from="table4_budget")


# ---------------------------------------------------------------------------- run folders
def run_name(method: str, variant: str, seed: int) -> str:
    return f"{method}_{variant}_seed{seed}"


def run_dir(exp: str, method: str, variant: str, seed: int) -> str:
    return os.path.join(RUNS, exp, run_name(method, variant, seed))


def earlier_stage_dir(e: Experiment, method: str, seed: int) -> str:
    """The run whose final weights a new run of the curriculum stage ``e`` starts from: the same
    method and seed in the experiment ``e.init_from``, with that experiment's variant."""
    first = EXPERIMENTS[e.init_from]
    return run_dir(e.init_from, method, first.variant, seed)


def progress(path: str) -> Dict[str, float]:
    """``global_step`` and ``wall_time`` of the last complete row of a run's metrics.csv (0 and 0
    if none): the trainer may be appending a row while this reads."""
    f = os.path.join(path, "metrics.csv")
    if os.path.isfile(f):
        with open(f, newline="") as fh:
            rows = list(csv.DictReader(fh))
        for row in reversed(rows):
            try:
                return {"global_step": float(row.get("global_step") or 0), "wall_time": float(row["wall_time"])}
            except (KeyError, TypeError, ValueError):
                continue
    return {"global_step": 0.0, "wall_time": 0.0}


def trained_wall_time(path: str) -> float:
    """The trainer's wall time of a run so far (summed over its sessions), 0 if none."""
    return progress(path)["wall_time"]


def _kv(items: Dict[str, object]) -> List[str]:
    return [f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in items.items()]


def train_command(e: Experiment, method: str, variant: str, seed: int, path: str,
                  budget_s: float) -> List[str]:
    """The ``magicgnn train`` command of a new run, or of its continuation; the trainer itself
    stops with a checkpoint when its wall time reaches ``budget_s`` (``--time-limit``)."""
    base = [PYTHON, "-m", "magicgnn", "train"]
    if os.path.isfile(os.path.join(path, "checkpoint.pt")):
        # the env-step cap again: a resume takes the experiment's current one
        cap = ["--total-steps", f"{e.max_steps:.0f}"] if e.max_steps < 1e9 else []
        return base + ["--run-dir", path, "--resume", "--no-progress", "--time-limit",
                       f"{budget_s:.0f}"] + cap
    m = e.methods[method]
    cmd = base + [e.env, "--policy", m.policy]
    if e.preset:
        cmd += ["--preset", e.preset]
    cmd += ["--seed", str(seed), "--run-dir", path, "--threads", "1", "--no-progress",
            "--total-steps", f"{e.max_steps:.0f}", "--time-limit", f"{budget_s:.0f}"]
    cmd += VARIANTS[variant]
    if e.init_from:
        cmd += ["--init-from", earlier_stage_dir(e, method, seed)]
    elif e.init_model:
        cmd += ["--init-from", os.path.join(REPO, e.init_model)]
    if e.env_opts:
        cmd += ["--env-opt"] + _kv(e.env_opts)
    if m.policy_opts:
        cmd += ["--policy-opt"] + _kv(m.policy_opts)
    if m.settings:
        cmd += ["--set"] + _kv(m.settings)
    return cmd


# ---------------------------------------------------------------------------- training
class Job:
    """One run driven to its budget: a session, then resumed sessions while time is left."""

    def __init__(self, exp: str, e: Experiment, method: str, variant: str, seed: int, budget_s: float,
                 after: Optional["Job"] = None):
        self.exp, self.e, self.method, self.variant, self.seed = exp, e, method, variant, seed
        self.after = after  # the earlier curriculum stage whose final weights this run starts from
        self.path = run_dir(exp, method, variant, seed)
        self.budget_s = self.planned_s = budget_s
        self.proc: Optional[subprocess.Popen] = None
        self.sessions = 0
        self.started = 0.0
        self.cmd: List[str] = []
        self.log = None
        self.stopped_by: Optional[str] = None
        self.last_rc: Optional[int] = None

    def remaining(self) -> float:
        return self.budget_s - trained_wall_time(self.path)

    def _finished(self, budget_s: float) -> bool:
        """Trained for ``budget_s`` of wall time, or to the experiment's env-step cap
        (``max_steps``, where the trainer itself ends the run): one read of metrics.csv."""
        p = progress(self.path)
        return budget_s - p["wall_time"] < 15 or p["global_step"] >= self.e.max_steps

    def done(self) -> bool:
        return self.sessions >= MAX_SESSIONS or self._finished(self.budget_s)

    def complete(self) -> bool:
        """Trained for its whole planned budget (not one cut by --deadline), or to its step cap."""
        return self._finished(self.planned_s)

    def _new(self) -> bool:
        return not os.path.isfile(os.path.join(self.path, "checkpoint.pt"))

    def waiting(self) -> bool:
        """A new run whose earlier stage has not yet spent its budget (not started, or training)."""
        return self.after is not None and self._new() and not self.after.done()

    def blocked(self) -> bool:
        """A new run whose earlier stage gave up short of its budget (a crash, or --deadline):
        it would start from half-trained weights, so this invocation does not start it."""
        return self.after is not None and self._new() and self.after.done() and not self.after.complete()

    def cap_to(self, deadline: Optional[float]) -> None:
        """Shorten the budget so that this session ends (with its checkpoint) before ``deadline``
        (a time.time() value); a run cut this way is reported as cut, with its wall time."""
        if deadline is not None:
            left = deadline - time.time() - STARTUP_S - 30
            self.budget_s = min(self.budget_s, trained_wall_time(self.path) + max(0.0, left))

    def start(self) -> None:
        os.makedirs(self.path, exist_ok=True)
        if self.after is not None and self._new():
            # what the weights had behind them, kept with the run (the source may move or go on)
            record = {"init_from": os.path.relpath(self.after.path, RUNS), **progress(self.after.path)}
            write_atomic(os.path.join(self.path, INIT_RECORD), (json.dumps(record, indent=2) + "\n").encode())
        self.cmd = train_command(self.e, self.method, self.variant, self.seed, self.path, self.budget_s)
        # a safety net only: the trainer stops itself at its --time-limit
        limit = int(self.remaining() + STARTUP_S + 90)
        self.log = open(os.path.join(self.path, "train.log"), "a")
        self.log.write(f"# {dt.datetime.now().isoformat(timespec='seconds')} timeout {limit}s: "
                       f"{shlex.join(self.cmd)}\n")
        self.log.flush()
        # SIGTERM at the limit (poll), SIGKILL 120 s later. Not GNU timeout: it signals the child
        # and then its whole process group, so the trainer could see two SIGTERMs and take the
        # second as "stop now, without a checkpoint". Its own session: a terminal's Ctrl-C
        # reaches this process only, which passes it on once (stop).
        self.code = _code_version()
        self.proc = subprocess.Popen(self.cmd, cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.started = time.time()
        self.limit, self.termed = limit, None
        self.machine = machine_description()  # measured at the start: cores, load, CPU model
        self.sessions += 1
        print(f"[{_now()}] start {_label(self)} "
              f"(session {self.sessions}, limit {limit}s)", flush=True)

    def stop(self, signum: int) -> None:
        """Ask the running session to end early: one SIGTERM, on which the trainer finishes its
        update, saves a checkpoint and exits (wait for it with ``poll``)."""
        if self.proc is not None and self.proc.poll() is None:
            self.stopped_by = signal.Signals(signum).name
            self._terminate()

    def _terminate(self) -> None:
        if self.termed is None:
            self.termed = time.time()
            self.proc.send_signal(signal.SIGTERM)

    def poll(self) -> bool:
        """True when the current session has ended (and was recorded)."""
        if self.proc is None:
            return False
        if self.proc.poll() is None:  # still running: the safety net of the time limit
            if time.time() - self.started > self.limit:
                self._terminate()
            if self.termed is not None and time.time() - self.termed > 120:
                self.proc.kill()
            return False
        return self._record()

    def _record(self) -> bool:
        """Append the ended session to ``sessions.jsonl``; True."""
        end = time.time()
        rec = {"start": _iso(self.started), "end": _iso(end), "elapsed_s": round(end - self.started, 1),
               "rc": self.proc.returncode, "cmd": shlex.join(self.cmd),
               "trainer_wall_time_s": round(trained_wall_time(self.path), 1),
               "machine": self.machine,
               "code": self.code}
        if self.stopped_by:
            rec["stopped_by"] = self.stopped_by  # reproduce.py was interrupted, not at the budget
        with open(os.path.join(self.path, "sessions.jsonl"), "a") as f:
            f.write(json.dumps(rec) + "\n")
        self.log.close()
        print(f"[{_now()}] end   {_label(self)} rc "
              f"{self.proc.returncode}, trained {rec['trainer_wall_time_s']}s of {self.budget_s:.0f}s",
              flush=True)
        self.last_rc = self.proc.returncode
        if self.proc.returncode not in (0, 124, -15, 143):
            self.sessions = MAX_SESSIONS  # a crash: do not retry, the log says why
        self.proc = None
        return True


def _code_version() -> str:
    """``git HEAD`` of the repository plus the number of files changed since (the library was
    still being edited while these runs were made)."""
    try:
        head = subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, text=True).strip()
        dirty = subprocess.check_output(["git", "status", "--porcelain", "--untracked-files=no"],
                                        cwd=REPO, text=True).splitlines()
        return f"{head}+{len(dirty)} modified files"
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _label(j: "Job") -> str:
    return f"{j.exp}/{run_name(j.method, j.variant, j.seed)}"


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t).isoformat(timespec="seconds")


def _now() -> str:
    return dt.datetime.now().strftime("%H:%M:%S")


def stage_jobs(exp: str, method: str, seed: int, variant: Optional[str] = None,
               budget_s: Optional[float] = None) -> List[Job]:
    """The runs of a curriculum up to stage ``exp``, earliest first, each after the one before;
    ``variant`` and ``budget_s`` apply to ``exp``'s run, the earlier stages keep their
    experiment's. An earlier stage is left out once the run after it has started: it has its
    weights, whatever became of the earlier run's folder since."""
    e = EXPERIMENTS[exp]
    last = Job(exp, e, method, variant or e.variant, seed, e.budget_s if budget_s is None else budget_s)
    if not e.init_from or not last._new():
        return [last]
    chain = stage_jobs(e.init_from, method, seed)
    last.after = chain[-1]
    return chain + [last]


# policy options that choose a gradient estimator, not the network's parameters: a later stage
# may change them (the same weights load)
_ESTIMATOR_OPTS = ("edge_gradient",)


def _network(m: Optional[Method]):
    if m is None:
        return None
    return m.policy, {k: v for k, v in m.policy_opts.items() if k not in _ESTIMATOR_OPTS}


def check_stages(exp: str, methods: List[str]) -> None:
    """SystemExit naming the experiment unless every stage of ``exp``'s curriculum exists, has
    ``methods`` with the same policies and options, and the chain ends."""
    seen = [exp]
    e = EXPERIMENTS[exp]
    while e.init_from:
        if e.init_from not in EXPERIMENTS or e.init_from in seen:
            raise SystemExit(f"{seen[-1]}: init_from {e.init_from!r} is "
                             + ("a cycle" if e.init_from in seen else "not an experiment"))
        earlier = EXPERIMENTS[e.init_from]
        for m in methods:
            # the same network (policy and options); training settings may differ by stage
            if _network(earlier.methods.get(m)) != _network(e.methods[m]):
                raise SystemExit(f"{seen[-1]}: method {m!r} is not the same in its earlier stage "
                                 f"{e.init_from} ({earlier.methods.get(m)} there, {e.methods[m]} here)")
        seen.append(e.init_from)
        e = earlier


def cmd_train(args) -> int:
    e = EXPERIMENTS[args.experiment]
    variant = args.variant or e.variant
    methods = args.methods or list(e.methods)
    seeds = args.seeds if args.seeds is not None else list(e.seeds)
    budget = args.budget_min * 60 if args.budget_min else e.budget_s
    for m in methods:
        if m not in e.methods:
            raise SystemExit(f"--methods: {m!r} is not a method of {args.experiment} ({sorted(e.methods)})")
    check_stages(args.experiment, methods)
    # seed-major order: every method's first seed before any second seed; a curriculum stage's
    # new run comes after the run of the earlier stage it starts from (with that one's settings)
    jobs = [j for s in seeds for m in methods for j in stage_jobs(args.experiment, m, s, variant, budget)]
    deadline = parse_deadline(args.deadline, dt.datetime.now()) if args.deadline else None
    if args.dry_run:
        for j in jobs:
            after = "" if j.after is None else (
                f", starts after {_label(j.after)} (trained {trained_wall_time(j.after.path):.0f}s "
                f"of {j.after.planned_s:.0f}s)")
            print(shlex.join(train_command(j.e, j.method, j.variant, j.seed, j.path, j.budget_s)),
                  f"  # budget {j.budget_s:.0f}s, trained {trained_wall_time(j.path):.0f}s{after}")
        if deadline is not None:
            print(f"# deadline {dt.datetime.fromtimestamp(deadline):%Y-%m-%d %H:%M}")
        return 0
    # Ctrl-C or kill: the trainers (in sessions of their own, so a terminal's Ctrl-C does not
    # reach them) are asked to checkpoint and waited for, and their sessions are recorded
    previous = {s: signal.signal(s, _raise_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        _drive(jobs, deadline, args)
    except _Stop as stop:
        for s in previous:  # a second signal while the trainers save must not cut the wait short
            signal.signal(s, signal.SIG_IGN)
        live = [j for j in jobs if j.proc is not None]
        print(f"[{_now()}] {signal.Signals(stop.signum).name}: stopping {len(live)} training(s) "
              "at their next checkpoint", flush=True)
        for j in live:
            j.stop(stop.signum)
        while live:
            time.sleep(0.2)
            live = [j for j in live if not j.poll()]
        return 128 + stop.signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0


class _Stop(Exception):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_stop(signum, frame):
    raise _Stop(signum)


def parse_deadline(text: str, now: dt.datetime) -> float:
    """The timestamp of the next wall-clock time ``HH:MM`` after ``now``: ``00:30`` given at
    22:00 is tomorrow's, so a deadline past midnight does not cut every budget to nothing."""
    try:
        hh, mm = (int(x) for x in text.split(":"))
        deadline = now.replace(hour=hh, minute=mm, second=0, microsecond=0)
    except ValueError:
        raise SystemExit(f"--deadline: expected a wall-clock time HH:MM such as 00:30, got {text!r}") from None
    if deadline <= now:
        deadline += dt.timedelta(days=1)
    return deadline.timestamp()


def _drive(jobs: List[Job], deadline: Optional[float], args) -> None:
    """Keep ``args.jobs`` sessions running until every job has spent its budget, or has been
    skipped (no time before the deadline; an earlier curriculum stage that stopped short)."""
    pending = [j for j in jobs if not j.done()]
    running: List[Job] = []
    while pending or running:
        for j in [j for j in pending if j.blocked()]:
            pending.remove(j)
            a = j.after
            why = (f"rc {a.last_rc}, see {os.path.join(a.path, 'train.log')}" if a.last_rc not in (None, 0)
                   else "--deadline" if deadline is not None else f"see {os.path.join(a.path, 'train.log')}")
            print(f"[{_now()}] skip  {_label(j)}: not started; its earlier stage {_label(a)} stopped "
                  f"{a.planned_s - trained_wall_time(a.path):.0f}s short of its {a.planned_s:.0f}s "
                  f"budget ({why}); the same command again finishes that stage first", flush=True)
        while len(running) < args.jobs:
            ready = [j for j in pending if not j.waiting()]
            if not ready:
                break
            j = ready[0]
            pending.remove(j)
            j.cap_to(deadline)
            if j.done():
                print(f"[{_now()}] skip  {_label(j)}: no time "
                      f"left before --deadline {args.deadline}", flush=True)
                continue
            j.start()
            running.append(j)
        time.sleep(2)
        for j in list(running):
            if j.poll():
                running.remove(j)
                if not j.done():
                    pending.insert(0, j)


# ---------------------------------------------------------------------------- evaluation
def cmd_eval(args) -> int:
    e = EXPERIMENTS[args.experiment]
    root = os.path.join(RUNS, args.experiment)
    if not os.path.isdir(root):
        raise SystemExit(f"eval: no runs in {root}")
    media_done = False
    for name in sorted(os.listdir(root)):
        path = os.path.join(root, name)
        if not os.path.isfile(os.path.join(path, "checkpoint.pt")):
            continue
        if args.runs and name not in args.runs:
            continue
        if os.path.isfile(os.path.join(path, "eval.json")) and not args.force:
            continue
        # the heatmap and GIF of one MAGIC run per experiment (the first seed found)
        media = name.startswith("magic_") and not media_done
        t0 = time.time()
        rc = _evaluate(path, args.episodes or e.eval_episodes, media)
        media_done = media_done or (media and rc == 0)
        print(f"[{_now()}] eval {args.experiment}/{name}: rc {rc}, {time.time() - t0:.0f}s", flush=True)
    return 0


def _evaluate(path: str, episodes: int, media: bool) -> int:
    """``magicgnn eval``'s procedure on one run, in this process (one torch start-up for all),
    its output in ``RUN/eval.log``; 0, or 1 where it failed (the error is in the log)."""
    import contextlib
    import traceback

    from magicgnn.runs import evaluate_run

    with open(os.path.join(path, "eval.log"), "w") as log:
        log.write(f"# evaluate_run({path!r}, episodes={episodes}, num_envs=100, media={media})\n")
        log.flush()
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            try:
                evaluate_run(path, episodes=episodes, num_envs=100, media=media, progress=False)
            except Exception:  # one broken run must not stop the others
                traceback.print_exc()
                return 1
    return 0


def cmd_list(args) -> int:
    for name, e in EXPERIMENTS.items():
        print(f"{name:<16}{e.env:<25}{e.budget_s / 60:>5.0f} min  seeds {list(e.seeds)}  "
              f"methods {', '.join(e.methods)}  ({e.note})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for name in EXPERIMENTS:
        p = sub.add_parser(name, help=EXPERIMENTS[name].note.replace("%", "%%"))
        p.add_argument("--methods", nargs="+")
        p.add_argument("--seeds", nargs="+", type=int)
        p.add_argument("--variant", choices=sorted(VARIANTS), help="training settings (default: the "
                       "experiment's; a curriculum's earlier stage keeps its own)")
        p.add_argument("--budget-min", type=float, help="trainer wall time per run (default: the "
                       "experiment's; a curriculum's earlier stage keeps its own)")
        p.add_argument("--jobs", type=int, default=1, help="concurrent training processes (1 thread each)")
        p.add_argument("--deadline", metavar="HH:MM", help="cut budgets so that every session "
                       "ends before this wall-clock time (the next one: 00:30 given at 22:00 is tomorrow)")
        p.add_argument("--dry-run", action="store_true")
        p.set_defaults(func=cmd_train, experiment=name)
    p = sub.add_parser("eval", help="magicgnn eval on every run of an experiment without eval.json")
    p.add_argument("experiment", choices=sorted(EXPERIMENTS))
    p.add_argument("--episodes", type=int)
    p.add_argument("--force", action="store_true")
    p.add_argument("--runs", nargs="+", metavar="NAME", help="only these run folders (e.g. magic_a2c_seed0)")
    p.set_defaults(func=cmd_eval)
    p = sub.add_parser("list", help="the experiments")
    p.set_defaults(func=cmd_list)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
