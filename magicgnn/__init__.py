"""magicgnn: learned communication for multi-agent reinforcement learning.

Graph-attention layers with differentiable adjacency (``DiffGATConv``, ``DenseDiffGATConv``), the
learned ``Scheduler`` and multi-round communication stacks from MAGIC (Niu, Paleja and Gombolay,
AAMAS 2021). Policies live in ``magicgnn.policies``, training in ``magicgnn.rl``, and the
simulators in ``magicgnn.envs`` (not imported here).
"""
from .nn import (
    DiffGATConv,
    DenseDiffGATConv,
    Scheduler,
    CompleteScheduler,
    FixedScheduler,
    CommStack,
)

__version__ = "0.1.0"

__all__ = [
    "DiffGATConv",
    "DenseDiffGATConv",
    "Scheduler",
    "CompleteScheduler",
    "FixedScheduler",
    "CommStack",
    "__version__",
]
