"""Layers: graph attention with a differentiable adjacency, schedulers, communication stacks."""
from .diff_gat_conv import DiffGATConv
from .dense_diff_gat_conv import DenseDiffGATConv
from .scheduler import Scheduler
from .sparse_scheduler import SparseScheduler
from .candidate_graphs import CandidateGraph, complete_graph, knn_graph, radius_graph
from .graph_schedulers import CompleteScheduler, FixedScheduler
from .comm_stack import CommStack
from .gumbel import gumbel_edge, sample_gumbel
from .masks import pair_mask

__all__ = [
    "DiffGATConv",
    "DenseDiffGATConv",
    "Scheduler",
    "SparseScheduler",
    "radius_graph",
    "knn_graph",
    "complete_graph",
    "CandidateGraph",
    "CompleteScheduler",
    "FixedScheduler",
    "CommStack",
    "gumbel_edge",
    "sample_gumbel",
    "pair_mask",
]
