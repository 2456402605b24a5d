"""magicgnn: learned communication for multi-agent reinforcement learning.

Graph-attention layers with differentiable adjacency (``DiffGATConv``, ``DenseDiffGATConv``), the
learned ``Scheduler`` and multi-round communication stacks from MAGIC (Niu, Paleja and Gombolay,
AAMAS 2021). Policies live in ``magicgnn.policies``, training in ``magicgnn.rl``, and the
simulators in ``magicgnn.envs``.

Everything here is loaded on first use (PEP 562 module ``__getattr__``): ``import magicgnn``
imports neither torch nor the simulators, so the command line (``magicgnn --help``) starts in a
fraction of a second, while ``magicgnn.policies.make(...)`` and ``from magicgnn import
DiffGATConv`` work without importing the subpackage first.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> the submodule that defines it
_LAYERS = ("DiffGATConv", "DenseDiffGATConv", "Scheduler", "SparseScheduler", "CompleteScheduler",
           "FixedScheduler", "CommStack")
_SUBPACKAGES = ("nn", "policies", "rl", "envs")

__all__ = [*_LAYERS, "__version__"]


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        module = importlib.import_module(f"{__name__}.{name}")
    elif name in _LAYERS:
        module = getattr(importlib.import_module(f"{__name__}.nn"), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = module  # later look-ups skip this function
    return module


def __dir__():
    return sorted(set(globals()) | set(_LAYERS) | set(_SUBPACKAGES))
