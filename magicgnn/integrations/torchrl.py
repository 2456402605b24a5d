r"""MAGIC's communication stack as a TorchRL module (``pip install "magicgnn[benchmarl]"``).

Per-agent observations ``[*batch, N, D]`` go through an encoder, a :class:`magicgnn.nn.CommStack`
(learned Scheduler + DiffGAT rounds, or complete / fixed graphs) and a head, as in MAGIC
(Niu, Paleja and Gombolay, AAMAS 2021, §4.1):

.. math::
    h_i &= \tanh(W_e o_i + b_e) \quad\text{(feed-forward)} \qquad\text{or}\qquad
    h_i^t, c_i^t = \mathrm{LSTMCell}(W_e o_i^t + b_e, (h_i^{t-1}, c_i^{t-1})) \\
    m, \{G^{(l)}\}_{l=1}^{L} &= \mathrm{CommStack}(h) \\
    y_i &= W_y [h_i \,\|\, m_i] + b_y \quad\text{(decentralised)}, \qquad
    y = W_y\, \tfrac{1}{N} \textstyle\sum_i [h_i \,\|\, m_i] + b_y \quad\text{(centralised)}

* :class:`MagicComm`: the plain ``nn.Module`` on tensors (one step, or a ``[B, T]`` sequence);
* :class:`MagicCommModule`: a :class:`tensordict.nn.TensorDictModuleBase` reading and writing
  tensordict keys. The graphs of the step are written to ``graph_key`` (default
  ``("agents", "comm_graph")``), shape ``[*batch, N, L, N]``: entry ``[..., i, l, j]`` is 1
  when agent ``i`` receives from agent ``j`` in round ``l`` (detached, for logging). The
  recurrent form carries its state in the tensordict as TorchRL's ``LSTMModule`` does: it reads
  ``hidden_keys`` and ``"is_init"``, zeroes the state where ``is_init`` is true and writes the new
  state to ``("next", *hidden_key)``; under :func:`torchrl.modules.set_recurrent_mode` it runs
  over the last batch dimension as time, starting from the state stored at the first step.

With ``share_params=False`` the encoder, the LSTM and the head have one set of weights per agent
(batched, no loop over agents); the communication stack is one set of weights for the group, as
a graph layer's weights are shared by its nodes. In training the learned graphs are Gumbel
samples; under a deterministic exploration type (``ExplorationType.DETERMINISTIC`` / ``MODE`` /
``MEAN``, e.g. BenchMARL's evaluation) and in ``eval()`` they are the argmax graphs.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import torch

from .._checks import MUST_BE, positive_int
from .._optional import require_all

# one line naming the extra, not a raw import error (python -m: that line and exit status 2)
require_all(("tensordict", "torchrl"), "benchmarl", "magicgnn.integrations.torchrl",
            as_script=__name__ == "__main__")

from tensordict import TensorDictBase  # noqa: E402
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from ..nn import CandidateGraph, CommStack
from ..nn.comm_budget import CommBudget, add_loss_gradient
from ..nn.comm_stack import round_defaults
from ..nn.magic_options import MagicCommOptions, build, takes

State = Tuple[Tensor, Tensor]
_DETERMINISTIC_TYPES = ("deterministic", "mode", "mean", "median")


def graphs_deterministic() -> bool:
    """True under a deterministic TorchRL exploration type (the graphs are then argmax ones)."""
    from torchrl.envs.utils import exploration_type

    kind = exploration_type()
    value = getattr(kind, "value", kind)
    return value is not None and str(value).lower() in _DETERMINISTIC_TYPES


class AgentLinear(nn.Module):
    r"""``y_i = W_i x_i + b_i`` over ``[..., N, C_in]``: one weight for all agents (``groups=1``)
    or one per agent (``groups=N``, batched with an einsum). Initialised as ``nn.Linear``."""

    def __init__(self, in_features: int, out_features: int, groups: int = 1, bias: bool = True):
        super().__init__()
        self.in_features, self.out_features, self.groups = in_features, out_features, groups
        self.weight = nn.Parameter(torch.empty(groups, out_features, in_features))
        self.bias = nn.Parameter(torch.empty(groups, out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self):
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)  # nn.Linear's default range
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        if self.groups == 1:
            b = None if self.bias is None else self.bias[0]
            return nn.functional.linear(x, self.weight[0], b)
        y = torch.einsum("...ni,noi->...no", x, self.weight)
        return y if self.bias is None else y + self.bias

    def extra_repr(self) -> str:
        return f"{self.in_features}, {self.out_features}, groups={self.groups}"


class MagicComm(nn.Module):
    r"""Encoder -> :class:`~magicgnn.nn.CommStack` -> head over ``[*batch, N, D]``; see the
    module docstring for the formula.

    Args:
        in_features (int): observation size :math:`D` per agent.
        out_features (int): output size per agent (or of the pooled output if ``centralised``).
        n_agents (int, optional): :math:`N`; needed when ``share_params`` is false.
        hidden_size (int): encoder / LSTM / message size :math:`H`. (default: 128)
        recurrent (bool): LSTM core (else ``tanh(Linear)``). (default: False)
        rounds (int): communication rounds :math:`L`. (default: 2)
        gat_hidden_size (int): per-head size of the intermediate GAT rounds. (default: 32)
        heads (Sequence[int], optional): heads per round; ``None``: 4 per intermediate round, 1
            in the last.
        graphs (Sequence, optional): per round ``"learned"``, ``"shared"``, ``"complete"`` or a
            fixed ``[N, N]`` tensor; ``None``: every round learned.
        scheduler_encoder, scheduler_encoder_channels, scheduler_encoder_heads: as
            :class:`~magicgnn.nn.CommStack`.
        directed, self_loops, tau, attention, adjacency_grad: as :class:`~magicgnn.nn.CommStack`
            (``adjacency_grad="reference"``: the original code's gradient of the adjacency).
        comm_cost (float): λ of a communication budget, :math:`\lambda \bar p` with
            :math:`\bar p` the mean edge probability of the learned rounds
            (:mod:`magicgnn.nn.comm_budget`), added to the gradient of every backward pass
            through the output (the forward value is unchanged). (default: 0, none)
        target_density (float, optional): adapt λ by dual ascent so that :math:`\bar p` settles
            here; one dual step per forward pass with gradient (a loss pass), on that pass's
            :math:`\bar p` over every round and pair; λ in the buffer ``comm_lambda`` (so in
            the state dict and checkpoints).
        density_control (str): ``"lambda"`` (dual ascent on λ) or ``"offset"`` (the
            schedulers' ``edge_offset``, no loss term), as the trainer's option of that name.
            (default: ``"lambda"``)
        comm_cost_lr (float): the controller's step. (default: 0.05)
        share_params (bool): one set of encoder / LSTM / head weights for all agents.
            (default: True)
        centralised (bool): mean-pool :math:`[h \| m]` over agents before the head; the output
            then has no agent dimension when ``share_params`` (else one head per agent).
            (default: False)
        candidate_graph (str, optional): who may talk to whom, rebuilt from ``positions`` at
            every call (:class:`~magicgnn.nn.CandidateGraph`: ``"radius:R"``, ``"knn:K"``,
            ``"complete"``, ``"empty"``); every round, the schedulers' encoder included, sees
            only those pairs (the dense form's ``candidates`` mask of
            :class:`~magicgnn.nn.CommStack`). ``None``: every pair. (default: None)

    Shapes:
        - :meth:`forward`: ``obs`` :math:`(*, N, D)`, ``state`` ``(h, c)`` each :math:`(*, N, H)`
          or ``None`` (zeros), ``is_init`` :math:`(*, 1)` bool or ``None``
          -> ``(out, graphs, state)``: ``out`` :math:`(*, N, O)` (or :math:`(*, O)`),
          ``graphs`` :math:`(*, L, N, N)` (row = receiver), ``state`` as given (``None`` if not
          recurrent).
        - :meth:`forward_sequence`: the same with a time dimension after the first batch one,
          ``obs`` :math:`(B, T, N, D)`, ``is_init`` :math:`(B, T, 1)`, ``state`` the one before
          step 0 :math:`(B, N, H)` or ``None``.
    """

    @takes(MagicCommOptions, keyword_only=True)
    def __init__(self, in_features: int, out_features: int, n_agents: Optional[int] = None, *,
                 share_params: bool = True, centralised: bool = False,
                 candidate_graph: Optional[str] = None, **options):
        """``options``: :class:`~magicgnn.nn.magic_options.MagicCommOptions`' fields (above)."""
        super().__init__()
        o = build(MagicCommOptions, "MagicComm", **options)
        self.candidates = None if candidate_graph is None else CandidateGraph(candidate_graph)
        self.in_features = positive_int("in_features", in_features, message=MUST_BE)
        self.out_features = positive_int("out_features", out_features, message=MUST_BE)
        self.hidden_size = H = positive_int("hidden_size", o.hidden_size, message=MUST_BE)
        rounds = positive_int("rounds", o.rounds, message=MUST_BE)
        if not share_params:
            if n_agents is None:
                raise ValueError("n_agents must be given when share_params is False "
                                 "(one set of weights per agent)")
            n_agents = positive_int("n_agents", n_agents, message=MUST_BE)
        self.n_agents = n_agents
        self.recurrent = bool(o.recurrent)
        self.share_params = bool(share_params)
        self.centralised = bool(centralised)
        groups = 1 if share_params else n_agents
        heads, graphs = round_defaults(rounds, o.heads, o.graphs)
        self.encoder = AgentLinear(self.in_features, H, groups)
        if self.recurrent:  # LSTM cell, weights per group: gates = W_ih x + W_hh h + b
            self.cell_ih = AgentLinear(H, 4 * H, groups)
            self.cell_hh = AgentLinear(H, 4 * H, groups, bias=False)
        self.comm = CommStack(H, H, rounds=rounds, hidden_channels=o.gat_hidden_size, heads=heads,
                              graphs=graphs, scheduler_encoder=o.scheduler_encoder,
                              scheduler_encoder_channels=o.scheduler_encoder_channels,
                              scheduler_encoder_heads=o.scheduler_encoder_heads,
                              directed=o.directed, self_loops=o.self_loops, tau=o.tau,
                              activation="elu", form="dense", attention=o.attention,
                              adjacency_grad=o.adjacency_grad)
        self._register_shared_encoder_once()
        self.budget = CommBudget(o.comm_cost, o.target_density, o.comm_cost_lr, o.density_control)
        self.budget.attach(self.comm)
        if self.budget.active and self.comm._first_learned is None:
            raise ValueError("comm_cost / target_density: no round has a learned graph "
                             "(graphs=...), so there are no edge probabilities to budget")
        if self.budget.active:  # (a model without a budget has no such key in its state dict)
            self.register_buffer("comm_lambda", torch.tensor(self.budget.lam, dtype=torch.float64))
        self.last_edge_prob = math.nan  # mean p_ij of the last pass with gradient (for logging)
        # The schedulers draw Gumbel noise: TorchRL's value estimators vmap the value network
        # with randomness="error" unless they find a dropout module in it, so a p=0 dropout
        # (an identity) marks this module as random for them.
        self.random_marker = nn.Dropout(p=0.0)
        head_groups = 1 if (share_params or not centralised) else n_agents
        self.head = AgentLinear(2 * H, self.out_features, groups if not centralised else head_groups)

    def _register_shared_encoder_once(self):
        """The learned heads after the first share its GAT encoder (one module object). TorchRL
        losses list parameters with ``TensorDict.from_module``, which keeps a tied module once per
        path, so BenchMARL's Adam would hold (and step) the encoder once per learned round: the
        later heads keep the encoder as a plain attribute (same object, same parameters, also
        when a loss swaps them in), registered only under the first head."""
        first = self.comm._first_learned
        if first is None:
            return
        shared = self.comm.schedulers[first].encoder
        for key, sched in self.comm.schedulers.items():
            if key != first and getattr(sched, "encoder", None) is shared and shared is not None:
                del sched._modules["encoder"]
                object.__setattr__(sched, "encoder", shared)

    @property
    def rounds(self) -> int:
        return self.comm.rounds

    def initial_state(self, *batch: int, n_agents: int) -> State:
        z = self.encoder.weight.new_zeros(*batch, n_agents, self.hidden_size)
        return z, z.clone()

    # ------------------------------------------------------------------ one step
    def _core(self, obs: Tensor, state: Optional[State]) -> Tuple[Tensor, Optional[State]]:
        e = self.encoder(obs)
        if not self.recurrent:
            return torch.tanh(e), None
        h, c = state
        i, f, g, o = (self.cell_ih(e) + self.cell_hh(h)).chunk(4, dim=-1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, (h, c)

    def _candidates(self, positions: Optional[Tensor], like: Tensor) -> Optional[Tensor]:
        """The dense candidate mask ``[B', N, N]`` of ``positions`` ``[*, N, D]`` (``None``
        without a candidate graph)."""
        if self.candidates is None:
            if positions is not None:
                raise ValueError("positions: this MagicComm has no candidate_graph to build from them")
            return None
        *batch, N, _ = like.shape
        if positions is None:
            raise ValueError(f"positions: MagicComm(candidate_graph={self.candidates.spec!r}) "
                             f"needs the agents' positions [*batch, n_agents, D]")
        if tuple(positions.shape[:-1]) != (*batch, N) or not positions.is_floating_point():
            raise ValueError(f"positions must be a float tensor of shape [*batch, n_agents, D] = "
                             f"{(*batch, N, 'D')} (from obs), got {tuple(positions.shape)}")
        return self.candidates.mask(positions.reshape(-1, N, positions.size(-1)))

    def _communicate(self, h: Tensor, deterministic: Optional[bool],
                     positions: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        *batch, N, H = h.shape
        candidates = self._candidates(positions, h)
        m, graphs, probs = self.comm(h.reshape(-1, N, H), deterministic=deterministic,
                                     candidates=candidates, _trusted=True,
                                     return_probs=True)  # [B', N, H], [L, B', N, N] x2
        z = torch.cat([h, m.view(*batch, N, H)], dim=-1)  # [*, N, 2H]
        z = self._budget(z, probs)
        graphs = graphs.movedim(0, 1).reshape(*batch, self.rounds, N, N)
        if self.centralised:
            pooled = z.mean(dim=-2)  # [*, 2H]
            if self.share_params:
                return self.head(pooled), graphs
            return self.head(pooled.unsqueeze(-2).expand(*batch, N, 2 * H)), graphs
        return self.head(z), graphs

    def _budget(self, z: Tensor, probs: Tensor) -> Tensor:
        """``z`` carrying the communication cost's gradient (see ``comm_cost``), and the dual
        step of ``target_density`` in a pass with gradient."""
        # every round and pair, as the trainer's expected density (all agents of a group live)
        if not self.budget.active or not torch.is_grad_enabled():
            return z
        mean_p = probs.mean()
        self.last_edge_prob = float(mean_p.detach())
        self.budget.lam = float(self.comm_lambda)  # a loaded state dict sets the buffer
        z = add_loss_gradient(z, self.budget.cost(mean_p.reshape(1), 1.0))
        self.budget.update(self.last_edge_prob, self.comm)
        self.comm_lambda.fill_(self.budget.lam)
        return z

    def _check(self, obs: Tensor):
        if obs.dim() < 2 or obs.size(-1) != self.in_features:
            raise ValueError(f"obs must have shape [*batch, n_agents, {self.in_features}] "
                             f"(in_features), got {tuple(obs.shape)}")
        if self.n_agents is not None and obs.size(-2) != self.n_agents:
            raise ValueError(f"obs must have {self.n_agents} agents (n_agents) in dim -2, "
                             f"got shape {tuple(obs.shape)}")
        if not obs.is_floating_point():
            raise ValueError(f"obs must be a floating-point tensor, got {obs.dtype}")

    def _reset(self, state: Optional[State], is_init: Optional[Tensor], like: Tensor) -> State:
        if state is None:
            return self.initial_state(*like.shape[:-2], n_agents=like.size(-2))
        h, c = state
        want = (*like.shape[:-1], self.hidden_size)
        if tuple(h.shape) != want or tuple(c.shape) != want:
            raise ValueError(f"state must be two tensors of shape {want} ([*batch, n_agents, "
                             f"hidden_size]), got {tuple(h.shape)} and {tuple(c.shape)}")
        if is_init is not None:
            keep = ~is_init.reshape(*like.shape[:-2], 1, 1).to(torch.bool)
            h, c = h * keep, c * keep
        return h, c

    def forward(self, obs: Tensor, state: Optional[State] = None,
                is_init: Optional[Tensor] = None, deterministic: Optional[bool] = None,
                positions: Optional[Tensor] = None) -> Tuple[Tensor, Tensor, Optional[State]]:
        self._check(obs)
        if self.recurrent:
            state = self._reset(state, is_init, obs)
        h, state = self._core(obs, state)
        out, graphs = self._communicate(h, deterministic, positions)
        return out, graphs, state

    def forward_sequence(self, obs: Tensor, is_init: Optional[Tensor] = None,
                         state: Optional[State] = None, deterministic: Optional[bool] = None,
                         positions: Optional[Tensor] = None):
        """Runs ``T`` steps of ``obs`` ``[B, T, N, D]``, zeroing the state where
        ``is_init[:, t]``; the communication of all steps is batched after the recurrence.
        Returns ``(out [B, T, ...], graphs [B, T, L, N, N], states (h, c) [B, T, N, H] after
        each step)``."""
        self._check(obs)
        if obs.dim() != 4:
            raise ValueError(f"obs must have shape [B, T, n_agents, {self.in_features}] in "
                             f"sequence form, got {tuple(obs.shape)}")
        if not self.recurrent:
            h, _ = self._core(obs, None)
            out, graphs = self._communicate(h, deterministic, positions)
            return out, graphs, None
        B, T = obs.shape[:2]
        if is_init is not None and tuple(is_init.shape[:2]) != (B, T):
            raise ValueError(f"is_init must have shape [B, T, 1] = {(B, T, 1)}, "
                             f"got {tuple(is_init.shape)}")
        e = self.encoder(obs)  # all steps at once; only the cell is sequential
        x_ih = self.cell_ih(e)
        state = self._reset(state, None, obs[:, 0])
        hs, cs = [], []
        h, c = state
        for t in range(T):  # the recurrence over time (batched over envs and agents)
            if is_init is not None:
                keep = ~is_init[:, t].reshape(B, 1, 1).to(torch.bool)
                h, c = h * keep, c * keep
            i, f, g, o = (x_ih[:, t] + self.cell_hh(h)).chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            hs.append(h)
            cs.append(c)
        h_all, c_all = torch.stack(hs, 1), torch.stack(cs, 1)  # [B, T, N, H]
        out, graphs = self._communicate(h_all, deterministic, positions)
        return out, graphs, (h_all, c_all)


class MagicCommModule(TensorDictModuleBase):
    r""":class:`MagicComm` reading and writing tensordict keys (see the module docstring).

    Args:
        in_features, out_features, n_agents, kwargs: as :class:`MagicComm`.
        in_keys (Sequence): observation key(s), concatenated on the last dimension.
            (default: ``[("agents", "observation")]``)
        out_key: output key. (default: ``("agents", "logits")``)
        graph_key: where the step's graphs go, ``[*batch, N, L, N]``, or ``None`` to skip.
            (default: ``("agents", "comm_graph")``)
        hidden_keys (tuple): two keys, the recurrent state ``(h, c)``, each
            ``[*batch, N, H]``. (default: ``(("agents", "magic_h"), ("agents", "magic_c"))``)
        recurrent_mode (bool): default of the sequence form when no
            :func:`torchrl.modules.set_recurrent_mode` context is open. (default: False)

    Example::

        module = MagicCommModule(obs_dim, n_actions, recurrent=True)
        env = TransformedEnv(env, Compose(InitTracker(), module.make_tensordict_primer()))
        td = module(env.reset())  # writes ("agents", "logits"), ("agents", "comm_graph"), next h/c
    """

    def __init__(self, in_features: int, out_features: int, n_agents: Optional[int] = None, *,
                 in_keys: Sequence = (("agents", "observation"),),
                 out_key=("agents", "logits"), graph_key=("agents", "comm_graph"),
                 hidden_keys=(("agents", "magic_h"), ("agents", "magic_c")),
                 is_init_key="is_init", recurrent_mode: bool = False, **kwargs):
        super().__init__()
        self.net = MagicComm(in_features, out_features, n_agents, **kwargs)
        if isinstance(in_keys, (str, tuple)) and not (isinstance(in_keys, tuple) and
                                                       all(isinstance(k, tuple) for k in in_keys)):
            in_keys = [in_keys]
        self.obs_keys = list(in_keys)
        if not self.obs_keys:
            raise ValueError("in_keys must name at least one observation key")
        self.out_key, self.graph_key = out_key, graph_key
        self.hidden_keys = tuple(hidden_keys) if self.net.recurrent else ()
        self.is_init_key = is_init_key
        self._recurrent_mode = bool(recurrent_mode)
        self.in_keys = self.obs_keys + ([is_init_key, *self.hidden_keys] if self.net.recurrent else [])
        self.out_keys = [out_key] + ([graph_key] if graph_key is not None else []) + \
            [("next", *_tuple(k)) for k in self.hidden_keys]

    @property
    def recurrent_mode(self) -> bool:
        from torchrl.modules import recurrent_mode

        mode = recurrent_mode()
        return self._recurrent_mode if mode is None else bool(mode)

    def make_tensordict_primer(self):
        """A :class:`torchrl.envs.TensorDictPrimer` that puts zero recurrent states in the
        environment's reset and step outputs (add it with ``InitTracker``)."""
        from torchrl.data import Composite, Unbounded
        from torchrl.envs import TensorDictPrimer

        if not self.net.recurrent:
            raise ValueError("make_tensordict_primer: the module is not recurrent (recurrent=False)")
        if self.net.n_agents is None:
            raise ValueError("make_tensordict_primer needs n_agents (the state is [n_agents, H])")
        spec = Composite({k: Unbounded(shape=(self.net.n_agents, self.net.hidden_size))
                          for k in self.hidden_keys})
        return TensorDictPrimer(spec, reset_key="_reset", expand_specs=True)

    def _obs(self, td: TensorDictBase) -> Tensor:
        xs = [td.get(k) for k in self.obs_keys]
        return xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = self._obs(tensordict)
        det = True if graphs_deterministic() else None
        net = self.net
        if net.recurrent and self.recurrent_mode:
            lead = obs.shape[:-3]  # [*B, T, N, D] -> [B', T, N, D]
            flat = obs.reshape(-1, *obs.shape[-3:])
            is_init = tensordict.get(self.is_init_key, None)
            if is_init is not None:
                is_init = is_init.reshape(flat.shape[0], flat.shape[1], -1)
            h0 = tensordict.get(self.hidden_keys[0], None)
            state = None
            if h0 is not None:  # the state stored at the first step of each sequence
                c0 = tensordict.get(self.hidden_keys[1])
                state = (h0.reshape(flat.shape[0], *h0.shape[-3:])[:, 0],
                         c0.reshape(flat.shape[0], *c0.shape[-3:])[:, 0])
            out, graphs, (h, c) = net.forward_sequence(flat, is_init, state, deterministic=det)
            out = out.reshape(*lead, *out.shape[1:])
            graphs = graphs.reshape(*lead, *graphs.shape[1:])
            h, c = h.reshape(*lead, *h.shape[1:]), c.reshape(*lead, *c.shape[1:])
        else:
            state = None
            if net.recurrent:
                h0 = tensordict.get(self.hidden_keys[0], None)
                if h0 is not None:
                    state = (h0, tensordict.get(self.hidden_keys[1]))
            is_init = tensordict.get(self.is_init_key, None) if net.recurrent else None
            out, graphs, state = net(obs, state, is_init, deterministic=det)
            h, c = state if state is not None else (None, None)
        tensordict.set(self.out_key, out)
        if self.graph_key is not None:
            tensordict.set(self.graph_key, graphs.detach().transpose(-3, -2))  # [*, N, L, N]
        if net.recurrent:
            tensordict.set(("next", *_tuple(self.hidden_keys[0])), h)
            tensordict.set(("next", *_tuple(self.hidden_keys[1])), c)
        return tensordict


def _tuple(key) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


__all__ = ["MagicComm", "MagicCommModule", "AgentLinear", "graphs_deterministic"]
