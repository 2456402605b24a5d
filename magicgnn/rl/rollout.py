"""Batched on-policy collection over a ``MultiAgentVectorEnv`` with truncated BPTT.

One call of :meth:`Collector.collect` steps the B environments of this process ``T`` times in
lockstep (``T x B`` env steps). Episodes end at different times: the env resets a finished row
inside the step (same-step autoreset), the collector restarts that row's recurrent state and
records ``dones[t, b]`` so that returns stop there. Agents come and go inside an episode too (a
car leaves the junction, a new one takes its slot, maybe in the same step): the env reports the
slots a new agent entered (``info["arrived"]``), the collector restarts those slots' state from
``policy.initial_state`` and records ``arrived[t, b, i]``, so that an agent's return, advantage
and bootstrap never reach into the next agent's rewards (:mod:`magicgnn.rl.losses`). Episodes
still running at the end of a batch continue in the next one; ``next_value`` (V of the next
observation) bootstraps them.

With ``grad=True`` the policy runs with autograd on, so the batch's ``log_prob`` / ``value`` /
``entropy`` carry the graph for one backward pass (the paper's single gradient per batch), and
the recurrent state is detached every ``tbptt`` steps. With ``grad=False`` (PPO) the batch stores
what :func:`replay` needs to re-evaluate the same steps later with gradient: observations, the
initial recurrent state, and the torch RNG state, so that stochastic parts of the policy
(Gumbel noise of a learned scheduler) draw the same noise again. With ``record_noise=True`` it
also records every Gumbel draw (:class:`magicgnn.nn.noise_tape.NoiseTape`), so that a minibatch
of environments can be replayed alone (``replay(..., envs=rows)``) with its rows of that noise,
and a ``splits_readout`` policy's communication and heads can be replayed for all steps at once
(:class:`magicgnn.policies.base.CommPolicy`).

Actions are sampled with the collector's own ``torch.Generator`` (seeded), so the global torch
RNG is consumed by the policy's forward passes only.
"""
from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch
from torch import Tensor

from ..nn.candidate_graphs import per_env_sums, to_dense
from ..nn.comm_budget import alive_pairs
from ..nn.masks import pair_mask
from ..nn.noise_tape import NoiseTape, select_rows
from ..policies.base import CommPolicy, PolicyOutput, State
from ..policies.encoders import input_sequence
from .teachers import teacher_actions


def env_arrivals(info: dict) -> np.ndarray:
    """``info["arrived"]`` of an env step as a bool array [B, N], with a clear error for an env
    that does not report it (``magicgnn.envs.base``: required, so that credit never leaks from
    one agent to the next one in its slot)."""
    if "arrived" not in info:
        raise ValueError("env: step()'s info lacks 'arrived' (bool [B, N], the slots a new agent "
                         "entered in the step; see magicgnn.envs.base). An env whose agents never "
                         "change reports np.zeros((num_envs, num_agents), bool)")
    return np.asarray(info["arrived"], dtype=bool)


def restart_mask(done: np.ndarray, arrived: np.ndarray) -> Optional[np.ndarray]:
    """Agent slots [B, N] whose recurrent state restarts after a step: every slot of a finished
    environment (``done`` [B]) and every slot a new agent entered (``arrived`` [B, N]); ``None``
    where there is none (most steps of most envs), so the caller can skip the no-op."""
    if not (done.any() or arrived.any()):
        return None
    return arrived | done[:, None]


def restart_state(policy: CommPolicy, state: State, restart: Optional[np.ndarray], device="cpu") -> State:
    """``state`` with the slots of ``restart`` (from ``restart_mask``; ``None``: none)
    started again from ``policy.initial_state``."""
    if restart is None:
        return state
    return policy.reset_state(state, torch.as_tensor(restart, device=device))


@dataclass
class StepResult:
    actions: Tensor  # [B, N] long
    log_probs: Tensor  # [B, N, A] log pi(. | o) of every env action
    log_prob: Tensor  # [B, N] env action + internal decisions
    entropy: Tensor  # [B, N]
    value: Tensor  # [B, N]
    state: State
    graphs: Tensor  # [R, B, N, N], or [R, E] on edge_index
    aux_actions: Optional[Tensor]
    floor_penalty: Optional[Tensor] = None  # [B, N], with min_prob > 0
    edge_probs: Optional[Tensor] = None  # as graphs: P(edge), with gradient (learned graphs)
    candidate_edges: Optional[Tensor] = None  # [B] candidate edges (a policy on a candidate graph)
    edge_index: Optional[Tensor] = None  # [2, E] the candidate graph (PolicyOutput.edge_index)

    def dense_graphs(self, env: Optional[int] = None) -> Tensor:
        """``graphs`` as ``[R, B, N, N]`` (scattered from the candidate edges where there are
        some), or environment ``env``'s alone, ``[R, N, N]``: for figures, not for large teams."""
        B, N = self.actions.shape
        if self.edge_index is None:
            return self.graphs if env is None else self.graphs[:, env]
        if env is None:
            return to_dense(self.graphs, self.edge_index, B, N)
        own = self.edge_index[1] // N == env
        return to_dense(self.graphs[:, own], self.edge_index[:, own] - env * N, 1, N)[:, 0]


def act(policy: CommPolicy, obs: Tensor, state: State, alive: Tensor,
        generator: Optional[torch.Generator] = None, actions: Optional[Tensor] = None,
        aux_actions: Optional[Tensor] = None, greedy: bool = False,
        min_prob: float = 0.0, positions: Optional[Tensor] = None) -> StepResult:
    """One policy step: sample (or take the given / the greedy) actions and their log-probs.

    ``log_prob`` and ``entropy`` include the policy's internal discrete decisions
    (``aux_log_prob`` / ``aux_entropy``) when it has them. With ``min_prob > 0`` the result also
    holds the exploration-floor penalty ``sum_a relu(log min_prob - log pi(a))^2`` per agent
    (``TrainConfig.min_action_prob``). ``positions`` go to a policy that ``uses_positions``.
    """
    extra = {} if positions is None else {"positions": positions}
    return action_terms(policy(obs, state, alive, aux_actions=aux_actions, **extra), generator,
                        actions, greedy, min_prob)


def action_terms(out: PolicyOutput, generator: Optional[torch.Generator] = None,
                 actions: Optional[Tensor] = None, greedy: bool = False,
                 min_prob: float = 0.0) -> StepResult:
    """:func:`act`'s result from the policy's output ``out`` (any leading batch shape)."""
    logp_all = torch.log_softmax(out.logits, dim=-1)  # [B, N, A]
    p_all = logp_all.exp()  # one exp, shared by the sampling and the entropy
    if actions is None:
        if greedy:
            actions = logp_all.argmax(-1)
        else:
            probs = p_all.detach().reshape(-1, logp_all.shape[-1])
            actions = torch.multinomial(probs, 1, generator=generator).view(logp_all.shape[:-1])
    log_prob = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)  # [B, N]
    entropy = -(p_all * logp_all).sum(-1)
    if out.aux_log_prob is not None:
        log_prob = log_prob + out.aux_log_prob
    if out.aux_entropy is not None:
        entropy = entropy + out.aux_entropy
    floor = None
    if min_prob > 0.0:
        floor = torch.relu(math.log(min_prob) - logp_all).square().sum(-1)
    return StepResult(actions, logp_all, log_prob, entropy, out.value, out.state, out.graphs,
                      out.aux_actions, floor, out.edge_probs, out.candidate_edges, out.edge_index)


@dataclass
class Transition:
    """One env step of an :class:`EnvLoop`: what the policy acted on, its step, the env's reply."""

    obs: Tensor  # [B, N, D] the observation acted on
    alive: Tensor  # [B, N] bool
    result: StepResult
    rewards: object  # [B, N] as the env returned them (numpy, or a tensor for torch-native envs)
    done: np.ndarray  # [B] bool: the env's episode ended in this step (terminated or truncated)
    arrived: np.ndarray  # [B, N] bool: ``info["arrived"]``
    info: dict
    positions: Optional[Tensor] = None  # [B, N, 2] acted on (a policy that uses positions)


class EnvLoop:
    """The one env-step loop of the library: reset, act, step, convert, restart.

    The trainer's :class:`Collector`, :func:`magicgnn.rl.evaluate.evaluate`,
    ``record_episode`` and the experiment scripts all step environments through it::

        loop = EnvLoop(env, policy, action_seed=0)
        loop.reset(seed=0)
        for _ in range(T):
            tr = loop.step(greedy=False)      # act on loop.obs / loop.state, then env.step
            ... tr.result.actions, tr.rewards, tr.done, tr.info ...

    After each step the rows whose episode ended and the slots a new agent entered restart
    their recurrent state from ``policy.initial_state`` (``restart_mask``). ``act`` and
    ``step`` may be called apart, to look at the policy's step (or replace its actions) before
    the env moves: ``res = loop.act(); loop.step(res, actions=mine)``.

    A numpy env's arrays become tensors (pinned host copies for a CUDA ``device``). An env that
    sets ``torch_native = True`` gets the sampled actions as a tensor and may return tensors,
    used as they are.
    """

    def __init__(self, env, policy: CommPolicy, action_seed: int = 0, device="cpu"):
        self.env, self.policy = env, policy
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device).manual_seed(int(action_seed))
        self.torch_native = bool(getattr(env, "torch_native", False))
        self.obs: Optional[Tensor] = None
        self.alive: Optional[Tensor] = None
        self.state: Optional[State] = None
        # [B, N, 2] info["positions"], read only for a policy that uses them
        self.positions: Optional[Tensor] = None
        self.uses_positions = bool(getattr(policy, "uses_positions", False))

    def _read(self, info: dict) -> None:
        self.alive = self.to_torch(info["alive"], torch.bool)
        if self.uses_positions:
            if "positions" not in info:
                raise ValueError(f"the policy builds its candidate graph from info['positions'] "
                                 f"[B, N, 2], which {type(self.env).__name__} does not report")
            self.positions = self.to_torch(info["positions"], torch.float32)

    def to_torch(self, array, dtype=None) -> Tensor:
        if isinstance(array, Tensor):  # a torch-native env's output: no round trip through numpy
            return array.to(device=self.device, dtype=dtype)  # (no copy on the same device)
        t = torch.as_tensor(np.asarray(array))
        if dtype is not None:
            t = t.to(dtype)
        if self.device.type == "cuda":  # one pinned host copy, then an asynchronous upload
            return t.pin_memory().to(self.device, non_blocking=True)
        return t

    def reset(self, seed: Optional[int] = None) -> dict:
        """Reset every environment (``env.reset(seed)``) and the recurrent state; returns info."""
        obs, info = self.env.reset(seed=seed)
        self.obs = self.to_torch(obs, torch.float32)
        self._read(info)
        self.state = tuple(s.to(self.device) for s in
                           self.policy.initial_state(self.env.num_envs, self.env.num_agents))
        return info

    def act(self, greedy: bool = False, min_prob: float = 0.0, grad: bool = False) -> StepResult:
        """The policy's step on the current observation and state (:func:`act`)."""
        if self.obs is None:
            raise RuntimeError("EnvLoop: call reset() first")
        with torch.set_grad_enabled(grad):
            return act(self.policy, self.obs, self.state, self.alive, generator=self.generator,
                       greedy=greedy, min_prob=min_prob, positions=self.positions)

    def step(self, result: Optional[StepResult] = None, actions: Optional[Tensor] = None,
             greedy: bool = False, min_prob: float = 0.0, grad: bool = False) -> Transition:
        """Step the envs with ``actions`` (default: ``result.actions``; ``result`` default: a
        fresh :meth:`act`), then move the loop to the next observation and state."""
        if result is None:
            result = self.act(greedy, min_prob, grad)
        a = result.actions if actions is None else actions
        nobs, rew, term, trunc, info = self.env.step(a if self.torch_native else a.cpu().numpy())
        done = np.logical_or(np.asarray(term), np.asarray(trunc))
        arrived = env_arrivals(info)
        tr = Transition(self.obs, self.alive, result, rew, done, arrived, info, self.positions)
        self.state = restart_state(self.policy, result.state, restart_mask(done, arrived), self.device)
        self.obs = self.to_torch(nobs, torch.float32)
        self._read(info)
        return tr


def finished_episodes(info: dict, rows: Optional[np.ndarray] = None):
    """(success, length, return) lists of the episodes that ended in a step (``rows``: only
    those environments, a bool [B] mask)."""
    ep = np.asarray(info["episode_done"], dtype=bool)
    if rows is not None:
        ep = ep & rows
    if not ep.any():
        return [], [], []
    pick = lambda k: np.asarray(info[k])[ep].astype(float).tolist()
    return pick("episode_success"), pick("episode_length"), pick("episode_return")


def graph_edges(graphs: Tensor, alive: Tensor, rows: Optional[Tensor] = None,
                edge_index: Optional[Tensor] = None):
    """``(edges [R], pairs [])`` of one step: per round, the summed edge weights of the graphs
    ``[R, B, N, N]`` over alive (receiver, sender) pairs, and the number of such pairs (``rows``,
    a bool [B]: only those environments). Their ratio over many steps is the graph density.
    With ``edge_index`` the graphs are ``[R, E]`` on its edges (which join alive agents only),
    and nothing of size ``B N N`` is made."""
    if edge_index is not None:
        with torch.no_grad():
            B, N = alive.shape
            per_env = per_env_sums(graphs.detach(), edge_index, B, N)  # [R, B]
            n = alive.sum(-1).to(per_env.dtype)  # [B]
            if rows is not None:
                per_env, n = per_env * rows, n * rows
            return per_env.sum(-1), (n * n).sum()
    with torch.no_grad():
        g = graphs.detach()
        pair = pair_mask(alive)  # [B, N, N]
        if rows is not None:
            pair = pair & rows.view(-1, 1, 1)
        pair = pair.to(g.dtype)
        edges = (g * pair).sum(dim=(1, 2, 3)) if g.shape[0] else g.new_zeros(0)
        return edges, pair.sum()


def edge_prob_sums(edge_probs: Tensor, alive: Tensor, edge_index: Optional[Tensor] = None):
    """``(prob_sum [R], undecided [R])`` of one step: per round, the summed edge probabilities
    ``edge_probs`` ``[R, B, N, N]`` over alive (receiver, sender) pairs, with gradient, and the
    number of those pairs whose probability is undecided, ``0.05 < p < 0.95`` (no gradient).
    Divided by :func:`graph_edges`' pairs, they are the expected density and the undecided
    fraction. With ``edge_index``: ``edge_probs`` ``[R, E]`` on its edges (0 off them)."""
    if edge_index is not None:
        with torch.no_grad():
            p = edge_probs.detach()
            undecided = ((p > 0.05) & (p < 0.95)).to(p.dtype).sum(-1)
        return edge_probs.sum(-1), undecided
    pair = pair_mask(alive).to(edge_probs.dtype)  # [B, N, N]
    prob_sum = (edge_probs * pair).sum(dim=(1, 2, 3))
    with torch.no_grad():
        p = edge_probs.detach()
        undecided = (((p > 0.05) & (p < 0.95)).to(p.dtype) * pair).sum(dim=(1, 2, 3))
    return prob_sum, undecided


SCORE_BINS = 512  # histogram of the edge scores logit(p_ij) for the offset density control
SCORE_RANGE = 16.0  # |logit p| <= 16: float32 probabilities saturate beyond


def edge_score_histogram(edge_probs: Tensor, alive: Tensor,
                         edge_index: Optional[Tensor] = None) -> Tensor:
    """``[SCORE_BINS]`` counts of the edge scores ``logit p_ij`` (after the schedulers' offset)
    of one step over alive pairs and rounds, in ``[-SCORE_RANGE, SCORE_RANGE]`` (clipped): what
    :meth:`magicgnn.nn.comm_budget.CommBudget.update` solves the offset on. No gradient. With
    ``edge_index`` (``edge_probs`` ``[R, E]``): the alive pairs off the candidate edges have
    ``p = 0`` and are counted in the lowest bin, as the dense form counts them."""
    with torch.no_grad():
        p = edge_probs.detach().to(torch.float32).clamp(1e-7, 1 - 1e-7)
        score = torch.logit(p).clamp(-SCORE_RANGE, SCORE_RANGE)  # [R, B, N, N] or [R, E]
        if edge_index is not None:
            hist = torch.histc(score, bins=SCORE_BINS, min=-SCORE_RANGE, max=SCORE_RANGE)
            pairs = alive_pairs(alive)
            hist[0] += score.shape[0] * pairs - score.numel()
            return hist
        pair = pair_mask(alive).expand_as(score)
        return torch.histc(score[pair], bins=SCORE_BINS, min=-SCORE_RANGE, max=SCORE_RANGE)


def score_bin_centers() -> Tensor:
    """The centres of :func:`edge_score_histogram`'s bins."""
    w = 2 * SCORE_RANGE / SCORE_BINS
    return torch.arange(SCORE_BINS, dtype=torch.float64) * w - SCORE_RANGE + w / 2


@dataclass
class Batch:
    """One update's data, time-major. Tensors of ``grad=True`` batches carry the autograd graph."""

    alive: Tensor  # [T, B, N] bool: agents that acted at t
    actions: Tensor  # [T, B, N] long
    rewards: Tensor  # [T, B, N]
    dones: Tensor  # [T, B] bool: the env's episode ended at step t
    arrived: Tensor  # [T, B, N] bool: a new agent took the slot in step t (acts from t + 1)
    log_prob: Tensor  # [T, B, N]
    entropy: Tensor  # [T, B, N]
    value: Tensor  # [T, B, N]
    next_value: Tensor  # [B, N] V of the observation after the last step (no grad)
    next_alive: Tensor  # [B, N]
    graph_edges: Tensor  # [R] edges among alive agents, summed over the batch
    graph_pairs: Tensor  # [] alive (receiver, sender) pairs, summed over the batch
    # [R] edge probabilities over alive pairs, summed over the batch (with gradient in grad=True
    # batches), and [R] the undecided ones (0.05 < p < 0.95); None: the policy gives no edge_probs
    edge_prob_sum: Optional[Tensor] = None
    edge_undecided: Optional[Tensor] = None
    edge_score_hist: Optional[Tensor] = None  # [SCORE_BINS] (Collector.score_histogram only)
    candidate_edges: Optional[Tensor] = None  # [] candidate edges, summed (candidate graphs)
    positions: Optional[Tensor] = None  # [T, B, N, 2] (grad=False batches of such a policy)
    episode_success: list = field(default_factory=list)
    episode_length: list = field(default_factory=list)
    episode_return: list = field(default_factory=list)
    aux_actions: Optional[Tensor] = None  # [T, B, N] long
    obs: Optional[Tensor] = None  # [T, B, N, D] (grad=False batches only)
    initial_state: Optional[State] = None
    rng_state: Optional[Tensor] = None
    time_env: float = 0.0
    time_forward: float = 0.0
    min_prob: float = 0.0  # the exploration floor of the batch (see act)
    floor_penalty: Optional[Tensor] = None  # [T, B, N], with min_prob > 0
    noise: Optional[list] = None  # per step, the Gumbel draws of the forward pass (record_noise)
    # per step and draw: None (batch-first) or the receiver node of each row (draws per edge)
    noise_rows: Optional[list] = None
    cuda_rng_state: Optional[Tensor] = None  # the policy's CUDA RNG at collection (cuda only)
    # the minibatch replays' observation rows, one buffer per minibatch size (replay)
    obs_buffers: dict = field(default_factory=dict)
    # with a teacher (Collector.teacher): its actions [T, B, N] long, whether it executed them
    # [T, B, N] bool (DAgger mixing), whether the student's greedy action agreed [T, B, N] bool,
    # and log pi(teacher action) [T, B, N] at collection (with gradient in grad=True batches)
    teacher_actions: Optional[Tensor] = None
    by_teacher: Optional[Tensor] = None
    teacher_agree: Optional[Tensor] = None
    teacher_log_prob: Optional[Tensor] = None

    @property
    def env_steps(self) -> int:
        return int(self.dones.numel())


class Collector:
    """Steps ``env`` with ``policy`` through an :class:`EnvLoop` and carries observations and
    recurrent state across batches.

    Args:
        env: a ``MultiAgentVectorEnv`` (see ``magicgnn.envs.base``).
        policy: a ``CommPolicy``.
        action_seed: seed of the action-sampling generator.
        device: torch device of the policy.
    """

    def __init__(self, env, policy: CommPolicy, action_seed: int = 0, device="cpu"):
        self.env, self.policy = env, policy
        self.loop = EnvLoop(env, policy, action_seed=action_seed, device=device)
        self.device = self.loop.device
        self.min_prob = 0.0  # exploration floor of the next batches (the trainer sets it)
        self.score_histogram = False  # Batch.edge_score_hist (the offset density control)
        # a teacher (magicgnn.rl.teachers) labels every step; with probability teacher_beta per
        # agent-step its action is executed instead of the student's (the trainer sets both)
        self.teacher = None
        self.teacher_beta = 0.0

    @property
    def generator(self) -> torch.Generator:
        return self.loop.generator

    @property
    def obs(self) -> Optional[Tensor]:
        return self.loop.obs

    @property
    def alive(self) -> Optional[Tensor]:
        return self.loop.alive

    @property
    def state(self) -> Optional[State]:
        return self.loop.state

    def reset(self, seed: Optional[int] = None) -> None:
        """Reset every environment (``env.reset(seed)``) and the recurrent state."""
        self.loop.reset(seed)

    def collect(self, steps: int, tbptt: int, grad: bool = True, record_noise: bool = False) -> Batch:
        """Step every environment ``steps`` times; see the module docstring."""
        if record_noise and grad:
            raise ValueError("collect: record_noise=True is for replayed batches (grad=False)")
        loop, policy = self.loop, self.policy
        if loop.obs is None:
            raise RuntimeError("Collector.collect: call reset() first")
        cols = {k: [] for k in _COLUMNS}
        tally = _GraphTally(pairs=torch.zeros((), device=self.device))
        episodes = ([], [], [])  # success, length, return of the episodes that ended
        t_env = t_fwd = 0.0
        loop.state = initial_state = policy.detach_state(loop.state)
        rng_state = torch.get_rng_state() if not grad else None
        cuda_rng = (torch.cuda.get_rng_state(self.device)
                    if not grad and self.device.type == "cuda" else None)
        noise = ([], []) if record_noise else None  # the draws, their row nodes
        for t in range(steps):
            t0 = time.perf_counter()
            res = self._act(grad, noise)
            t1 = time.perf_counter()
            if self.teacher is not None:  # its (scripted) time counts as the env's
                res = self._consult_teacher(res, cols)
            tr = loop.step(res)
            t_fwd += t1 - t0
            t_env += time.perf_counter() - t1
            tally.add(res, tr.alive, self.score_histogram)
            _record_step(cols, loop, res, tr, grad)
            for total, new in zip(episodes, finished_episodes(tr.info)):
                total += new
            if (t + 1) % tbptt == 0:
                loop.state = policy.detach_state(loop.state)
        t0 = time.perf_counter()
        next_value = self._bootstrap_value()
        t_fwd += time.perf_counter() - t0
        return _stack_batch(
            cols, tally, episodes, grad, next_value=next_value, next_alive=loop.alive,
            initial_state=initial_state, rng_state=rng_state, time_env=t_env,
            time_forward=t_fwd, min_prob=self.min_prob, noise=noise and noise[0],
            noise_rows=noise and noise[1], cuda_rng_state=cuda_rng)

    def _act(self, grad: bool, noise: Optional[tuple]) -> StepResult:
        """The policy's step on the loop's observation; with ``noise`` (two lists) its Gumbel
        draws and their row nodes are recorded and appended to them."""
        if noise is None:
            return self.loop.act(min_prob=self.min_prob, grad=grad)
        with NoiseTape() as tape:
            res = self.loop.act(min_prob=self.min_prob, grad=grad)
        noise[0].append(tape.draws)
        noise[1].append(tape.row_nodes)
        return res

    def _consult_teacher(self, res: StepResult, cols: dict) -> StepResult:
        """The teacher's actions for the loop's current step, recorded in ``cols``; returns
        ``res`` with the teacher's action executed where the DAgger draw (probability
        ``teacher_beta`` per agent-step, from the collector's generator) says so, its
        log-probability the student's of the executed action."""
        loop = self.loop
        labels = loop.to_torch(teacher_actions(self.teacher, self.env, loop.obs.cpu().numpy(),
                                               loop.alive.cpu().numpy()), torch.long)
        beta = float(self.teacher_beta)
        if beta >= 1.0:
            by_teacher = torch.ones_like(labels, dtype=torch.bool)
        elif beta > 0.0:
            by_teacher = torch.rand(labels.shape, generator=self.generator,
                                    device=self.device) < beta
        else:
            by_teacher = torch.zeros_like(labels, dtype=torch.bool)
        label_lp = res.log_probs.gather(-1, labels.unsqueeze(-1)).squeeze(-1)
        cols["labels"].append(labels)
        cols["by_teacher"].append(by_teacher)
        cols["agree"].append(res.log_probs.detach().argmax(-1) == labels)
        cols["label_lp"].append(label_lp)  # (without gradient in a grad=False batch)
        if beta > 0.0:
            actions = torch.where(by_teacher, labels, res.actions)
            own = res.log_probs.gather(-1, res.actions.unsqueeze(-1)).squeeze(-1)
            executed = torch.where(by_teacher, label_lp, own)
            res = dataclasses.replace(res, actions=actions, log_prob=res.log_prob - own + executed)
        return res

    def _bootstrap_value(self) -> Tensor:
        """V of the observation after the batch (no gradient); its state is the carried one,
        detached."""
        loop = self.loop
        loop.state = self.policy.detach_state(loop.state)
        with torch.no_grad():
            extra = {} if loop.positions is None else {"positions": loop.positions}
            return self.policy(loop.obs, loop.state, loop.alive, **extra).value


# the per-step columns of a batch that collect stacks over time
_COLUMNS = ("alive", "actions", "rewards", "dones", "arrived", "log_prob", "entropy", "value",
            "aux", "obs", "floor", "positions", "labels", "by_teacher", "agree", "label_lp")


def _plus(total: Optional[Tensor], x: Tensor) -> Tensor:
    """``total + x``, or ``x`` for a first term (``total`` None)."""
    return x if total is None else total + x


@dataclass
class _GraphTally:
    """A batch's graph statistics, summed step by step (``Batch.graph_*``, ``edge_*``,
    ``candidate_edges``)."""

    pairs: Tensor
    edges: Optional[Tensor] = None
    prob_sum: Optional[Tensor] = None
    undecided: Optional[Tensor] = None
    hist: Optional[Tensor] = None
    candidates: Optional[Tensor] = None

    def add(self, res: StepResult, alive: Tensor, score_histogram: bool) -> None:
        e, p = graph_edges(res.graphs, alive, edge_index=res.edge_index)
        self.edges = _plus(self.edges, e)
        self.pairs = self.pairs + p
        if res.candidate_edges is not None:
            self.candidates = _plus(self.candidates, res.candidate_edges.sum())
        if res.edge_probs is not None:
            ps, und = edge_prob_sums(res.edge_probs, alive, res.edge_index)
            self.prob_sum = _plus(self.prob_sum, ps)
            self.undecided = _plus(self.undecided, und)
            if score_histogram:
                self.hist = _plus(self.hist, edge_score_histogram(res.edge_probs, alive,
                                                                  res.edge_index))


def _record_step(cols: dict, loop: EnvLoop, res: StepResult, tr: Transition, grad: bool) -> None:
    """Append one step's columns (:data:`_COLUMNS`); observations and positions only for a
    batch that replay re-evaluates (``grad=False``)."""
    for k, v in (("alive", tr.alive), ("actions", res.actions),
                 ("dones", loop.to_torch(tr.done, torch.bool)),
                 ("arrived", loop.to_torch(tr.arrived, torch.bool)),
                 ("log_prob", res.log_prob), ("entropy", res.entropy), ("value", res.value),
                 ("rewards", loop.to_torch(tr.rewards, torch.float32))):
        cols[k].append(v)
    if res.aux_actions is not None:
        cols["aux"].append(res.aux_actions)
    if res.floor_penalty is not None:
        cols["floor"].append(res.floor_penalty)
    if not grad:
        cols["obs"].append(tr.obs)
        if tr.positions is not None:
            cols["positions"].append(tr.positions)


def _stack_batch(cols: dict, tally: _GraphTally, episodes: tuple, grad: bool, **rest) -> Batch:
    """The :class:`Batch` of collect's columns stacked over time, its graph tally, its
    finished episodes and the other fields ``rest``."""
    stack_or_none = lambda k: torch.stack(cols[k]) if cols[k] else None  # noqa: E731
    succ, lens, rets = episodes
    return Batch(
        alive=torch.stack(cols["alive"]), actions=torch.stack(cols["actions"]),
        rewards=torch.stack(cols["rewards"]), dones=torch.stack(cols["dones"]),
        arrived=torch.stack(cols["arrived"]),
        log_prob=torch.stack(cols["log_prob"]), entropy=torch.stack(cols["entropy"]),
        value=torch.stack(cols["value"]),
        graph_edges=tally.edges if tally.edges is not None else torch.zeros(0),
        graph_pairs=tally.pairs, edge_prob_sum=tally.prob_sum, edge_undecided=tally.undecided,
        edge_score_hist=tally.hist, candidate_edges=tally.candidates,
        positions=stack_or_none("positions"),
        episode_success=succ, episode_length=lens, episode_return=rets,
        aux_actions=stack_or_none("aux"), obs=torch.stack(cols["obs"]) if not grad else None,
        floor_penalty=stack_or_none("floor"), teacher_actions=stack_or_none("labels"),
        by_teacher=stack_or_none("by_teacher"), teacher_agree=stack_or_none("agree"),
        teacher_log_prob=stack_or_none("label_lp"), **rest,
    )

def replay(policy: CommPolicy, batch: Batch, tbptt: int, envs: Optional[Tensor] = None,
           edge_probs: bool = False, teacher: bool = False):
    """Re-evaluate a ``grad=False`` batch with gradient: returns (log_prob, entropy, value,
    floor_penalty), each [T, B, N] (the last ``None`` without an exploration floor), for the
    same actions and internal decisions, replaying the policy's random draws. With
    ``edge_probs=True`` a fifth entry: the edge probabilities summed over the alive pairs of
    the replayed steps, per round ``[R]`` with gradient (:func:`edge_prob_sums`; ``None`` for a
    policy without them), for a communication cost. With ``teacher=True`` a last entry:
    ``log pi(teacher action)`` [T, B, N] with gradient, for behaviour cloning (the batch must
    hold ``teacher_actions``).

    ``envs`` (a long tensor of environment rows, optional) replays only those environments: a
    minibatch, [T, len(envs), N] outputs, from their recurrent state at the batch start, with
    their rows of the recorded Gumbel noise (the batch must come from
    ``collect(record_noise=True)``). Without ``envs`` the global torch RNG is set to the state
    it had at collection (and restored afterwards), which replays any random draw of the policy
    (the CUDA RNG too, for a policy on the GPU).

    A ``splits_readout`` policy without internal decisions, on a batch with recorded noise,
    runs ``recur`` step by step and ``readout`` once on the ``T x b`` stacked steps (the same
    values; gradients up to float summation order); any other runs its whole step ``T`` times.
    """
    if batch.obs is None or batch.rng_state is None:
        raise ValueError("replay: batch was collected with grad=True (no stored observations)")
    if envs is not None and batch.noise is None:
        raise ValueError("replay: envs= needs a batch collected with record_noise=True")
    if teacher and batch.teacher_actions is None:
        raise ValueError("replay: teacher=True needs a batch collected with a teacher")
    rows = (lambda x: x) if envs is None else (lambda x: x.index_select(1, envs))
    obs, alive, actions = _rows_of_obs(batch, envs), rows(batch.alive), rows(batch.actions)
    positions = None if batch.positions is None else rows(batch.positions)
    aux_actions = rows(batch.aux_actions) if batch.aux_actions is not None else None
    labels = rows(batch.teacher_actions) if teacher else None
    restarts = rows(batch.arrived | batch.dones.unsqueeze(-1))  # [T, b, N], as in collect
    state = batch.initial_state if envs is None else tuple(s.index_select(0, envs)
                                                           for s in batch.initial_state)
    with _collection_rng(batch, obs.device):
        any_restart = restarts.reshape(restarts.shape[0], -1).any(1).tolist()  # one sync
        # the encoders' input products of all T steps in one sparse product: its backward
        # writes one weight gradient instead of T (same values per step)
        with input_sequence(policy, obs):
            if _readout_batches(policy, batch, aux_actions):
                out = _replay_split(policy, obs, state, alive, actions, restarts, any_restart,
                                    tbptt, envs, batch, labels, positions)
            else:
                out = _replay_steps(policy, batch, obs, state, alive, actions, aux_actions,
                                    restarts, any_restart, tbptt, envs, edge_probs, labels,
                                    positions)
    return out[:4] + ((out[4],) if edge_probs else ()) + ((out[5],) if teacher else ())


@contextmanager
def _collection_rng(batch: Batch, device: torch.device):
    """The global torch RNG (and the CUDA one, for a batch collected on the GPU) set to its
    state at the batch's collection, and restored afterwards."""
    saved = torch.get_rng_state()
    torch.set_rng_state(batch.rng_state)
    if batch.cuda_rng_state is not None:  # the Gumbel noise of a policy on the GPU
        saved_cuda = torch.cuda.get_rng_state(device)
        torch.cuda.set_rng_state(batch.cuda_rng_state, device)
    try:
        yield
    finally:
        torch.set_rng_state(saved)
        if batch.cuda_rng_state is not None:
            torch.cuda.set_rng_state(saved_cuda, device)


def _replay_steps(policy: CommPolicy, batch: Batch, obs: Tensor, state: State, alive: Tensor,
                  actions: Tensor, aux_actions: Optional[Tensor], restarts: Tensor,
                  any_restart: list, tbptt: int, envs: Optional[Tensor], edge_probs: bool,
                  labels: Optional[Tensor], positions: Optional[Tensor]):
    """replay's whole policy step, ``T`` times: (log_prob, entropy, value, floor_penalty,
    edge probability sum, log pi(labels)), as :func:`replay` returns them with
    ``edge_probs=True, teacher=True`` (``None`` for the parts not asked for)."""
    lps, ents, vals, floors, label_lps = [], [], [], [], []
    prob_sum = None
    for t in range(obs.shape[0]):
        aux = aux_actions[t] if aux_actions is not None else None
        pos = None if positions is None else positions[t]
        if batch.noise is None:  # the RNG state of the collection replays the draws
            res = act(policy, obs[t], state, alive[t], actions=actions[t],
                      aux_actions=aux, min_prob=batch.min_prob, positions=pos)
        else:
            # the recorded draws: also exact where the collection drew more from the RNG
            # than the replay does (a sampled send gate, given back as aux_actions)
            with NoiseTape.playback(_step_draws(batch, t, envs, alive.shape[-1])):
                res = act(policy, obs[t], state, alive[t], actions=actions[t],
                          aux_actions=aux, min_prob=batch.min_prob, positions=pos)
        if res.floor_penalty is not None:
            floors.append(res.floor_penalty)
        lps.append(res.log_prob)
        ents.append(res.entropy)
        vals.append(res.value)
        if edge_probs and res.edge_probs is not None:
            prob_sum = _plus(prob_sum, edge_prob_sums(res.edge_probs, alive[t], res.edge_index)[0])
        if labels is not None:
            label_lps.append(res.log_probs.gather(-1, labels[t].unsqueeze(-1)).squeeze(-1))
        state = _next_state(policy, res.state, restarts[t], any_restart[t], t, tbptt)
    return (torch.stack(lps), torch.stack(ents), torch.stack(vals),
            torch.stack(floors) if floors else None, prob_sum,
            torch.stack(label_lps) if label_lps else None)


def _rows_of_obs(batch: Batch, envs: Optional[Tensor]) -> Tensor:
    """``batch.obs`` [T, B, N, D], or its rows ``envs`` copied into a buffer that every minibatch
    of that size reuses. A fresh tensor of this size (93 MB per PP-10 minibatch) comes from
    ``mmap`` and page-faults on every write: 7x the time of the copy itself here. Reuse is safe
    because each minibatch's backward runs before the next replay (an autograd graph that still
    held the buffer would raise on its version counter rather than use the new rows)."""
    if envs is None:
        return batch.obs
    T, _, N, D = batch.obs.shape
    shape = (T, len(envs), N, D)
    buf = batch.obs_buffers.get(shape)
    if buf is None:
        buf = batch.obs_buffers[shape] = batch.obs.new_empty(shape)
    return torch.index_select(batch.obs, 1, envs, out=buf)


def _next_state(policy: CommPolicy, state: State, restart: Tensor, any_restart: bool, t: int,
                tbptt: int) -> State:
    """The state after step ``t`` of a replay, as in collect: restarted slots, and cut every
    ``tbptt`` steps (the reset is skipped when no env finished and no agent arrived at t)."""
    state = policy.reset_state(state, restart) if any_restart else state
    return policy.detach_state(state) if (t + 1) % tbptt == 0 else state


def _step_draws(batch: Batch, t: int, envs: Optional[Tensor], num_agents: int) -> list:
    """The recorded Gumbel draws of step ``t``, or their rows of the environments ``envs``
    (a draw per candidate edge by its row nodes, :func:`magicgnn.nn.noise_tape.select_rows`)."""
    if envs is None:
        return batch.noise[t]
    nodes = batch.noise_rows[t] if batch.noise_rows is not None else [None] * len(batch.noise[t])
    # the learned rounds of a step share one receiver list: its rows are found once
    found = {}
    return [select_rows(d, n, envs, num_agents, found) for d, n in zip(batch.noise[t], nodes)]


def replay_needs_noise(policy: CommPolicy, minibatches: bool) -> bool:
    """Whether ``replay`` of a batch plays its recorded Gumbel draws back, so that ``collect``
    must record them (``record_noise=True``): a minibatch replay (``envs=``) takes its rows of
    them, and a ``splits_readout`` policy's batched readout all steps' at once; a whole-batch
    replay of any other policy restores the RNG state instead."""
    return minibatches or getattr(policy, "splits_readout", False)


def _readout_batches(policy: CommPolicy, batch: Batch, aux_actions: Optional[Tensor]) -> bool:
    """Whether replay may run the policy's readout on all steps at once: a ``splits_readout``
    policy without internal decisions, and its Gumbel draws recorded, the same number per
    step (the batched readout takes each round's draws of all steps as one)."""
    return (getattr(policy, "splits_readout", False) and aux_actions is None
            and batch.noise is not None and len({len(d) for d in batch.noise}) <= 1)


def _replay_split(policy: CommPolicy, obs: Tensor, state: State, alive: Tensor, actions: Tensor,
                  restarts: Tensor, any_restart: list, tbptt: int, envs: Optional[Tensor],
                  batch: Batch, labels: Optional[Tensor] = None,
                  positions: Optional[Tensor] = None):
    """replay for a ``splits_readout`` policy: ``recur`` step by step, then one ``readout``
    on the ``T b`` stacked steps, with draw ``k`` of every step stacked in the same order."""
    T, b, N = alive.shape
    hs = []
    for t in range(T):
        h, state = policy.recur(obs[t], state, alive[t])
        hs.append(h)
        state = _next_state(policy, state, restarts[t], any_restart[t], t, tbptt)
    steps = [_step_draws(batch, t, envs, N) for t in range(T)]
    draws = [torch.cat([step[k] for step in steps]) for k in range(len(batch.noise[0]))]
    extra = {} if positions is None else {"positions": positions.flatten(0, 1)}
    with NoiseTape.playback(draws):
        out = policy.readout(torch.stack(hs).flatten(0, 1), alive.flatten(0, 1), **extra)  # [T b, N, ...]
    res = action_terms(out, actions=actions.flatten(0, 1), min_prob=batch.min_prob)
    per_step = lambda x: None if x is None else x.view(T, b, N)
    prob_sum = (None if out.edge_probs is None
                else edge_prob_sums(out.edge_probs, alive.flatten(0, 1), out.edge_index)[0])
    label_lp = None if labels is None else per_step(
        res.log_probs.gather(-1, labels.flatten(0, 1).unsqueeze(-1)).squeeze(-1))
    return (per_step(res.log_prob), per_step(res.entropy), per_step(res.value),
            per_step(res.floor_penalty), prob_sum, label_lp)
