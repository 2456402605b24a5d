"""Evaluation: success and steps taken, communication-blocked runs, the paper's communication
efficiency (Table 4), one recorded episode (its graphs and frames; drawn by
:mod:`magicgnn.runs.plotting`, as heatmaps (Fig. 4) and a GIF).

* ``deterministic=True``: ``policy.eval()`` (the policy's internal decisions without sampling,
  e.g. MAGIC's graphs by argmax) and greedy actions. ``False``: the training-time behaviour,
  actions and internal decisions sampled.
* Every environment of the batch contributes the same number of episodes (its first
  ``ceil(episodes / B)``), so short episodes are not over-counted.
* Communication efficiency (Table 4), with both runs in the same mode:

  .. math::
      \\text{efficiency} = \\frac{\\text{steps}_{\\text{blocked}} - \\text{steps}}{\\text{density}}

  where density is the mean fraction of ones in the graphs among alive (receiver, sender)
  pairs, self-pairs included, averaged over rounds, in the unblocked run.
* Event counts: where the env reports per-step counters in ``info`` (:data:`EVENT_COUNTERS`:
  ``collisions``, ``timeouts``, ``exits``, each [B] or [B, N]), ``EvalResult.events`` holds their sum
  per episode, averaged over the counted episodes (e.g. cars through the highway junction).
* Density around a task event (the paper's Fig. 4 protocol): where the env flags a task event
  per step in ``info`` (:data:`TASK_EVENTS`: Predator-Prey's ``reached``, a predator on the prey),
  ``EvalResult.density_before`` / ``density_after`` hold the density per round over the steps
  before the episode's first event and from it on (the step that first reaches the prey counts
  as before: its graphs were drawn with nobody on the prey), over the episodes with an event
  (``event_episodes`` of them; episodes without one count in neither).
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass, field
from typing import List, Optional

import numpy as np
import torch

from ._aliases import deprecated_getattr, same_names
from ..nn.candidate_graphs import per_env_sums
from ..nn.masks import pair_mask
from .rollout import EnvLoop, finished_episodes, graph_edges

EVENT_COUNTERS = ("collisions", "timeouts", "exits")  # per-step [B] counts some envs report
#: per-step [B] or [B, N] flags of a task event, and its name: density before / after the first
TASK_EVENTS = {"reached": "first capture"}


@dataclass
class EvalResult:
    episodes: int
    success: float  # fraction of successful episodes
    steps_taken: float  # mean episode length
    episodic_return: float  # mean return (summed over agents)
    density: List[float] = field(default_factory=list)  # per round
    density_offdiag: List[float] = field(default_factory=list)  # per round, self-pairs left out
    steps_taken_stderr: float = math.nan
    episodic_return_stderr: float = math.nan
    events: dict = field(default_factory=dict)  # counter -> mean per episode (EVENT_COUNTERS)
    event: Optional[str] = None  # the task event of density_before / _after (TASK_EVENTS)
    density_before: List[float] = field(default_factory=list)  # per round, before the first event
    density_after: List[float] = field(default_factory=list)  # per round, from the first event on
    event_episodes: int = 0  # counted episodes with the event (those of density_before / _after)
    # per round, over the candidate edges (a policy on a candidate graph; else empty)
    density_candidates: List[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


@contextlib.contextmanager
def policy_mode(policy, deterministic: bool, comm_blocked: bool, seed: Optional[int] = None):
    """Set the policy's mode and, for ``seed``, seed the global torch RNG (the policy's own
    random draws) inside a fork, so each evaluation is reproducible and the caller's RNG
    stream is untouched."""
    was_training, was_blocked = policy.training, policy.comm_blocked
    policy.train(not deterministic)
    policy.comm_blocked = comm_blocked
    try:
        device = next(policy.parameters()).device
        # fork the GPU's RNG too for a policy on one: its Gumbel noise is drawn there
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            if seed is not None:
                torch.manual_seed(int(seed))
            yield
    finally:
        policy.train(was_training)
        policy.comm_blocked = was_blocked


@torch.no_grad()
def evaluate(policy, env, episodes: int = 100, deterministic: bool = False,
             comm_blocked: bool = False, seed: Optional[int] = 0,
             max_steps: int = 100_000) -> EvalResult:
    """Run ``episodes`` episodes on the batched ``env`` (see the module docstring).

    Args:
        policy: a ``CommPolicy``.
        env: a batched environment (``magicgnn.envs.base`` contract).
        episodes: number of episodes (rounded up to a multiple of ``env.num_envs``).
        deterministic: greedy actions and ``policy.eval()``. (default: :obj:`False`)
        comm_blocked: switch communication off. (default: :obj:`False`)
        seed: seed of the env reset, the action sampling and the policy's random draws (the
            global torch RNG, forked: the caller's stream is unchanged). (default: :obj:`0`)
        max_steps: safety cap on batch steps.
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes: expected a positive int, got {episodes!r}")
    device = next(policy.parameters()).device
    B = env.num_envs
    quota = -(-episodes // B)
    loop = EnvLoop(env, policy, action_seed=int(seed or 0), device=device)
    loop.reset(seed=seed)
    done_count = np.zeros(B, dtype=np.int64)
    succ, lens, rets = [], [], []
    edges, pairs = None, 0.0
    diag_edges, diag_pairs = None, 0.0  # the self-pairs' share of edges and pairs
    candidates = 0.0  # candidate edges of the counted rows (a policy on a candidate graph)
    counts, per_episode = np.zeros((B, len(EVENT_COUNTERS))), []  # running sums, finished rows
    seen = set()  # the counters this env reports
    split = _EventSplit(B)
    with policy_mode(policy, deterministic, comm_blocked, seed):
        for _ in range(max_steps):
            if (done_count >= quota).all():
                break
            counting = done_count < quota  # [B]: rows whose quota of episodes is not full
            rows = torch.as_tensor(counting, device=device)
            tr = loop.step(greedy=deterministic)
            ei = tr.result.edge_index
            e, p = graph_edges(tr.result.graphs, tr.alive, rows, ei)
            edges = e if edges is None else edges + e
            pairs += float(p)
            d, dp = self_pair_edges(tr.result.graphs, tr.alive, rows, ei)
            diag_edges = d if diag_edges is None else diag_edges + d
            diag_pairs += float(dp)
            if tr.result.candidate_edges is not None:
                candidates += float((tr.result.candidate_edges * rows).sum())
            split.step(tr.result.graphs, tr.alive, tr.info, counting, ei)
            s_, l_, r_ = finished_episodes(tr.info, rows=counting)
            succ += s_
            lens += l_
            rets += r_
            for k, key in enumerate(EVENT_COUNTERS):
                if key in tr.info:
                    seen.add(key)
                    # [B] counts, or [B, N] per-agent flags (Traffic Junction's collisions)
                    counts[:, k] += np.asarray(tr.info[key], dtype=np.float64).reshape(B, -1).sum(1)
            done = np.asarray(tr.info["episode_done"], dtype=bool)
            per_episode += list(counts[done & counting])
            counts[done] = 0.0
            done_count += done
    return _result(succ, lens, rets, edges, pairs, diag_edges, diag_pairs, candidates,
                   per_episode, seen, split)


def _result(succ, lens, rets, edges, pairs, diag_edges, diag_pairs, candidates, per_episode,
            seen, split) -> EvalResult:
    """The :class:`EvalResult` of :func:`evaluate`'s sums over the counted episodes."""
    n = len(lens)
    density = [float(x) / pairs if pairs else math.nan for x in (edges.tolist() if edges is not None else [])]
    off = pairs - diag_pairs
    density_offdiag = [float(x - y) / off if off else math.nan for x, y in
                       zip(edges.tolist() if edges is not None else [],
                           diag_edges.tolist() if diag_edges is not None else [])]
    return EvalResult(
        episodes=n, success=float(np.mean(succ)) if n else math.nan,
        steps_taken=float(np.mean(lens)) if n else math.nan,
        episodic_return=float(np.mean(rets)) if n else math.nan, density=density,
        density_offdiag=density_offdiag,
        density_candidates=[float(x) / candidates for x in edges.tolist()]
        if candidates and edges is not None else [],
        steps_taken_stderr=float(np.std(lens, ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
        episodic_return_stderr=float(np.std(rets, ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
        events={key: float(mean) for key, mean in zip(EVENT_COUNTERS, np.mean(per_episode, axis=0))
                if key in seen} if per_episode else {},
        **split.result(),
    )


def self_pair_edges(graphs, alive, rows, edge_index=None):
    """``(edges [R], pairs [])`` of the self-pairs ``(i, i)`` alone, as :func:`graph_edges`
    (``edge_index``: ``graphs`` are ``[R, E]`` on its edges)."""
    with torch.no_grad():
        if edge_index is not None:
            loops = (edge_index[0] == edge_index[1]).to(graphs.dtype)
            per_env = per_env_sums(graphs.detach() * loops, edge_index, *alive.shape)  # [R, B]
            on = (alive & rows.view(-1, 1)).to(graphs.dtype)
            return (per_env * rows).sum(-1), on.sum()
        diag = graphs.detach().diagonal(dim1=-2, dim2=-1)  # [R, B, N]
        on = (alive & rows.view(-1, 1)).to(diag.dtype)  # [B, N]
        return (diag * on).sum(dim=(1, 2)) if graphs.shape[0] else diag.new_zeros(0), on.sum()


class _EventSplit:
    """Per-round edge and pair counts before / from the first task event of each running episode
    (:data:`TASK_EVENTS`), added to the totals when an episode with an event ends."""

    def __init__(self, B: int):
        self.key = None  # the event flag this env reports (found on the first step)
        self.happened = np.zeros(B, dtype=bool)  # the running episode has had its first event
        self.run = None  # [2, B, R + 1]: edges per round, then pairs; before / after
        self.total = None  # [2, R + 1]
        self.episodes = 0

    def step(self, graphs, alive, info: dict, counting: np.ndarray, edge_index=None) -> None:
        if self.key is None:
            self.key = next((k for k in TASK_EVENTS if k in info), False)
        if not self.key or graphs.shape[0] == 0:
            return
        g = graphs.detach().to(torch.float64)
        if edge_index is None:
            pair = pair_mask(alive).to(g.dtype)  # [B, N, N]
            per_env, pairs = (g * pair).sum(dim=(2, 3)), pair.sum(dim=(1, 2))  # [R, B], [B]
        else:  # [R, E] on the candidate edges (alive agents only)
            per_env, pairs = per_env_sums(g, edge_index, *alive.shape), alive.sum(-1).to(g.dtype) ** 2
        counts = torch.cat([per_env.T, pairs[:, None]], 1).cpu().numpy()
        if self.run is None:
            self.run = np.zeros((2, *counts.shape))
            self.total = np.zeros((2, counts.shape[1]))
        after = self.happened  # the state at the start of the step: its graphs were drawn then
        self.run[0][~after] += counts[~after]
        self.run[1][after] += counts[after]
        B = len(self.happened)
        self.happened = self.happened | np.asarray(info[self.key], dtype=bool).reshape(B, -1).any(1)
        done = np.asarray(info["episode_done"], dtype=bool)
        finish = done & counting & self.happened
        self.total += self.run[:, finish].sum(1)
        self.episodes += int(finish.sum())
        self.run[:, done] = 0.0
        self.happened = self.happened & ~done

    def result(self) -> dict:
        if not self.key or self.total is None:
            return {}
        dens = lambda t: [float(x / t[-1]) if t[-1] else math.nan for x in t[:-1]]
        return dict(event=TASK_EVENTS[self.key], density_before=dens(self.total[0]),
                    density_after=dens(self.total[1]), event_episodes=self.episodes)


def communication_efficiency(policy, env, episodes: int = 100, deterministic: bool = False,
                             seed: int = 0, full: Optional[EvalResult] = None) -> dict:
    """Table 4 of the paper: the improvement of ``policy`` over its communication-blocked
    variant (blocked steps - steps) divided by its mean graph density.

    Where episodes always run to their limit (Traffic Junction) steps cannot improve; the
    success-based ``success_improvement`` (success - blocked success) and
    ``success_efficiency`` (that over the density) are given for every task.

    ``full``: the evaluation with messages already made with these arguments (it is seeded, so
    running it again would give the same result); only the blocked one is then run."""
    if full is None:
        full = evaluate(policy, env, episodes, deterministic=deterministic, seed=seed)
    blocked = evaluate(policy, env, episodes, deterministic=deterministic, comm_blocked=True, seed=seed)
    density = float(np.mean(full.density)) if full.density else math.nan
    improvement = blocked.steps_taken - full.steps_taken
    success_improvement = full.success - blocked.success
    return {
        "steps": full.steps_taken, "blocked_steps": blocked.steps_taken, "improvement": improvement,
        "density": density, "efficiency": improvement / density if density else math.nan,
        "success": full.success, "blocked_success": blocked.success,
        "success_improvement": success_improvement,
        "success_efficiency": success_improvement / density if density else math.nan,
    }


@torch.no_grad()
def record_episode(policy, env, seed: int = 0, deterministic: bool = True, frames: bool = False):
    """Play the first episode of environment 0 of ``env`` (ideally ``num_envs=1``).

    Returns a dict with ``graphs`` [T, R, N, N] (float numpy), ``alive`` [T, N], ``actions``
    [T, N], ``length``, ``success`` and, if ``frames``, the ``env.render("rgb_array")`` images
    before each step (the finished episode's last state is not rendered: same-step autoreset
    has already replaced it).
    """
    device = next(policy.parameters()).device
    N = env.num_agents
    loop = EnvLoop(env, policy, action_seed=int(seed), device=device)
    loop.reset(seed=seed)
    out = {"graphs": [], "alive": [], "actions": [], "frames": []}
    with policy_mode(policy, deterministic, False, seed):
        for _ in range(100_000):
            if frames:
                out["frames"].append(np.asarray(env.render("rgb_array", index=0)))
            tr = loop.step(greedy=deterministic)
            out["graphs"].append(tr.result.dense_graphs(env=0).cpu().numpy())
            out["alive"].append(tr.alive[0].cpu().numpy())
            out["actions"].append(tr.result.actions[0].cpu().numpy())
            if tr.info["episode_done"][0]:
                out["length"] = int(tr.info["episode_length"][0])
                out["success"] = bool(tr.info["episode_success"][0])
                break
    out["graphs"] = np.stack(out["graphs"]) if out["graphs"] else np.zeros((0, 0, N, N))
    out["alive"], out["actions"] = np.stack(out["alive"]), np.stack(out["actions"])
    return out


# the drawing moved to magicgnn.runs.plotting (deprecated here, for one release)
__getattr__ = deprecated_getattr(__name__, same_names("magicgnn.runs.plotting",
                                                      ("plot_graph_heatmaps", "save_gif")))
