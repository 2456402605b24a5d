"""MAGIC's options, written once: name, type, default and a one-line description per field.

* :class:`CommOptions`: the communication stack's options (:class:`~magicgnn.nn.CommStack`),
  common to every form of MAGIC;
* :class:`MagicOptions`: the policy's (:class:`magicgnn.policies.magic.MAGIC`), the stack's
  plus its encoders, heads, send gate, candidate graph and attention pruning;
* :class:`MagicCommOptions`: the TorchRL module's (``magicgnn.integrations.torchrl.MagicComm``)
  and so BenchMARL's ``MagicConfig`` and ``conf/model/layers/magic.yaml``, the stack's plus the
  recurrent core and the communication budget.

The consumers take their keyword arguments from these classes and validate them themselves (each
with its own messages). This module imports neither TorchRL nor BenchMARL, so the fields can be
read (and the yaml checked against them) without either installed.
"""
from __future__ import annotations

import inspect
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Callable, Dict, Optional, Sequence, Union


def option(default: Any, doc: str):
    """A dataclass field with ``default`` and its one-line ``doc`` (in ``metadata["doc"]``)."""
    return field(default=default, metadata={"doc": doc})


@dataclass
class CommOptions:
    """The communication stack's options (paper §4.1-4.3; defaults are the paper's)."""

    hidden_size: int = option(128, "encoder / LSTM / message size H")
    rounds: int = option(2, "communication rounds L")
    gat_hidden_size: int = option(32, "per-head output size of the intermediate GAT rounds")
    heads: Union[int, Sequence[int], None] = option(
        None, "GAT heads per round; None: 4 per intermediate round and 1 in the last")
    graphs: Optional[Sequence] = option(
        None, "per round 'learned', 'shared', 'complete' or a fixed [N, N] graph; None: all learned")
    scheduler_encoder: bool = option(True, "a GAT encoder in the scheduler, shared by the learned heads")
    scheduler_encoder_channels: int = option(32, "the scheduler encoder's output size")
    scheduler_encoder_heads: int = option(8, "the scheduler encoder's heads, averaged")
    directed: bool = option(True, "directed learned graphs (False: exactly symmetric ones)")
    self_loops: str = option("keep", "'keep' the scheduler's choice, 'add' or 'remove' them")
    tau: float = option(1.0, "Gumbel-softmax temperature")
    attention: str = option("gat", "the processors' score: 'gat' (the paper's) or 'gatv2'")
    adjacency_grad: str = option(
        "eq8", "'eq8' (the exact gradient) or 'reference' (the original code's gradient)")


@dataclass
class MagicOptions(CommOptions):
    """The MAGIC policy's options: the stack's and the policy's own (not in the paper unless
    said)."""

    message_encoder: bool = option(False, "a Linear(H, H) message encoder e_m (GRF)")
    message_decoder: bool = option(False, "a Linear(H, H) message decoder e'_m (TJ, GRF)")
    scheduler_input: str = option("message", "what the scheduler reads: 'message' or 'hidden'")
    head_hidden: Optional[int] = option(None, "a shared tanh layer of this size before the heads")
    value_input: str = option("agent", "the value head's input: 'agent' or 'mean' (centralised)")
    value_hidden: int = option(128, "the centralised critic's hidden size")
    edge_gradient: str = option(
        "straight_through", "how the learned graphs are trained: 'straight_through' or 'reinforce'")
    send_gate: bool = option(False, "a per-agent send gate before the schedulers (IC3Net's)")
    gate_credit: str = option("sender", "whose advantage trains the send gate: 'sender' or 'team'")
    candidate_graph: Optional[str] = option(
        None, "who may talk to whom from positions: 'radius:R', 'knn:K', 'complete' or None")
    attention_prune: float = option(0.0, "drop edges whose attention is below this in every head")
    attention_topk: int = option(0, "each receiver keeps its k most attended senders (0: off)")


@dataclass
class MagicCommOptions(CommOptions):
    """The TorchRL module's options (and BenchMARL's ``MagicConfig``'s): the stack's, the
    recurrent core and a communication budget (:mod:`magicgnn.nn.comm_budget`)."""

    recurrent: bool = option(False, "an LSTM core (else tanh(Linear))")
    comm_cost: float = option(0.0, "lambda of the communication budget on the mean edge probability")
    target_density: Optional[float] = option(
        None, "adapt lambda by dual ascent to this mean edge probability (None: fixed lambda)")
    comm_cost_lr: float = option(0.05, "the density controller's step")
    density_control: str = option(
        "lambda", "'lambda' (dual ascent on lambda) or 'offset' (the schedulers' edge offset)")


def defaults(cls) -> Dict[str, Any]:
    """``{name: default}`` of the option dataclass ``cls``, in field order."""
    return {f.name: f.default for f in fields(cls) if f.default is not MISSING}


def build(cls, owner: str, *args, **kwargs):
    """``cls(*args, **kwargs)``; an unknown or repeated option names ``owner`` in its
    ``TypeError`` (the constructor the user called), not the dataclass."""
    try:
        return cls(*args, **kwargs)
    except TypeError as err:
        raise TypeError(str(err).replace(f"{cls.__name__}.__init__()", f"{owner}()")) from None


def takes(cls, keyword_only: bool = False) -> Callable:
    """Decorator of an ``__init__(self, ..., *args, **kwargs)`` that passes ``args`` / ``kwargs``
    to :func:`build` ``(cls, ...)``: its ``inspect.signature`` (and ``help``) then lists
    ``cls``'s fields with their defaults in place of ``*args, **kwargs``."""
    kind = inspect.Parameter.KEYWORD_ONLY if keyword_only else inspect.Parameter.POSITIONAL_OR_KEYWORD
    variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)

    def deco(func):
        sig = inspect.signature(func)
        own = [p for p in sig.parameters.values() if p.kind not in variadic]
        names = {p.name for p in own}
        added = [inspect.Parameter(f.name, kind, default=f.default, annotation=f.type)
                 for f in fields(cls) if f.name not in names]
        ordered = sorted(own + added, key=lambda p: p.kind)  # stable: keeps each kind's order
        func.__signature__ = sig.replace(parameters=ordered)
        return func

    return deco


__all__ = ["CommOptions", "MagicOptions", "MagicCommOptions", "option", "defaults", "build", "takes"]
