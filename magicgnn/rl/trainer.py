"""The synchronous policy-gradient trainer (MAGIC §4.4, Algorithm 1) over batched environments.

Each update: (1) rollout — every process steps its ``num_envs / W`` environments
``rollout_steps`` times (:class:`~magicgnn.rl.rollout.Collector`); (2) advantages — Monte-Carlo
returns (or GAE) per agent within each episode; (3) update — the loss of
:mod:`magicgnn.rl.losses` summed over alive agent-steps and divided by the update's env steps
over all processes, gradients summed over processes, one optimiser step (PPO: several).

The trainer only uses the env contract (``magicgnn.envs.base``) and the policy interface
(``magicgnn.policies.base``), and writes where it is told: a log folder (``metrics.csv``,
``tb/``) and a checkpoint file. Run folders (their lock, checks and ``run.json``) are
:mod:`magicgnn.runs`' business; :func:`magicgnn.runs.train_run` builds the env and policy by name
and is what the command line, the examples and ``torchrun`` call.

Resume. A checkpoint holds the model, optimiser, counters, the config, and per process the
torch / numpy / Python RNG states and the action generator. An env's in-progress episodes are
not part of the contract, so every checkpoint ends the running episodes: right after saving, the
envs are reset — with ``env.reset()`` continuing the env's own RNG if the env offers the optional
pair ``get_rng_state()`` / ``set_rng_state(state)`` (saved in the checkpoint, restored on
resume), else with ``env.reset(seed)`` for a seed derived from the seed, rank and update count.
The uninterrupted run and the resumed one do the same at that update, so they match exactly.
"""
from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
import warnings
from typing import Optional

import numpy as np
import torch

from ..policies.base import CommPolicy
from . import losses as L
from ..nn.comm_budget import CommBudget, alive_pairs
from .checkpoint import (CHECKPOINT, from_safe, load_checkpoint, load_weights, rng_states,
                         save_checkpoint, set_rng_states, to_safe)
from .config import TrainConfig
from .distributed import DistContext
from .logger import Logger
from .rollout import Collector, replay, replay_needs_noise, score_bin_centers
from . import teachers
from .value_norm import ValueNormalizer
from ._aliases import deprecated_getattr


def rank_seed(seed: int, rank: int) -> int:
    return int(seed) + 1000 * int(rank)


def restart_seed(seed: int, rank: int, update: int) -> int:
    """Seed of the env reset after the checkpoint at ``update`` (envs without an RNG API)."""
    return (rank_seed(seed, rank) * 1_000_003 + 7919 * int(update)) % (2**31 - 1)


class Trainer:
    """Args:
        env: batched environment of this process (``num_envs / world_size`` copies).
        policy: the ``CommPolicy`` to train (identical initial parameters on every process).
        config: :class:`TrainConfig`.
        log_dir: folder of ``metrics.csv`` and ``tb/`` (``None``: no logs).
        dist_ctx: :class:`DistContext` (default: single process).
        description: the run as a JSON-able dict (``RunSpec.to_dict()``: ``env``,
            ``env_options``, ``policy``, ``policy_options``, ...), stored in checkpoints and
            checked against the weights on resume.
        checkpoint: the checkpoint file to save to and resume from (default:
            ``LOG_DIR/checkpoint.pt`` with a ``log_dir``, else no checkpoints).
        run_dir, run_spec: deprecated names of ``log_dir`` and ``description``.

    Nothing checks or locks the folder here: :func:`magicgnn.runs.train` does that first.
    """

    def __init__(self, env, policy: CommPolicy, config: TrainConfig, log_dir: Optional[str] = None,
                 dist_ctx: Optional[DistContext] = None, description: Optional[dict] = None, *,
                 checkpoint: Optional[str] = None, run_dir: Optional[str] = None,
                 run_spec: Optional[dict] = None):
        log_dir, description = _renamed(log_dir, run_dir, description, run_spec)
        self.ctx = dist_ctx or DistContext()
        per_process, rest = divmod(config.num_envs, self.ctx.world_size)
        if rest or env.num_envs != per_process:
            raise ValueError(f"env: expected config.num_envs / world size = {config.num_envs} / "
                             f"{self.ctx.world_size} environments per process (num_envs a "
                             f"multiple of the world size), got {env.num_envs}")
        self.env, self.policy, self.cfg = env, policy, config
        self.log_dir = log_dir
        self.checkpoint = checkpoint or (os.path.join(log_dir, CHECKPOINT) if log_dir else None)
        self.description = dict(description or {})
        self.device = torch.device(config.device)
        self.policy.to(self.device)
        self.ctx.broadcast_module(self.policy)
        self.seed = rank_seed(config.seed, self.ctx.rank)
        self.optimizer = self._make_optimizer()
        self.value_norm = ValueNormalizer(config.value_norm_beta) if config.value_norm else None
        self._target_checked = False  # _check_target_reachable has run (once per Trainer)
        self.budget = CommBudget(config.comm_cost, config.target_density, config.comm_cost_lr,
                                 config.density_control)
        self.budget.attach(self.policy)
        self.collector = Collector(env, policy, action_seed=self.seed + 17, device=self.device)
        # the offset control solves its step on the batch's edge scores
        self.collector.score_histogram = self.budget.holds_offset
        # a teacher labels every step (magicgnn.rl.teachers): built by name, so a resumed run
        # rebuilds it (or stops with teachers.make's one-line error)
        self.collector.teacher = teachers.make(config.teacher) if config.teacher else None
        self.update = 0
        self.global_step = 0
        self.wall_time = 0.0
        self.episodes = 0
        self.last_metrics: dict = {}
        self._stop = False
        self._signals = 0
        self._logger: Optional[Logger] = None
        self._resumed_log: Optional[str] = None  # the CSV text of the checkpoint resumed from

    # ------------------------------------------------------------------ set-up / state
    def _make_optimizer(self):
        c = self.cfg
        params = [p for p in self.policy.parameters() if p.requires_grad]
        if c.optimizer == "rmsprop":
            return torch.optim.RMSprop(params, lr=c.lr, alpha=c.rmsprop_alpha, eps=c.eps)
        return torch.optim.Adam(params, lr=c.lr, eps=c.eps)

    def _seed_everything(self):
        torch.manual_seed(self.seed)
        np.random.seed(self.seed % (2**32))
        import random

        random.seed(self.seed)
        if self.cfg.deterministic:
            torch.use_deterministic_algorithms(True, warn_only=True)
        if self.cfg.torch_threads:
            torch.set_num_threads(self.cfg.torch_threads)

    @property
    def _env_rng_api(self) -> bool:
        return callable(getattr(self.env, "get_rng_state", None)) and callable(getattr(self.env, "set_rng_state", None))

    def _rank_state(self) -> dict:
        s = {"rng": rng_states(), "action_generator": self.collector.generator.get_state()}
        if self._env_rng_api:
            s["env_rng"] = to_safe(self.env.get_rng_state())
        return s

    def _restart_episodes(self):
        """End the running episodes after a checkpoint (see the module docstring)."""
        if self._env_rng_api:
            self.collector.reset(seed=None)
        else:
            self.collector.reset(seed=restart_seed(self.cfg.seed, self.ctx.rank, self.update))

    def save(self, path: Optional[str] = None) -> None:
        ranks = self.ctx.all_gather_object(self._rank_state())
        if self.ctx.is_main:
            payload = {
                "format": 1, "update": self.update, "global_step": self.global_step,
                "wall_time": self.wall_time, "episodes": self.episodes,
                "world_size": self.ctx.world_size, "config": self.cfg.to_dict(),
                "run_spec": json.loads(json.dumps(self.description)),
                "model": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
                "value_norm": self.value_norm.state_dict() if self.value_norm is not None else None,
                "comm_budget": self.budget.state_dict(),
                "ranks": ranks,
                # the metrics logged so far: a lost or torn metrics.csv is rebuilt on resume
                "log_csv": self._logger.csv_text() if self._logger is not None else self._resumed_log,
            }
            save_checkpoint(path or self.checkpoint, payload)
        self.ctx.barrier()

    def load(self, path: str) -> None:
        ck = load_checkpoint(path)
        if ck["world_size"] != self.ctx.world_size:
            raise ValueError(f"resume: the checkpoint was written by {ck['world_size']} processes, "
                             f"this run has {self.ctx.world_size}")
        load_weights(self.policy, ck["model"], path, ck, self.description)
        self.optimizer.load_state_dict(ck["optimizer"])
        if self.value_norm is not None:
            if ck.get("value_norm") is None:
                raise ValueError("resume: the checkpoint has no value_norm statistics, the config "
                                 "asks for value_norm")
            self.value_norm.load_state_dict(ck["value_norm"])
        if ck.get("comm_budget") is not None:
            self.budget.load_state_dict(ck["comm_budget"])
        self.update, self.global_step = int(ck["update"]), int(ck["global_step"])
        self.wall_time, self.episodes = float(ck["wall_time"]), int(ck["episodes"])
        self._resumed_log = ck.get("log_csv")
        mine = ck["ranks"][self.ctx.rank]
        set_rng_states(mine["rng"])
        self.collector.generator.set_state(mine["action_generator"])
        if "env_rng" in mine and self._env_rng_api:
            self.env.set_rng_state(from_safe(mine["env_rng"]))
            self.collector.reset(seed=None)
        else:
            self.collector.reset(seed=restart_seed(self.cfg.seed, self.ctx.rank, self.update))

    # ------------------------------------------------------------------ one update
    def _advantages(self, batch):
        c = self.cfg
        with torch.no_grad():
            values = batch.value.detach()
            next_value = batch.next_value
            if self.value_norm is not None:  # the head predicts normalised returns
                values = self.value_norm.denormalize(values)
                next_value = self.value_norm.denormalize(next_value)
            next_value = next_value * batch.next_alive.to(values.dtype)
            if not c.bootstrap_rollout_end:
                next_value = torch.zeros_like(next_value)
            if c.gae_lambda is None:
                returns = L.discounted_returns(batch.rewards, batch.dones, next_value, c.gamma,
                                               arrived=batch.arrived)
                if c.team_return:
                    returns = L.team_mean(returns, batch.alive)
                adv = returns - values
            else:
                adv = L.gae_advantages(batch.rewards, values, batch.dones, batch.alive,
                                       next_value, batch.next_alive, c.gamma, c.gae_lambda,
                                       arrived=batch.arrived)
                if c.team_return:
                    adv = L.team_mean(adv, batch.alive)
                returns = adv + values
            # the policy gradient counts the student's own choices only (DAgger): the steps the
            # teacher took teach through the cloning term
            by_teacher = batch.by_teacher
            if c.normalize_advantage:
                adv = L.masked_normalize(adv, batch.alive if by_teacher is None
                                         else batch.alive & ~by_teacher)
            if by_teacher is not None:
                adv = adv.masked_fill(by_teacher, 0.0)
            if self.value_norm is not None:  # targets in the head's units, with this batch folded in
                self.value_norm.update(returns, batch.alive, self.ctx.all_reduce_sum)
                returns = self.value_norm.normalize(returns)
        return adv, returns

    def _normalizer(self, alive, env_steps: int) -> float:
        """The loss divisor over all processes: env steps (the paper's t_max) or alive
        agent-steps of the (mini)batch."""
        if self.cfg.loss_normalizer == "env_steps":
            n = torch.tensor([float(env_steps)])
        else:
            n = alive.sum().to(torch.float32).reshape(1).cpu()
        return max(float(self.ctx.all_reduce_sum(n).item()), 1.0)

    def _minibatches(self, num_envs: int, epoch: int) -> list:
        """The environment rows of each minibatch of one PPO pass: a random split, drawn from a
        generator seeded by (seed, rank, update, epoch), so a resumed run draws the same."""
        M = self.cfg.num_minibatches
        if M == 1:
            return [None]  # the whole batch (replayed with the RNG state of the collection)
        g = torch.Generator().manual_seed(
            (self.seed * 1_000_003 + 7919 * self.update + 104_729 * epoch) % (2**63 - 1))
        perm = torch.randperm(num_envs, generator=g)
        return [rows.to(self.device) for rows in torch.tensor_split(perm, M)]

    def _comm_cost(self, prob_sum, alive):
        """The communication budget's loss term (``None`` without a budget): lambda times the
        expected density of this (mini)batch over all processes (:mod:`.comm_budget`)."""
        if not self.budget.active:
            return None
        pairs = self.ctx.all_reduce_sum(alive_pairs(alive).reshape(1).cpu())
        return self.budget.cost(prob_sum, float(pairs.item()), type(self.policy).__name__)

    def _cloning_loss(self, teacher_log_prob, alive, coef: float):
        """Behaviour cloning, ``coef * mean(-log pi(a_teacher | o))`` over the alive agent-steps
        of this (mini)batch on all processes; ``None`` without a teacher or at weight 0."""
        if teacher_log_prob is None or coef <= 0.0:
            return None
        m = alive.to(teacher_log_prob.dtype)
        n = self.ctx.all_reduce_sum(m.sum().detach().reshape(1).cpu())
        return -coef * (teacher_log_prob * m).sum() / max(float(n.item()), 1.0)

    def _teacher_metrics(self, batch, bc_coef: float, beta: float) -> dict:
        """``teacher/``: the student's greedy agreement with the teacher, the share of
        agent-steps the teacher executed and the cloning loss at collection, over alive
        agent-steps of all processes, and this update's weights."""
        if batch.teacher_actions is None:
            return {}
        with torch.no_grad():
            alive = batch.alive
            m = alive.to(torch.float64)
            sums = torch.stack([m.sum(), (batch.teacher_agree & alive).to(torch.float64).sum(),
                                (batch.by_teacher & alive).to(torch.float64).sum(),
                                -(batch.teacher_log_prob.detach().double() * m).sum()]).cpu()
        n, agree, executed, ce = self.ctx.all_reduce_sum(sums).tolist()
        n = max(n, 1.0)
        return {"teacher/agreement": agree / n, "teacher/executed": executed / n,
                "teacher/bc_loss": ce / n, "teacher/bc_coef": bc_coef, "teacher/beta": beta}

    def _step_optimizer(self, loss) -> tuple[float, float, float]:
        """Backward, all-reduce, clip, step. Returns (backward s, optimizer s, grad norm)."""
        t0 = time.perf_counter()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t1 = time.perf_counter()
        params = [p for p in self.policy.parameters() if p.requires_grad]
        self.ctx.all_reduce_grads(params)
        grads = [p.grad for p in params if p.grad is not None]
        if self.cfg.max_grad_norm is not None:
            norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)
        else:
            norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])) if grads else torch.zeros(())
        self.optimizer.step()
        return t1 - t0, time.perf_counter() - t1, float(norm)

    def _ppo_epochs(self, batch, adv, returns, entropy_coef, bc_coef: float = 0.0):
        """PPO / MAPPO: ``ppo_epochs`` passes, each over ``num_minibatches`` minibatches of
        environments (whole rollouts), one optimiser step per minibatch. Returns the last
        minibatch's loss terms and the grad norm, and the times (replay, backward, optimiser)."""
        c = self.cfg
        old_lp, old_v = batch.log_prob.detach(), batch.value.detach()
        clone = batch.teacher_actions is not None and bc_coef > 0.0
        t_fwd = t_bwd = t_opt = 0.0
        for epoch in range(c.ppo_epochs):
            for rows in self._minibatches(batch.alive.shape[1], epoch):
                pick = (lambda x: x) if rows is None else (lambda x: x.index_select(1, rows))
                t0 = time.perf_counter()
                lp, ent, val, floor, prob_sum, *label_lp = replay(
                    self.policy, batch, c.tbptt, envs=rows, edge_probs=True, teacher=clone)
                alive = pick(batch.alive)
                norm = self._normalizer(alive, alive.shape[0] * alive.shape[1])
                terms = L.policy_gradient_loss(
                    lp, val, ent, pick(adv), pick(returns), alive, norm, c.value_coef,
                    entropy_coef, old_log_prob=pick(old_lp), clip=c.ppo_clip,
                    floor_penalty=floor, floor_coef=c.min_action_prob_coef,
                    old_value=pick(old_v) if c.value_clip is not None else None,
                    value_clip=c.value_clip)
                cost = self._comm_cost(prob_sum, alive)
                bc = self._cloning_loss(label_lp[0] if clone else None, alive, bc_coef)
                t_fwd += time.perf_counter() - t0
                b, o, gnorm = self._step_optimizer(_with_terms(terms.loss, cost, bc))
                t_bwd += b
                t_opt += o
        return terms, cost, gnorm, (t_fwd, t_bwd, t_opt)

    def train_one_update(self) -> dict:
        """One update: collect, advantages, gradient step(s); returns the metrics row."""
        c = self.cfg
        t_start = time.perf_counter()
        self.policy.train()
        replayed = c.algo in ("ppo", "mappo")  # collected without gradient, re-evaluated per step
        self.collector.min_prob = c.min_action_prob_at(self.global_step)
        entropy_coef = c.entropy_coef_at(self.global_step)
        if c.lr_decay_steps is not None:  # from global_step, so a resumed run continues the schedule
            for group in self.optimizer.param_groups:
                group["lr"] = c.lr_at(self.global_step)
        bc_coef = c.bc_coef_at(self.global_step)
        beta = self.collector.teacher_beta = c.dagger_beta_at(self.global_step)
        record = replayed and replay_needs_noise(self.policy, minibatches=c.num_minibatches > 1)
        batch = self.collector.collect(c.rollout_steps, c.tbptt, grad=not replayed,
                                       record_noise=record)
        adv, returns = self._advantages(batch)
        if not replayed:
            norm = self._normalizer(batch.alive, batch.env_steps)
            terms = L.policy_gradient_loss(batch.log_prob, batch.value, batch.entropy, adv, returns,
                                           batch.alive, norm, c.value_coef, entropy_coef,
                                           floor_penalty=batch.floor_penalty,
                                           floor_coef=c.min_action_prob_coef)
            cost = self._comm_cost(batch.edge_prob_sum, batch.alive)
            bc = self._cloning_loss(batch.teacher_log_prob, batch.alive, bc_coef)
            t_bwd, t_opt, gnorm = self._step_optimizer(_with_terms(terms.loss, cost, bc))
            t_fwd_extra = 0.0
        else:
            terms, cost, gnorm, (t_fwd_extra, t_bwd, t_opt) = self._ppo_epochs(
                batch, adv, returns, entropy_coef, bc_coef)
        taught = self._teacher_metrics(batch, bc_coef, beta)
        if batch.edge_prob_sum is not None:
            batch.edge_prob_sum = batch.edge_prob_sum.detach()
        del batch.log_prob, batch.value, batch.entropy, batch.floor_penalty  # free the graph now
        batch.teacher_log_prob = None
        batch.noise = batch.noise_rows = None
        dt = time.perf_counter() - t_start
        self.update += 1
        self.global_step += c.steps_per_update
        self.wall_time += dt
        lam = self.budget.lam  # the lambda this update used (logged), before its dual step
        self.last_metrics = self._metrics(batch, terms, gnorm, entropy_coef, dt,
                                          (t_fwd_extra, t_bwd, t_opt), cost, lam)
        self.last_metrics.update(taught)
        hist = batch.edge_score_hist
        if hist is not None:  # all processes' scores: every process takes the same step
            hist = self.ctx.all_reduce_sum(hist.reshape(-1).cpu())
            self._check_target_reachable(batch)
        self.budget.update(self.last_metrics.get("comm/expected_density", math.nan), self.policy,
                           hist, score_bin_centers())
        return self.last_metrics

    def _check_target_reachable(self, batch) -> None:
        """Warn once when the offset's ``target_density`` (over all alive pairs) is at or above
        what the candidate graph allows (its edges' share of the alive pairs): pairs off the
        candidates have p = 0 whatever the offset, which then runs to its bound."""
        if self._target_checked or batch.candidate_edges is None:
            return
        self._target_checked = True
        share = float(batch.candidate_edges) / max(float(batch.graph_pairs), 1.0)
        if self.cfg.target_density is not None and self.cfg.target_density >= share:
            warnings.warn(f"target_density {self.cfg.target_density:g} is at or above the candidate "
                          f"graph's share of the alive pairs ({share:.3g}): the edge offset cannot "
                          f"reach it (pairs off the candidates never send); set target_density "
                          f"below {share:.3g}", RuntimeWarning, stacklevel=2)

    def _metrics(self, batch, terms, gnorm, entropy_coef, dt, times, cost=None, lam=0.0) -> dict:
        """The metrics row of an update; episode and graph statistics summed over processes."""
        c = self.cfg
        t_fwd_extra, t_bwd, t_opt = times
        ep = torch.tensor([len(batch.episode_success), sum(batch.episode_success),
                           sum(batch.episode_length), sum(batch.episode_return)], dtype=torch.float64)
        R = batch.graph_edges.numel()
        has_probs = batch.edge_prob_sum is not None
        comm = [batch.graph_edges.cpu().double(), batch.graph_pairs.cpu().double().reshape(1)]
        if has_probs:
            comm += [batch.edge_prob_sum.detach().cpu().double(), batch.edge_undecided.cpu().double()]
        has_candidates = batch.candidate_edges is not None
        if has_candidates:
            comm.append(batch.candidate_edges.cpu().double().reshape(1))
        stats = torch.cat([ep, *comm])
        self.ctx.all_reduce_sum(stats)
        n_ep = int(stats[0].item())
        self.episodes += n_ep
        nan = math.nan
        m = {
            "update": self.update, "global_step": self.global_step, "wall_time": self.wall_time,
            "charts/episodes": n_ep,
            "charts/success": stats[1].item() / n_ep if n_ep else nan,
            "charts/steps_taken": stats[2].item() / n_ep if n_ep else nan,
            "charts/episodic_return": stats[3].item() / n_ep if n_ep else nan,
            "losses/policy_loss": float(terms.policy_loss), "losses/value_loss": float(terms.value_loss),
            "losses/entropy": float(terms.entropy), "losses/loss": float(terms.loss.detach()),
            "losses/grad_norm": gnorm,
            "perf/env_steps_per_s": c.steps_per_update / dt,
            "perf/time_env": batch.time_env, "perf/time_forward": batch.time_forward + t_fwd_extra,
            "perf/time_backward": t_bwd, "perf/time_optimizer": t_opt, "perf/time_update": dt,
        }
        if c.entropy_coef_decay_steps is not None:
            m["charts/entropy_coef"] = entropy_coef
        if c.lr_decay_steps is not None:
            m["charts/lr"] = self.optimizer.param_groups[0]["lr"]
        if c.min_action_prob > 0:
            m["charts/min_action_prob"] = batch.min_prob
            m["losses/prob_floor"] = float(terms.floor_penalty) if terms.floor_penalty is not None else 0.0
        if terms.approx_kl is not None:
            m["losses/approx_kl"] = float(terms.approx_kl)
            m["losses/clip_fraction"] = float(terms.clip_fraction)
        if self.value_norm is not None:
            m["charts/value_norm_mean"], m["charts/value_norm_std"] = self.value_norm.mean_std()
        m.update(self._comm_metrics(stats, R, has_probs, has_candidates, cost, lam))
        return m

    def _comm_metrics(self, stats, R: int, has_probs: bool, has_candidates: bool, cost,
                      lam: float) -> dict:
        """The ``comm/`` part of the metrics row, from the summed statistics of
        :meth:`_metrics` (4 episode sums, then edges per round, pairs, edge probabilities and
        undecided shares per round, candidate edges)."""
        m, nan = {}, math.nan
        pairs = stats[4 + R].item() if R else 0.0
        for r in range(R):
            m[f"comm/density_round{r}"] = stats[4 + r].item() / pairs if pairs else nan
        if has_probs and R:
            probs, undecided = stats[5 + R:5 + 2 * R], stats[5 + 2 * R:5 + 3 * R]
            for r in range(R):  # the mean edge probability (expected density) and how undecided
                m[f"comm/edge_prob_round{r}"] = probs[r].item() / pairs if pairs else nan
                m[f"comm/undecided_round{r}"] = undecided[r].item() / pairs if pairs else nan
            m["comm/expected_density"] = probs.sum().item() / (R * pairs) if pairs else nan
        if has_candidates and R:  # the density over the candidate edges (last entry of stats)
            cand = stats[-1].item()
            for r in range(R):
                m[f"comm/density_candidates_round{r}"] = stats[4 + r].item() / cand if cand else nan
        if self.budget.active:
            m["comm/lambda"] = lam
            m["losses/comm_cost"] = float(cost.detach()) if cost is not None else nan
        if self.budget.holds_offset:
            m["comm/edge_offset"] = self.budget.offset(self.policy)  # the offset this update used
        return m

    # ------------------------------------------------------------------ the loop
    def _on_signal(self, signum, frame):
        self._signals += 1
        self._stop = True
        if self._signals > 1:  # a second Ctrl-C: stop now, without saving
            raise KeyboardInterrupt

    def train(self, resume: bool = False, force: Optional[bool] = None) -> dict:
        """Run until ``config.total_steps`` (or ``time_limit_s``, or a signal); returns the last
        metrics plus ``interrupted`` (stopped by SIGINT / SIGTERM) and ``stopped_by``
        (``"signal"``, ``"time_limit"`` or ``None`` for a finished run).

        ``resume``: continue from the checkpoint file. ``force`` is deprecated and does nothing:
        replacing a run in a folder is :func:`magicgnn.runs.run_folder`'s."""
        if force is not None:
            warnings.warn("Trainer.train(force=...) is deprecated and goes in the next release (it "
                          "does nothing); prepare the "
                          "run folder with magicgnn.runs.run_folder(run_dir, force=True)",
                          DeprecationWarning, stacklevel=2)
        self._start(resume)
        if self.log_dir and self.ctx.is_main:
            self._logger = Logger(self.log_dir, tensorboard=self.cfg.tensorboard,
                                  resume_update=self.update if resume else None,
                                  checkpoint_log=self._resumed_log if resume else None)
        old_handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old_handlers[sig] = signal.signal(sig, self._on_signal)
        bar = None
        if self.cfg.progress and self.ctx.is_main:
            from tqdm.auto import tqdm

            bar = tqdm(total=self.cfg.num_updates, initial=self.update, unit="upd", dynamic_ncols=True)
        try:
            interrupted, stopped_by = self._loop(bar)
        finally:
            if bar is not None:
                bar.close()
            if self._logger is not None:
                self._logger.close()
                self._logger = None
            for sig, h in old_handlers.items():
                signal.signal(sig, h)
        return {**self.last_metrics, "interrupted": interrupted, "stopped_by": stopped_by}

    def _start(self, resume: bool) -> None:
        """Seed, then load the checkpoint (``resume``) or start the first episodes."""
        self._seed_everything()
        if not resume:
            self.collector.reset(seed=self.seed)
            return
        if self.checkpoint is None or not os.path.isfile(self.checkpoint):
            raise FileNotFoundError(f"resume: no checkpoint {self.checkpoint!r}")
        self.load(self.checkpoint)
        if self.ctx.is_main:
            where = self.log_dir or os.path.dirname(self.checkpoint)
            print(f"resuming from update {self.update} ({self.global_step:,} env steps) of "
                  f"{self.cfg.num_updates} in {where}", flush=True)

    def _loop(self, bar) -> tuple:
        """The updates, each logged and (when due) checkpointed; returns ``(interrupted,
        stopped_by)``."""
        c = self.cfg
        over_time = lambda: c.time_limit_s is not None and self.wall_time >= c.time_limit_s
        while self.update < c.num_updates:
            if self.ctx.any(over_time()):
                return False, "time_limit"
            m = self.train_one_update()
            if self._logger and (self.update % c.log_every == 0 or self.update == c.num_updates):
                self._logger.log(m)
            if bar is not None:
                bar.set_postfix(success=f"{m['charts/success']:.2f}",
                                steps=f"{m['charts/steps_taken']:.1f}",
                                sps=f"{m['perf/env_steps_per_s']:.0f}", refresh=False)
                bar.update(1)
            stop = self.ctx.any(self._stop)
            timeout = self.ctx.any(over_time())
            last = self.update == c.num_updates
            due = c.checkpoint_every and self.update % c.checkpoint_every == 0
            if self.checkpoint and (stop or timeout or last or due):
                self.save()
                self._restart_episodes()
            if stop:
                return not last, "signal"
            if timeout:
                return False, "time_limit" if not last else None
        return False, None


def _with_terms(loss, *terms):
    """``loss`` plus the extra loss terms that are not ``None`` (budget, cloning)."""
    for t in terms:
        if t is not None:
            loss = loss + t
    return loss


def _renamed(log_dir, run_dir, description, run_spec):
    """``log_dir`` and ``description``, also when given by their deprecated names."""
    for old, new, value, given in (("run_dir", "log_dir", run_dir, log_dir),
                                   ("run_spec", "description", run_spec, description)):
        if value is None:
            continue
        warnings.warn(f"Trainer({old}=...) is deprecated and goes in the next release; use "
                      f"Trainer({new}=...)", DeprecationWarning, stacklevel=3)
        if given is not None:
            raise ValueError(f"Trainer: {old} and {new} name the same thing; give {new} only")
    return (run_dir if log_dir is None else log_dir,
            run_spec if description is None else description)


# train_run builds a run by name from a RunSpec: magicgnn.runs
__getattr__ = deprecated_getattr(__name__, {"train_run": "magicgnn.runs.launch:train_run"})
