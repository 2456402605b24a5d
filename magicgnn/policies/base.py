"""The interface every communication policy implements, so the trainer can run any of them.

A policy is a ``torch.nn.Module`` with parameters shared across agents, batched over
environments (B) and agent slots (N), float32::

    state = policy.initial_state(batch_size=B, num_agents=N)
    out = policy(obs [B, N, D], state, alive [B, N] bool)
    out.logits [B, N, A], out.value [B, N], out.state, out.graphs [R, B, N, N] (or [R, E])

* ``state`` is a tuple of tensors, each with leading dims [B, N] (recurrent memory and, for
  gated policies, the previous gate decision). ``reset_state`` restarts the slots of finished
  environments, or single slots that a new agent took, from ``initial_state``;
  ``detach_state`` cuts backpropagation through time.
* ``graphs`` holds the R communication graphs actually used this step (R = rounds; R = 0 for a
  policy that does not communicate), ``graphs[r, b, i, j] = 1`` meaning agent j sent to agent i
  (row = receiver, column = sender). Absent agents have all-zero rows and columns.
* Policies that take internal discrete decisions (IC3Net's gate) return their log-probability
  ``aux_log_prob`` [B, N] and entropy ``aux_entropy`` [B, N], which the trainer adds to the
  policy-gradient loss, and the decision itself in ``aux_actions`` [B, N] (long). Passing
  ``aux_actions`` back into ``forward`` re-evaluates those decisions instead of sampling (PPO).
* Policies whose graphs are sampled (MAGIC's Scheduler) may return ``edge_probs`` [R, B, N, N],
  the probability of each edge before sampling, with gradient: its mean over alive pairs is the
  expected density, which the trainer logs and, with ``comm_cost`` / ``target_density``,
  penalises (:mod:`magicgnn.nn.comm_budget`).
* Policies that build a candidate graph from the agents' positions (MAGIC's
  ``candidate_graph``) set ``uses_positions`` and take ``positions`` [B, N, 2] (the env's
  ``info["positions"]``) in ``forward`` and ``readout``; they return ``candidate_edges`` [B],
  and ``graphs`` / ``edge_probs`` as ``[R, E]`` on the step's candidate ``edge_index`` [2, E]
  (sender, receiver over nodes ``b N + i``), so nothing of size ``B N N`` is made; the trainer's
  statistics take either form.
* ``policy.comm_blocked = True`` switches communication off (messages zeroed or graph empty)
  for the communication-efficiency analysis; ``policy.eval()`` makes the internal decisions
  deterministic (argmax / threshold instead of sampling).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from .._checks import positive_int
from ..nn._validation import check_state

State = Tuple[Tensor, ...]


@dataclass
class PolicyOutput:
    logits: Tensor  # [B, N, A] unnormalised log-probabilities of the env actions
    value: Tensor  # [B, N]
    state: State  # next recurrent state
    graphs: Tensor  # [R, B, N, N] communication graphs used this step ([R, E] with edge_index)
    aux_log_prob: Optional[Tensor] = None  # [B, N]
    aux_entropy: Optional[Tensor] = None  # [B, N]
    aux_actions: Optional[Tensor] = None  # [B, N] long
    # [R, B, N, N] P(graphs = 1) with gradient (learned schedulers; None: no such graph)
    edge_probs: Optional[Tensor] = None
    # [B] candidate edges among alive agents per environment (a policy on a candidate graph)
    candidate_edges: Optional[Tensor] = None
    # [2, E] the candidate graph of the step (sender, receiver over nodes b N + i): given, graphs
    # and edge_probs are its edges' weights [R, E], memory linear in the edges (to_dense: [R, B, N, N])
    edge_index: Optional[Tensor] = None


class CommPolicy(nn.Module):
    """Base class: subclasses implement ``initial_state`` and ``forward``.

    A policy whose messages do not feed back into its recurrent state (MAGIC, GA-Comm, NoComm:
    the LSTM reads the observation only, the messages go to the heads) may instead split a step
    into ``recur`` and ``readout`` and set ``splits_readout = True``::

        h, state = policy.recur(obs, state, alive)   # the recurrent core alone
        out = policy.readout(h, alive)               # communication and heads (out.state None)

    so that ``forward`` is ``readout`` after ``recur`` (``recur_and_readout``). PPO's replay of
    a stored batch (``magicgnn.rl.rollout.replay``) then runs ``recur`` step by step and
    ``readout`` once on all steps stacked as one batch of ``T B`` environments: the same
    function, in far fewer and larger operations. Both take ``forward``'s inputs unchecked
    (``forward`` checks them).
    """

    splits_readout = False
    uses_positions = False  # forward needs ``positions`` [B, N, 2] (info["positions"])

    def __init__(self, obs_dim: int, num_actions: int):
        super().__init__()
        self.obs_dim = positive_int("obs_dim", obs_dim)
        self.num_actions = positive_int("num_actions", num_actions)
        self.comm_blocked = False

    def initial_state(self, batch_size: int, num_agents: int) -> State:  # pragma: no cover
        raise NotImplementedError

    def state_shapes(self) -> List[Tuple[int, ...]]:
        """The shape of each state entry after its ``[B, N]``: by default an LSTM's ``(h, c)``
        of ``hidden_size`` each."""
        return [(self.hidden_size,), (self.hidden_size,)]

    def forward(self, obs: Tensor, state: State, alive: Optional[Tensor] = None,
                aux_actions: Optional[Tensor] = None) -> PolicyOutput:
        """One step of every agent in every environment. This one serves the policies that
        define ``recur`` and ``readout``: the inputs checked, then ``readout`` after ``recur``.
        The others override it."""
        alive = self.check_inputs(obs, alive)
        check_state(state, obs.shape[0], obs.shape[1], self.state_shapes())
        return self.recur_and_readout(obs, state, alive)

    def recur_and_readout(self, obs: Tensor, state: State, alive: Tensor) -> PolicyOutput:
        """A whole step of a ``splits_readout`` policy, ``readout`` after ``recur`` (its
        ``forward`` after the input checks)."""
        h, state = self.recur(obs, state, alive)
        return replace(self.readout(h, alive), state=state)

    def recur(self, obs: Tensor, state: State, alive: Tensor) -> Tuple[Tensor, State]:
        """The recurrent part of a step: ``(h, next_state)``, ``h`` [B, N, H] what ``readout``
        reads (only for ``splits_readout`` policies)."""
        raise NotImplementedError(f"{type(self).__name__} does not split its step (splits_readout)")

    def readout(self, h: Tensor, alive: Tensor) -> PolicyOutput:
        """The rest of a step from ``recur``'s ``h``: logits, value and graphs, ``state`` None
        (only for ``splits_readout`` policies)."""
        raise NotImplementedError(f"{type(self).__name__} does not split its step (splits_readout)")

    def reset_state(self, state: State, done: Tensor) -> State:
        """Restart the state from ``initial_state`` where ``done`` is true.

        ``done`` is either [B] (every agent slot of a finished environment) or [B, N] (single
        slots, e.g. a new car that took the slot of one that left: ``info["arrived"]``). The
        other entries are returned as they are, gradient included:
        ``s' = where(done, s_0, s)``."""
        if not state:
            return state
        B, N = state[0].shape[:2]
        mask = done.bool()
        if mask.shape not in ((B,), (B, N)):
            raise ValueError(f"done: expected shape [{B}] or [{B}, {N}], got {list(mask.shape)}")
        if mask.dim() == 1:
            mask = mask.unsqueeze(1).expand(B, N)
        initial = self.initial_state(B, N)
        return tuple(torch.where(mask.view(B, N, *([1] * (s.dim() - 2))), s0.to(s), s)
                     for s, s0 in zip(state, initial))

    @staticmethod
    def detach_state(state: State) -> State:
        return tuple(s.detach() for s in state)

    def check_inputs(self, obs: Tensor, alive: Optional[Tensor]) -> Tensor:
        """Validate ``obs`` [B, N, D] and return ``alive`` as a bool [B, N] (all true if None)."""
        if obs.dim() != 3 or obs.shape[-1] != self.obs_dim:
            raise ValueError(
                f"obs: expected shape [B, N, {self.obs_dim}], got {list(obs.shape)}"
            )
        if alive is None:
            return torch.ones(obs.shape[:2], dtype=torch.bool, device=obs.device)
        if alive.shape != obs.shape[:2]:
            raise ValueError(
                f"alive: expected shape {list(obs.shape[:2])} (B, N of obs), got {list(alive.shape)}"
            )
        return alive.bool()
