r"""MAGIC's communication stack as a BenchMARL model (``pip install "magicgnn[benchmarl]"``).

:class:`MagicConfig` is a BenchMARL ``ModelConfig``; its model, :class:`MagicModel`, runs
:class:`magicgnn.integrations.torchrl.MagicComm` (encoder -> learned Scheduler + DiffGAT rounds
-> head, the formula is in that module) over one agent group. Select it like any BenchMARL
model::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from magicgnn.integrations.benchmarl import MagicConfig

    experiment = Experiment(task=VmasTask.BALANCE.get_from_yaml(),
                            algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MagicConfig.get_from_yaml(),          # the actor
                            critic_model_config=MagicConfig.get_from_yaml(),   # or MlpConfig
                            seed=0, config=ExperimentConfig.get_from_yaml())
    experiment.run()

or from the command line (BenchMARL's own ``benchmarl/run.py`` only knows its built-in models,
so this module is the entry point; it registers ``magic`` and adds its config folder to hydra's
search path)::

    python -m magicgnn.integrations.benchmarl algorithm=mappo task=vmas/balance \
        model=layers/magic model@critic_model=layers/magic model.hidden_size=64

Works as the actor of on- and off-policy algorithms (the head is linear, so continuous
``loc/scale`` and discrete logits or Q-values alike) and as a decentralised (IPPO) or
centralised (MAPPO) critic, with parameter sharing on or off. The graphs of every forward pass
are written to ``(group, "comm_graph")`` (the critic's to ``(group, "critic_comm_graph")``),
``[*batch, N, L, N]``, and :class:`MagicGraphLogger` logs their density per round. The actor
stores the Gumbel draws of a collection step under ``(group, "magic_noise")`` and the loss pass
replays them, so PPO's re-evaluated policy uses the collection's graphs.

Not supported (a one-line ``ValueError`` names the case): inputs without the agent dimension
(a task's global ``state`` fed to a centralised critic: use another ``critic_model_config``),
inputs with more than one feature dimension (images: put a CNN first in a
``SequenceModelConfig``), and agent groups whose size differs from the spec. Communication is
within one agent group (BenchMARL builds one model per group).
"""
from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass, fields
from typing import Optional, Sequence

import torch

from .._optional import require_all

# one line naming the extra, not a raw import error (python -m: that line and exit status 2)
require_all(("tensordict", "torchrl", "benchmarl"), "benchmarl", "magicgnn.integrations.benchmarl",
            as_script=__name__ == "__main__")

from tensordict import TensorDictBase  # noqa: E402
from torch import Tensor
from tensordict.utils import unravel_key_list
from torchrl.data import Composite, Unbounded

from benchmarl.experiment.callback import Callback
from benchmarl.models import model_config_registry
from benchmarl.models.common import Model, ModelConfig, parse_model_config
from benchmarl.utils import _read_yaml_config

from ..nn.magic_options import MagicCommOptions
from ..nn.noise_tape import NoiseTape
from .torchrl import MagicComm, graphs_deterministic

#: the folder holding ``model/layers/magic.yaml`` (hydra's search path entry for this model)
CONF_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "conf")
#: ``model/layers/magic.yaml``, the file MagicConfig.get_from_yaml() reads by default
YAML_PATH = os.path.join(CONF_DIR, "model", "layers", "magic.yaml")

_FIELDS = tuple(f.name for f in fields(MagicCommOptions))  # MagicComm's options
# who may talk to whom: BenchMARL's GnnConfig fields, with their meaning
_TOPOLOGY_FIELDS = ("topology", "edge_radius", "position_key", "exclude_pos_from_node_features")
_TOPOLOGIES = ("full", "empty", "from_pos")


def _candidate_graph(topology, edge_radius, position_key, exclude_pos_from_node_features):
    """The :class:`~magicgnn.nn.CandidateGraph` spec of BenchMARL's topology fields (``None``:
    every pair), with their checks."""
    if topology not in _TOPOLOGIES:
        raise ValueError(f"MagicConfig topology must be one of {_TOPOLOGIES}, got {topology!r}")
    if topology == "from_pos":
        if position_key is None:
            raise ValueError("MagicConfig topology 'from_pos' needs position_key (the input key "
                             "holding the agents' positions)")
        if not (isinstance(edge_radius, (int, float)) and edge_radius > 0):
            raise ValueError(f"MagicConfig topology 'from_pos' needs edge_radius > 0, got "
                             f"{edge_radius!r}")
        return f"radius:{float(edge_radius)}"
    if exclude_pos_from_node_features and position_key is None:
        raise ValueError("MagicConfig exclude_pos_from_node_features needs position_key")
    return None if topology == "full" else "empty"


class MagicModel(Model):
    """The BenchMARL model of :class:`MagicConfig` (built by BenchMARL, not by hand).

    Reads the concatenated input keys ``[*batch, N, F]``, writes ``out_key``
    (``[*batch, N, O]``, or ``[*batch, O]`` for a centralised critic sharing parameters), the
    graphs to ``graph_key`` and, when recurrent, the state to ``("next", group, "_magic_h_k")``
    / ``..._c_k``. Recurrent semantics are BenchMARL's ``Lstm``'s: with the state in the input
    (collection) one step; without it (the loss, a critic) a ``[B, T]`` sequence from a zero
    state, reset where ``is_init``.
    """

    def __init__(self, **kwargs):
        options = {k: kwargs.pop(k) for k in _FIELDS}
        topology = {k: kwargs.pop(k) for k in _TOPOLOGY_FIELDS}
        super().__init__(**kwargs)
        candidate_graph = _candidate_graph(**topology)
        self.obs_keys = list(self.in_keys)
        self.position_key = None  # the full input key of the positions
        if topology["position_key"] is not None:
            found = [k for k in self.in_keys if _leaf(k) == topology["position_key"]]
            if not found:
                raise ValueError(f"MagicConfig position_key {topology['position_key']!r} is none "
                                 f"of the model's input keys {list(self.in_keys)}")
            self.position_key = found[0]
            if topology["exclude_pos_from_node_features"]:
                self.obs_keys = [k for k in self.in_keys if k != self.position_key]
        features = sum(self.input_spec[k].shape[-1] for k in self.obs_keys)
        self.net = MagicComm(features, self.output_leaf_spec.shape[-1], self.n_agents,
                             share_params=self.share_params, centralised=self.centralised,
                             candidate_graph=candidate_graph,
                             **{k: (tuple(v) if isinstance(v, list) else v)
                                for k, v in options.items()}).to(self.device)
        self.recurrent = self.net.recurrent
        suffix = f"_{self.model_index}" if self.model_index else ""
        # one config object passed as both model_config and critic_model_config is marked
        # is_critic for both: the actor is then still told apart by its "logits" output
        self.critic = critic = self.is_critic and _leaf(self.out_key) not in ("logits", "param")
        self.graph_key = (self.agent_group, ("critic_" if critic else "") + "comm_graph" + suffix)
        # the actor's Gumbel draws of a collection step, replayed in the loss (no leading "_":
        # TorchRL's collectors and buffers drop such keys)
        self.noise_key = None if critic else (self.agent_group, "magic_noise" + suffix)
        self.hidden_keys = ((self.agent_group, f"_magic_h_{self.model_index}"),
                            (self.agent_group, f"_magic_c_{self.model_index}"))
        if self.recurrent:
            self.rnn_keys = unravel_key_list(["is_init", *self.hidden_keys])
            self.in_keys = list(self.in_keys) + self.rnn_keys
        self.out_keys = [self.out_key, self.graph_key] + ([self.noise_key] if self.noise_key else [])

    @property
    def input_features(self) -> int:
        return sum(spec.shape[-1] for spec in self.input_spec.values(True, True))

    def _perform_checks(self):
        super()._perform_checks()
        if not self.input_has_agent_dim:
            raise ValueError(
                "MagicConfig needs per-agent inputs [n_agents, features] to communicate; this "
                "input has no agent dimension (a task's global state for a centralised critic): "
                "give the critic another model (critic_model_config=MlpConfig...)")
        for key, spec in self.input_spec.items(True, True):
            if len(spec.shape) != 2 or spec.shape[0] != self.n_agents:
                raise ValueError(
                    f"MagicConfig input {key!r} must have shape [n_agents={self.n_agents}, "
                    f"features], got {tuple(spec.shape)} (images need a CNN first in a "
                    f"SequenceModelConfig)")
        want = 2 if self.output_has_agent_dim else 1
        shape = tuple(self.output_leaf_spec.shape)
        if len(shape) != want or (want == 2 and shape[0] != self.n_agents):
            raise ValueError(f"MagicConfig output {self.out_key!r} must have shape "
                             f"{'[n_agents, features]' if want == 2 else '[features]'}, got {shape}")

    def _forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        xs = [tensordict.get(k) for k in self.obs_keys]
        obs = xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)
        if self.noise_key is None:
            return self._run(tensordict, obs)
        # PPO re-evaluates collected steps: with the collection's Gumbel noise the graphs, and so
        # the new policy before any update, are the collection's (ratio 1)
        stored = tensordict.get(self.noise_key, None)
        if stored is not None and torch.is_grad_enabled():
            flat = stored.reshape(-1, *stored.shape[-4:])  # [B', N, R, N, 2]
            with NoiseTape.playback(list(flat.unbind(2))):
                return self._run(tensordict, obs)
        with NoiseTape() as tape:
            tensordict = self._run(tensordict, obs)
        if tape.draws:  # none under a deterministic exploration type
            draws = torch.stack(tape.draws, dim=2)  # [B', N, R, N, 2]
            tensordict.set(self.noise_key, draws.reshape(*obs.shape[:-1], *draws.shape[2:]))
        return tensordict

    def _positions(self, tensordict: TensorDictBase, obs: Tensor) -> Optional[Tensor]:
        """The positions ``[*, N, D]`` the candidate graph is built from (``None``: none is)."""
        if self.net.candidates is None:
            return None
        if self.position_key is None:  # topology "empty": the candidates need no positions
            return obs.new_zeros(*obs.shape[:-1], 1)
        return tensordict.get(self.position_key).to(obs.dtype)

    def _run(self, tensordict: TensorDictBase, obs: Tensor) -> TensorDictBase:
        det = True if graphs_deterministic() else None
        pos = self._positions(tensordict, obs)
        h0 = tensordict.get(self.hidden_keys[0], None) if self.recurrent else None
        if self.recurrent and h0 is None:  # the loss / a critic: whole [B, T] sequences
            is_init = tensordict.get("is_init")
            if obs.dim() == 3:  # no time dimension (one step from a zero state)
                obs, is_init = obs.unsqueeze(1), is_init.unsqueeze(1)
                pos = None if pos is None else pos.unsqueeze(1)
                out, graphs, _ = self.net.forward_sequence(obs, is_init, deterministic=det,
                                                           positions=pos)
                out, graphs = out.squeeze(1), graphs.squeeze(1)
            else:
                lead = obs.shape[:-3]
                flat = obs.reshape(-1, *obs.shape[-3:])
                pos = None if pos is None else pos.reshape(*flat.shape[:3], pos.size(-1))
                out, graphs, _ = self.net.forward_sequence(
                    flat, is_init.reshape(*flat.shape[:2], 1), deterministic=det, positions=pos)
                out = out.reshape(*lead, *out.shape[1:])
                graphs = graphs.reshape(*lead, *graphs.shape[1:])
        elif self.recurrent:  # collection: one step, carry the state
            state = (h0, tensordict.get(self.hidden_keys[1]))
            out, graphs, (h, c) = self.net(obs, state, tensordict.get("is_init"), deterministic=det,
                                           positions=pos)
            tensordict.set(("next", *self.hidden_keys[0]), h)
            tensordict.set(("next", *self.hidden_keys[1]), c)
        else:
            out, graphs, _ = self.net(obs, deterministic=det, positions=pos)
        tensordict.set(self.out_key, out)
        tensordict.set(self.graph_key, graphs.detach().transpose(-3, -2))  # [*, N, L, N]
        return tensordict


def _leaf(key) -> str:
    return key if isinstance(key, str) else key[-1]


@dataclass
class MagicConfig(ModelConfig, MagicCommOptions):
    """BenchMARL ``ModelConfig`` of :class:`MagicModel`; the defaults are the paper's (and those of
    ``conf/model/layers/magic.yaml``, read by :meth:`get_from_yaml`).

    The fields of :class:`~magicgnn.nn.magic_options.MagicCommOptions` (the options of
    :class:`magicgnn.integrations.torchrl.MagicComm`: the stack's, ``recurrent`` and the
    communication budget, not in the paper; :mod:`magicgnn.nn.comm_budget`), then BenchMARL's
    topology fields. The budget's gradient is added to every backward pass through the model's
    output, so it works with any BenchMARL algorithm, and λ is a buffer of the model (in
    BenchMARL's checkpoints). :class:`MagicGraphLogger` logs λ and the mean edge probability.

    Who may talk to whom, with the meaning of BenchMARL's ``GnnConfig``: ``topology``
    (``"full"``: every pair, the paper's; ``"empty"``: no pair of distinct agents;
    ``"from_pos"``: the agents within ``edge_radius`` of each other, rebuilt at every step from
    the input key whose last element is ``position_key``), ``exclude_pos_from_node_features``
    (that key is not part of the agents' features). The schedulers then choose among those
    pairs, and every round, their encoder included, sees only them
    (:class:`~magicgnn.nn.CandidateGraph`, the dense form's ``candidates``).
    """

    topology: str = "full"
    edge_radius: Optional[float] = None
    position_key: Optional[str] = None
    exclude_pos_from_node_features: bool = False

    @staticmethod
    def associated_class():
        return MagicModel

    @property
    def is_rnn(self) -> bool:
        return bool(self.recurrent)

    def get_model_state_spec(self, model_index: int = 0) -> Composite:
        if not self.recurrent:
            return Composite()
        return Composite({f"_magic_{x}_{model_index}": Unbounded(shape=(self.hidden_size,))
                          for x in ("h", "c")})

    @classmethod
    def get_from_yaml(cls, path: Optional[str] = None) -> "MagicConfig":
        """The config of ``path``, or of the yaml shipped with magicgnn (the paper's defaults)."""
        config = parse_model_config(_read_yaml_config(path or YAML_PATH))
        return cls(**config)


class MagicGraphLogger(Callback):
    """Logs the density of each round's communication graph of every collected batch:
    ``collection/<group>/comm_graph_density_round<l>`` (mean of ``G[i, j]`` over steps,
    receivers and senders) with the experiment's loggers; the last values are kept in
    ``self.last`` (``{name: float}``). With a communication budget, after each training phase
    also ``train/<group>/comm_lambda`` and ``train/<group>/comm_edge_prob`` (the mean edge
    probability of the last loss pass; ``critic_`` before the names for a critic's), kept in
    ``self.last_train``."""

    def __init__(self):
        super().__init__()
        self.last = {}
        self.last_train = {}

    def on_train_end(self, training_td: TensorDictBase, group: str):
        logged = {}
        # the actor is found in the group's policy, a critic in the loss
        found = {id(m): m for where in (self.experiment.group_policies[group],
                                        self.experiment.losses[group])
                 for m in where.modules() if isinstance(m, MagicModel)}
        for m in found.values():
            if m.net.budget.active:
                who = f"train/{group}/" + ("critic_" if m.critic else "")
                logged[who + "comm_lambda"] = float(m.net.comm_lambda)
                logged[who + "comm_edge_prob"] = m.net.last_edge_prob
        if logged:
            self.last_train = logged
            self.experiment.logger.log(logged, step=self.experiment.n_iters_performed)

    def on_batch_collected(self, batch: TensorDictBase):
        logged = {}
        for group in self.experiment.group_map:
            graphs = batch.get((group, "comm_graph"), None)
            if graphs is None:
                continue
            density = graphs.float().transpose(-3, -2).flatten(-2).flatten(0, -3).mean(0).mean(-1)
            for l, d in enumerate(density.tolist()):
                logged[f"collection/{group}/comm_graph_density_round{l}"] = d
        if logged:
            self.last = logged
            self.experiment.logger.log(logged, step=self.experiment.n_iters_performed)


def register() -> None:
    """Adds ``magic`` to BenchMARL's model registry (what its hydra loader looks names up in)."""
    model_config_registry.setdefault("magic", MagicConfig)


register()


def main(argv: Optional[Sequence[str]] = None) -> None:
    """BenchMARL's hydra command line with ``model=layers/magic`` available."""
    from benchmarl.run import hydra_experiment

    args = list(sys.argv[1:] if argv is None else argv)
    sys.argv = [sys.argv[0]] + hydra_argv(args, f"hydra.searchpath=[file://{CONF_DIR}]")
    hydra_experiment()


def hydra_argv(args: Sequence[str], override: str) -> list:
    """``args`` with ``override`` added so that hydra's parser accepts them: its overrides are
    one positional list, so all of them (the user's and ours) go first, and hydra's own flags
    (``--cfg job``, ``-m``, ...) with their values after, wherever the user wrote them."""
    from hydra._internal.utils import get_args_parser

    actions = {o: a for a in get_args_parser()._actions for o in a.option_strings}
    overrides, flags, i = [], [], 0
    while i < len(args):
        token = args[i]
        i += 1
        action = actions.get(token.split("=", 1)[0]) if token.startswith("-") else None
        if action is None:
            overrides.append(token)
            continue
        flags.append(token)
        if "=" in token or action.nargs == 0 or i >= len(args):
            continue
        if action.nargs is None or (action.nargs == "?" and args[i] in (action.choices or ())):
            flags.append(args[i])  # the flag's value
            i += 1
    return overrides + [override] + flags


def __getattr__(name: str):
    if name == "Magic":  # deprecated alias, for one release
        warnings.warn("magicgnn.integrations.benchmarl.Magic is deprecated and goes in the next "
                      "release; use MagicModel (the policy is MAGIC)", DeprecationWarning, stacklevel=2)
        return MagicModel
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MagicConfig", "MagicModel", "MagicGraphLogger", "register", "hydra_argv", "CONF_DIR",
           "YAML_PATH"]

if __name__ == "__main__":
    # run with python -m: register the importable module's class (what pickles and checkpoints
    # name), not this __main__ copy
    from magicgnn.integrations import benchmarl as _module

    model_config_registry["magic"] = _module.MagicConfig
    _module.main()
