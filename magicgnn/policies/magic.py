"""MAGIC: Multi-Agent Graph-attentIon Communication (Niu, Paleja and Gombolay, AAMAS 2021).

Per step (paper §4.1, Fig. 1): observation encoder -> LSTM cell -> message encoder -> L rounds of
(learned Sub-Scheduler + graph-attention Sub-Processor) -> message decoder -> concatenated with the
hidden state -> policy and value heads. The rounds are :class:`magicgnn.nn.CommStack`; its
graphs are hard 0/1 samples whose straight-through gradients let the policy-gradient loss train
the scheduler end to end (paper eq. 8).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import torch
from torch import Tensor, nn

from ..nn import CommStack
from ..nn.candidate_graphs import CandidateGraph
from ..nn.comm_stack import round_defaults
from ..nn.gumbel import edge_entropy, edge_log_prob
from ..nn.magic_options import MagicOptions, build, takes
from . import register
from .base import CommPolicy, PolicyOutput, State
from .comm_ops import BinaryGate
from .._checks import check_bool, positive_int
from ..nn._validation import check_state
from .encoders import RecurrentEncoder
from .heads import ActorCriticHeads

_SCHEDULER_INPUTS = ("message", "hidden")


@register("magic")
class MAGIC(CommPolicy):
    r"""The MAGIC policy, parameters shared across agents.

    .. math::
        h_i^t, c_i^t &= \mathrm{LSTMCell}(W_e o_i + b_e, (h_i^{t-1}, c_i^{t-1})) \\
        m_i^{(0)} &= \text{alive}_i\, e_m(h_i^t) \\
        \{G^{(l)}\}_{l=1}^L &= f_\text{Sched}(m^{(0)}), \qquad
        m^{(l)} = \sigma\big(\mathrm{DiffGAT}^{(l)}(m^{(l-1)}, G^{(l)})\big) \\
        m_i &= e'_m(\text{alive}_i\, m_i^{(L)}), \qquad
        \pi_i = \mathrm{softmax}(W_\pi [h_i^t \| m_i]), \quad V_i = w_V^\top [h_i^t \| m_i]

    with :math:`\sigma` = ELU on every round but the last, :math:`e_m`, :math:`e'_m` optional
    ``Linear(H, H)`` layers (identity when off) and
    :math:`\alpha_{ij} = g_{ij} e^{s_{ij}} / \sum_k g_{ik} e^{s_{ik}}` in each GAT round.
    The heads read :math:`[h \| m]`, the LSTM hidden state and the decoded message (the original
    code's ``cat(hidden_state, comm)``; the cell state is not used).

    Absent agents (``alive`` false) neither send nor receive: their messages are zeroed before
    the stack, the graphs' rows and columns are zeroed, and their received message is zero
    (:math:`e'_m(0)` = its bias when the decoder is on). ``comm_blocked`` skips the stack:
    :math:`m_i = e'_m(0)` and all graphs are zero. ``eval()`` samples the graphs without Gumbel
    noise (argmax); the original code samples at evaluation too.

    ``graphs`` is :math:`(L, B, N, N)`, round :math:`l`'s graph :math:`G^{(l)}` (row = receiver,
    column = sender), 0/1 values carrying the straight-through gradient.

    Args:
        obs_dim (int): observation size :math:`D`.
        num_actions (int): number of discrete actions :math:`A`.
        hidden_size (int, optional): LSTM and message size :math:`H`. (default: :obj:`128`)
        rounds (int, optional): communication rounds :math:`L`. (default: :obj:`2`)
        gat_hidden_size (int, optional): per-head output size of the intermediate GAT rounds
            (the code's ``gat_hid_size``: 32 in Predator-Prey and Traffic Junction, 128 in GRF).
            (default: :obj:`32`)
        heads (int or Sequence[int], optional): GAT heads per round, concatenated in
            intermediate rounds and averaged in the last (PP: ``(4, 1)``, GRF: ``(1, 1)``);
            :obj:`None` means 4 per intermediate round and 1 in the last. (default: :obj:`None`)
        graphs (Sequence, optional): per round ``"learned"`` (its own scheduler head),
            ``"shared"`` (the previous round's graph), ``"complete"`` (Scheduler off, as in
            Traffic Junction) or a fixed ``[N, N]`` tensor. PP: ``("learned", "learned")``,
            GRF: ``("learned", "shared")``, TJ: ``("complete", "complete")``; :obj:`None`
            means every round learned. (default: :obj:`None`)
        scheduler_encoder (bool, optional): GAT encoder in the scheduler, shared by the learned
            heads. (default: :obj:`True`)
        scheduler_encoder_channels (int, optional): its output size. (default: :obj:`32`)
        scheduler_encoder_heads (int, optional): its heads, averaged (PP-5 and GRF: 8, PP-10: 4).
            (default: :obj:`8`)
        directed (bool, optional): directed learned graphs; ``False`` gives exactly symmetric
            ones (the original draws noise per ordered pair, so its "undirected" graphs are
            not symmetric). Every published run is directed. (default: :obj:`True`)
        self_loops (str, optional): ``"keep"`` the scheduler's choice (the code's type 2, PP and
            GRF), ``"add"`` force them (type 1, TJ), ``"remove"`` (type 0). (default: :obj:`"keep"`)
        tau (float, optional): Gumbel-softmax temperature. (default: :obj:`1.0`)
        message_encoder (bool, optional): :math:`e_m` on (GRF). (default: :obj:`False`)
        message_decoder (bool, optional): :math:`e'_m` on (TJ, GRF). (default: :obj:`False`)
        scheduler_input (str, optional): what the scheduler reads: ``"message"``
            :math:`m^{(0)}` (paper eq. 4 and the code) or ``"hidden"`` :math:`h` (the same
            unless ``message_encoder``). (default: :obj:`"message"`)
        attention (str, optional): score of the Sub-Processors' GAT rounds: ``"gat"`` (the
            paper's) or ``"gatv2"`` (Brody et al. 2022; not in the paper). GAT's score is
            monotone in (receiver term + sender term), so on a complete graph every agent ranks
            the senders alike and receives almost the same message; with heads that are linear in
            :math:`[h \| m]` an agent then cannot react to one particular sender (why TJ's
            follower cannot learn to brake behind its yielding leader, docs/results.md).
            (default: :obj:`"gat"`)
        head_hidden (int, optional): a shared hidden layer before the heads,
            :math:`z_i = \tanh(W_z [h_i^t \| m_i] + b_z)` of this size, so the action can depend
            on products of the agent's own state and its message (not in the paper: its heads
            are linear); :obj:`None` keeps the paper's linear heads. (default: :obj:`None`)
        value_input (str, optional): what the value head reads: ``"agent"`` the agent's own
            head input (:math:`[h_i \| m_i]`, or :math:`z_i` with ``head_hidden``; the paper's) or
            ``"mean"``, a centralised critic that also reads its mean over the agents present,
            through a hidden layer of ``value_hidden`` units
            (``magicgnn.policies.heads.ActorCriticHeads``; not in the paper). The actions
            are the same function of the agent's own inputs either way. (default: :obj:`"agent"`)
        value_hidden (int, optional): the centralised critic's hidden size. (default: :obj:`128`)
        adjacency_grad (str, optional): ``"eq8"`` (the exact gradient of the paper's eq. 8) or
            ``"reference"``: the same forward pass with the original code's gradient in the
            graph (``magicgnn.nn.reference_attention``; labelled, not the paper's equation).
            (default: :obj:`"eq8"`)
        edge_gradient (str, optional): how the learned graphs are trained:
            ``"straight_through"`` (the paper: the Gumbel-softmax's backward pass, through the
            processors) or ``"reinforce"`` (not in the paper): the graphs carry no gradient, and
            each agent's ``aux_log_prob`` is the log-probability of the edges it *receives* on,
            :math:`\sum_{l,j} \log p(g^{(l)}_{ij})` over the learned rounds, so the trainer's
            policy-gradient loss credits an edge with the receiver's advantage (the one whose
            return a message changes; in Predator-Prey a sender on the prey gains nothing from
            being heard). ``aux_entropy`` is those edges' Bernoulli entropy.
            (default: :obj:`"straight_through"`)
        send_gate (bool, optional): a per-agent send gate before the schedulers (not in the
            paper; IC3Net's gate, decided in the same step): each alive agent draws
            :math:`\gamma_j \sim \mathrm{softmax}(W_\gamma h_j^t + b_\gamma)` and every
            learned or complete round's graph keeps sender :math:`j`'s column only if
            :math:`\gamma_j = 1`, :math:`G_{ij} \gamma_j` (the diagonal included; a fixed
            graph is left as given). The gate is an action: its log-probability and entropy go
            to the sender's ``aux_log_prob`` / ``aux_entropy`` (so the policy-gradient loss
            credits it with the sender's advantage, as IC3Net's trainer does), the decision to
            ``aux_actions``; argmax in ``eval()``. ``edge_probs`` becomes
            :math:`p_{ij} P(\gamma_j = 1)`, the probability that the message is sent, so a
            communication budget acts on the gate too. The scheduler still decides *to whom*;
            the gate decides *when* with one decision per agent instead of one per pair.
            (default: :obj:`False`)
        gate_credit (str, optional): whose advantage trains the send gate: ``"sender"`` (its
            own, IC3Net's) or ``"team"``: every alive agent's ``aux_log_prob`` holds the mean
            of the alive senders' gate log-probabilities, :math:`\frac{1}{n}\sum_j \log
            \pi(\gamma_j)`, so the loss :math:`-\sum_i A_i\, \mathrm{aux}_i` credits each
            gate with the mean advantage of the team, whose return a message changes (the
            receivers'). (default: :obj:`"sender"`)
        candidate_graph (str, optional): who *may* talk to whom, rebuilt from the agents'
            positions at every step (:class:`~magicgnn.nn.CandidateGraph`): ``"radius:R"``
            (a communication range), ``"knn:K"`` or ``"complete"``; :obj:`None` (the paper):
            every alive pair. With one, the communication runs in the sparse form on the
            candidate edges only, the schedulers' encoder included, so no information crosses
            the candidate graph and the cost is linear in its edges; ``forward`` then needs
            ``positions`` :math:`(B, N, 2)` (the envs' ``info["positions"]``), and the output's
            ``candidate_edges`` :math:`(B)` counts the candidate edges (the denominator of the
            density over candidates). ``graphs`` and ``edge_probs`` are then the candidate
            edges' weights :math:`(L, E)` on ``out.edge_index`` :math:`(2, E)` (memory linear in
            the edges; ``magicgnn.nn.candidate_graphs.to_dense`` scatters them to
            :math:`(L, B, N, N)`). (default: :obj:`None`)
        attention_prune (float, optional): attention pruning (not in the paper), meant for a
            trained model at evaluation: in every learned, shared and complete round an edge
            :math:`j \to i` of the scheduler's graph is dropped where every head's attention
            :math:`\alpha_{ij} < \tau`, and the round's attention is renormalised over the
            edges kept; ``graphs`` are the graphs actually used. 0 is off. Dense form only.
            (default: :obj:`0.0`)
        attention_topk (int, optional): the same pruning by rank: each receiver keeps only the
            ``k`` senders (itself included) it attends to most in that round (the maximum over
            heads), so a round's density is at most :math:`k / N`. 0 is off. (default: :obj:`0`)

    Shapes:
        - **input:** obs :math:`(B, N, D)`, state ``(h, c)`` each :math:`(B, N, H)`,
          alive :math:`(B, N)` bool, positions :math:`(B, N, 2)` (with ``candidate_graph``)
        - **output:** logits :math:`(B, N, A)`, value :math:`(B, N)`, graphs :math:`(L, B, N, N)`,
          edge_probs :math:`(L, B, N, N)` (:math:`P(g_{ij} = 1)` with gradient; zeros when
          ``comm_blocked``). With ``candidate_graph``: graphs and edge_probs :math:`(L, E)` on
          the step's candidate edges, ``edge_index`` :math:`(2, E)` (memory linear in the
          edges; :func:`magicgnn.nn.candidate_graphs.to_dense` for the dense form)
    """

    splits_readout = True  # the LSTM reads the observation only: recur + readout (CommPolicy)

    @takes(MagicOptions)
    def __init__(self, obs_dim: int, num_actions: int, *args, **kwargs):
        """The options are :class:`~magicgnn.nn.magic_options.MagicOptions`' fields (above)."""
        super().__init__(obs_dim, num_actions)
        o = build(MagicOptions, "MAGIC", *args, **kwargs)
        self.candidates = None if o.candidate_graph is None else CandidateGraph(o.candidate_graph)
        self.hidden_size = H = positive_int("hidden_size", o.hidden_size)
        positive_int("rounds", o.rounds)
        positive_int("gat_hidden_size", o.gat_hidden_size)
        heads, graphs = round_defaults(o.rounds, o.heads, o.graphs)
        if o.scheduler_input not in _SCHEDULER_INPUTS:
            raise ValueError(f"scheduler_input: expected one of {_SCHEDULER_INPUTS}, "
                             f"got {o.scheduler_input!r}")
        self.scheduler_input = o.scheduler_input
        self.core = RecurrentEncoder(obs_dim, H)
        self.message_encoder = nn.Linear(H, H) if check_bool("message_encoder", o.message_encoder) else None
        self.message_decoder = nn.Linear(H, H) if check_bool("message_decoder", o.message_decoder) else None
        self.comm = self._comm_stack(o, heads, graphs)
        self._set_pruning(o.attention_prune, o.attention_topk)
        self.send_gate = BinaryGate(H) if check_bool("send_gate", o.send_gate) else None
        if o.gate_credit not in ("sender", "team"):
            raise ValueError(f"gate_credit: expected 'sender' or 'team', got {o.gate_credit!r}")
        self.gate_credit = o.gate_credit
        if self.send_gate is not None and self.comm.edge_gradient == "reinforce":
            # the edges' REINFORCE term would need the graphs before the gate: not offered
            raise ValueError("send_gate: not available with edge_gradient='reinforce' "
                             "(use the straight-through edges)")
        self.head_trunk = None
        if o.head_hidden is not None:
            self.head_trunk = nn.Sequential(
                nn.Linear(2 * H, positive_int("head_hidden", o.head_hidden)), nn.Tanh())
        self.heads = ActorCriticHeads(2 * H if o.head_hidden is None else o.head_hidden,
                                      num_actions, value_input=o.value_input,
                                      value_hidden=o.value_hidden)

    def _comm_stack(self, o: MagicOptions, heads, graphs) -> CommStack:
        """The rounds: dense, or sparse on the candidate edges when a ``candidate_graph`` is set."""
        return CommStack(o.hidden_size, o.hidden_size, rounds=o.rounds,
                         hidden_channels=o.gat_hidden_size, heads=heads, graphs=graphs,
                         scheduler_encoder=check_bool("scheduler_encoder", o.scheduler_encoder),
                         scheduler_encoder_channels=o.scheduler_encoder_channels,
                         scheduler_encoder_heads=o.scheduler_encoder_heads,
                         directed=check_bool("directed", o.directed), self_loops=o.self_loops,
                         tau=o.tau, activation="elu", dropout=0.0,
                         form="dense" if self.candidates is None else "sparse",
                         attention=o.attention, adjacency_grad=o.adjacency_grad,
                         edge_gradient=o.edge_gradient)

    def _set_pruning(self, attention_prune, attention_topk) -> None:
        """Checks the attention-pruning options and hands them to the stack (dense form only)."""
        if not (isinstance(attention_prune, (int, float)) and 0.0 <= attention_prune < 1.0):
            raise ValueError(f"attention_prune: expected a number in [0, 1), got {attention_prune!r}")
        if not (isinstance(attention_topk, int) and not isinstance(attention_topk, bool)
                and attention_topk >= 0):
            raise ValueError(f"attention_topk: expected an int >= 0, got {attention_topk!r}")
        if (attention_prune or attention_topk) and self.candidates is not None:
            raise ValueError("attention_prune / attention_topk: not available with a "
                             "candidate_graph (dense form only)")
        self.comm.prune_attention = float(attention_prune)
        self.comm.prune_topk = attention_topk

    @property
    def rounds(self) -> int:
        return self.comm.rounds

    @property
    def uses_positions(self) -> bool:
        """Whether ``forward`` needs ``positions`` (a ``candidate_graph`` is set)."""
        return self.candidates is not None

    def initial_state(self, batch_size: int, num_agents: int) -> State:
        return self.core.initial_state(batch_size, num_agents)

    def recur(self, obs: Tensor, state: State, alive: Tensor):
        h, c = self.core.encode_step(obs, state[0], state[1])  # [B, N, H]
        return h, (h, c)

    def forward(self, obs: Tensor, state: State, alive: Optional[Tensor] = None,
                aux_actions: Optional[Tensor] = None,
                positions: Optional[Tensor] = None) -> PolicyOutput:
        """One step; ``aux_actions`` re-evaluates given send-gate decisions (PPO's replay);
        ``positions`` :math:`(B, N, 2)` feed the ``candidate_graph``."""
        if aux_actions is not None and self.send_gate is None:
            raise ValueError("aux_actions: this MAGIC has no send gate (send_gate=False)")
        alive = self.check_inputs(obs, alive)
        check_state(state, obs.shape[0], obs.shape[1], self.state_shapes())
        self.check_positions(positions, obs.shape[0], obs.shape[1])
        h, state = self.recur(obs, state, alive)
        given = {k: v for k, v in (("aux_actions", aux_actions), ("positions", positions))
                 if v is not None}  # readout's own defaults otherwise
        return replace(self.readout(h, alive, **given), state=state)

    def check_positions(self, positions: Optional[Tensor], B: int, N: int) -> None:
        """``positions`` are given exactly when a ``candidate_graph`` needs them, as
        :math:`(B, N, D)` floats."""
        if self.candidates is None:
            if positions is not None:
                raise ValueError("positions: this MAGIC has no candidate_graph to build from them")
            return
        if positions is None:
            raise ValueError(f"positions: MAGIC(candidate_graph={self.candidates.spec!r}) needs "
                             f"the agents' positions [B, N, 2] at every step (the env's "
                             f"info['positions'])")
        if (not isinstance(positions, Tensor) or positions.dim() != 3
                or tuple(positions.shape[:2]) != (B, N) or not positions.is_floating_point()):
            shape = tuple(positions.shape) if isinstance(positions, Tensor) else type(positions).__name__
            raise ValueError(f"positions: expected a float tensor of shape [{B}, {N}, D] "
                             f"(B, N of obs), got {shape}")

    def readout(self, h: Tensor, alive: Tensor, aux_actions: Optional[Tensor] = None,
                positions: Optional[Tensor] = None) -> PolicyOutput:
        """The send gate, the rounds and the heads on the LSTM output ``h`` :math:`(B, N, H)`."""
        B, N, _ = h.shape
        candidates = edge_index = None
        if self.candidates is not None and not self.comm_blocked:
            edge_index = self.candidates(positions.to(h.dtype), alive)
            candidates = torch.bincount(edge_index[1] // N, minlength=B)  # [B] per environment
        gate = gate_actions = gate_log_prob = gate_entropy = None
        if self.send_gate is not None and not self.comm_blocked:
            gate, gate_actions, gate_log_prob, gate_entropy = self.send_gate(
                h, deterministic=not self.training, actions=aux_actions)
            gate = gate * alive.to(h.dtype)  # [B, N]: 1 = agent j sends this step
        if self.comm_blocked and self.candidates is not None:  # no edges at all
            m, edge_index = torch.zeros_like(h), torch.zeros(2, 0, dtype=torch.long, device=h.device)
            graphs = probs = h.new_zeros(self.rounds, 0)
        elif self.comm_blocked:
            m = torch.zeros_like(h)
            graphs = probs = h.new_zeros(self.rounds, B, N, N)
        else:
            m, graphs, probs = self._communicate(h, alive, gate, edge_index)
        if self.message_decoder is not None:
            m = self.message_decoder(m)
        z = torch.cat([h, m], dim=-1)  # [B, N, 2H]
        if self.head_trunk is not None:
            z = self.head_trunk(z)  # [B, N, head_hidden]
        logits, value = self.heads(z, alive)
        aux_log_prob, aux_entropy = self._aux_terms(graphs, probs, alive.to(h.dtype),
                                                    gate_log_prob, gate_entropy, edge_index)
        return PolicyOutput(logits=logits, value=value, state=None, graphs=graphs,
                            edge_probs=probs, aux_log_prob=aux_log_prob, aux_entropy=aux_entropy,
                            aux_actions=gate_actions, candidate_edges=candidates,
                            edge_index=edge_index)

    def _communicate(self, h: Tensor, alive: Tensor, gate: Optional[Tensor],
                     edge_index: Optional[Tensor]):
        r"""The received messages :math:`m^{(L)}` :math:`(B, N, H)`, the graphs and the edge
        probabilities (dense :math:`(L, B, N, N)`, or :math:`(L, E)` on a candidate
        ``edge_index``; with a send gate :math:`p_{ij} P(\gamma_j = 1)`)."""
        B, N, _ = h.shape
        m0 = h if self.message_encoder is None else self.message_encoder(h)
        # everyone alive (always in Predator-Prey): no mask, so the stack skips its masking
        # multiplies (by ones: the same values and gradients); one host sync on CPU
        mask = None if bool(alive.all()) else alive
        a = None if mask is None else alive.to(h.dtype).unsqueeze(-1)  # [B, N, 1]
        if mask is not None:
            m0 = m0 * a  # absent agents send nothing
        sched_in = None
        if self.scheduler_input == "hidden":
            sched_in = h if mask is None else h * a
        # absent agents receive nothing: the stack's last (dense) GAT round already zeroes
        # their output rows, so no extra ``m * a`` multiply (and its backward) is needed
        # (_trusted: m0 and sched_in are this policy's own activations; the hot path skips
        # the layers' finiteness checks, a host sync each)
        m, graphs, probs = self.comm(m0, mask=mask, scheduler_input=sched_in,
                                     deterministic=not self.training, return_probs=True,
                                     sender_gate=gate, edge_index=edge_index,
                                     _trusted=True)  # [B, N, H], [L, B, N, N] or [L, E] x 2
        if gate is not None:
            # P(message sent) = P(edge) P(gate open), with gradient into both
            p_send = torch.softmax(self.send_gate.head(h), dim=-1)[..., 1] * alive.to(h.dtype)
            gated = [l for l, k in enumerate(self.comm.graph_kinds) if k != "fixed"]
            if edge_index is None:
                scale = h.new_ones(self.rounds, B, 1, N)
                scale[gated] = p_send.unsqueeze(1)
            else:  # each edge's sender
                scale = h.new_ones(self.rounds, edge_index.size(1))
                scale[gated] = p_send.reshape(-1)[edge_index[0]]
            probs = probs * scale
        return m, graphs, probs

    def _aux_terms(self, graphs: Tensor, probs: Tensor, live: Tensor,
                   gate_log_prob: Optional[Tensor], gate_entropy: Optional[Tensor],
                   edge_index: Optional[Tensor] = None):
        r"""``aux_log_prob`` and ``aux_entropy`` :math:`(B, N)` (or ``None``): the received learned
        edges' under ``edge_gradient="reinforce"``, plus the send gate's (``live``: alive as 0/1)."""
        aux_log_prob = aux_entropy = None
        if self.comm.edge_gradient == "reinforce" and not self.comm_blocked:
            # the learned rounds only: a shared round reuses its graph, a fixed one has p = g
            learned = [l for l, k in enumerate(self.comm.graph_kinds) if k == "learned"]
            g, p = graphs[learned], probs[learned]  # [L', B, N, N] or [L', E]
            lp, ent = edge_log_prob(g, p), edge_entropy(p)
            if edge_index is None:  # [B, N]: row i = receiver
                aux_log_prob, aux_entropy = lp.sum(dim=(0, 3)), ent.sum(dim=(0, 3))
            else:  # summed into each edge's receiver node b N + i
                per_node = lambda x: live.new_zeros(live.numel()).index_add(  # noqa: E731
                    0, edge_index[1], x.sum(0)).view_as(live)
                aux_log_prob, aux_entropy = per_node(lp), per_node(ent)
        if gate_log_prob is not None:
            # the gate is the sender's action: credited with the sender's own advantage, or
            # (team) each alive agent carries the mean gate log-prob: the team's mean advantage
            gate_term = gate_log_prob * live
            if self.gate_credit == "team":
                n = live.sum(-1, keepdim=True).clamp_min(1.0)
                gate_term = (gate_term.sum(-1, keepdim=True) / n) * live
            aux_log_prob = gate_term + (0.0 if aux_log_prob is None else aux_log_prob)
            aux_entropy = gate_entropy * live + (0.0 if aux_entropy is None else aux_entropy)
        return aux_log_prob, aux_entropy

    def __repr__(self) -> str:
        kinds = tuple(self.comm.graph_kinds)
        learned = [s for s in self.comm.schedulers.values() if hasattr(s, "encoder")]
        enc = learned[0].encoder is not None if learned else False
        return (f"MAGIC({self.obs_dim}, {self.num_actions}, hidden_size={self.hidden_size}, "
                f"rounds={self.rounds}, heads={self.comm.heads}, graphs={kinds}, "
                f"scheduler_encoder={enc}, message_encoder={self.message_encoder is not None}, "
                f"message_decoder={self.message_decoder is not None}"
                + (", attention='gatv2'" if self.comm.attention == "gatv2" else "")
                + (f", adjacency_grad={self.comm.adjacency_grad!r}"
                   if self.comm.adjacency_grad != "eq8" else "")
                + (f", edge_gradient={self.comm.edge_gradient!r}"
                   if self.comm.edge_gradient != "straight_through" else "")
                + (", send_gate=True" if self.send_gate is not None else "")
                + (", gate_credit='team'" if self.gate_credit == "team" else "")
                + (f", candidate_graph={self.candidates.spec!r}" if self.candidates else "")
                + (f", attention_prune={self.comm.prune_attention:g}" if self.comm.prune_attention else "")
                + (f", attention_topk={self.comm.prune_topk}" if self.comm.prune_topk else "")
                + (f", head_hidden={self.head_trunk[0].out_features}" if self.head_trunk else "")
                + self.heads.repr_options() + ")")
