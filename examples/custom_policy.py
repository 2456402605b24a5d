"""Build your own communication policy from magicgnn's layers, register it, train it.

The policy below, ``knn_gated_gat``, decides who talks to whom in two stages:

1. a *distance* graph: each agent may hear its ``k`` nearest neighbours, nearest in the space of
   the agents' hidden states (a fixed rule, no parameters, no gradient);
2. a learned :class:`~magicgnn.nn.Scheduler` gates those candidate edges (hard Gumbel samples
   with straight-through gradients),

and the product graph weights a :class:`~magicgnn.nn.DenseDiffGATConv`, whose attention is
multiplied by the graph (MAGIC eq. 8), so the policy-gradient loss trains the gate end to end.

Run this file to train it on a small Predator-Prey through the command line's own entry point::

    python examples/custom_policy.py [--total-steps 100000]

or train it from a shell, the module imported by ``--import`` (stored in the run folder, so that
``magicgnn eval RUN_DIR`` and ``--resume`` import it again)::

    magicgnn train predator_prey --policy knn_gated_gat --import examples/custom_policy.py \\
        --env-opt dim=5 n_predators=3 max_steps=20 --policy-opt k=2 --total-steps 1e5

See docs/extending.md.
"""
from __future__ import annotations

import argparse
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from magicgnn.nn import DenseDiffGATConv, Scheduler
from magicgnn.policies import CommPolicy, PolicyOutput, available, register


def knn_graph(x: Tensor, k: int, mask: Tensor) -> Tensor:
    """``[B, N, N]`` 0/1: row i marks the ``k`` alive agents nearest to i (itself excluded)."""
    B, N, _ = x.shape
    dist = torch.cdist(x, x)  # [B, N, N]
    invalid = ~(mask.unsqueeze(1) & mask.unsqueeze(2)) | torch.eye(N, dtype=torch.bool, device=x.device)
    dist = dist.masked_fill(invalid, float("inf"))
    k = min(k, N - 1)
    idx = dist.topk(k, dim=-1, largest=False).indices  # [B, N, k]
    adj = torch.zeros(B, N, N, device=x.device).scatter_(-1, idx, 1.0)
    return adj * (~invalid).float()  # drop "neighbours" that were only padding


if "knn_gated_gat" not in available():

    @register("knn_gated_gat")
    class KNNGatedGAT(CommPolicy):
        """LSTM agents, a k-nearest-neighbour candidate graph gated by a learned Scheduler, one
        round of differentiable graph attention; heads read ``[h || message]``.

        Args:
            obs_dim (int): observation size. num_actions (int): discrete actions.
            hidden_size (int, optional): LSTM and message size. (default: :obj:`64`)
            k (int, optional): candidate neighbours per agent. (default: :obj:`2`)
            heads (int, optional): attention heads (averaged). (default: :obj:`4`)
        """

        def __init__(self, obs_dim: int, num_actions: int, hidden_size: int = 64, k: int = 2,
                     heads: int = 4):
            super().__init__(obs_dim, num_actions)
            self.hidden_size, self.k = hidden_size, k
            self.obs_encoder = nn.Linear(obs_dim, hidden_size)
            self.lstm = nn.LSTMCell(hidden_size, hidden_size)
            self.gate = Scheduler(hidden_size, use_encoder=False, self_loops="add")
            self.gat = DenseDiffGATConv(hidden_size, hidden_size, heads=heads, concat=False)
            self.policy_head = nn.Linear(2 * hidden_size, num_actions)
            self.value_head = nn.Linear(2 * hidden_size, 1)

        def initial_state(self, batch_size: int, num_agents: int):
            z = torch.zeros(batch_size, num_agents, self.hidden_size)
            return (z, z.clone())

        def forward(self, obs: Tensor, state, alive: Optional[Tensor] = None,
                    aux_actions: Optional[Tensor] = None) -> PolicyOutput:
            alive = self.check_inputs(obs, alive)
            B, N, _ = obs.shape
            H = self.hidden_size
            h, c = self.lstm(self.obs_encoder(obs).reshape(B * N, H),
                             (state[0].reshape(B * N, H), state[1].reshape(B * N, H)))
            h, c = h.view(B, N, H), c.view(B, N, H)
            if self.comm_blocked:
                graph = h.new_zeros(B, N, N)
            else:
                candidates = knn_graph(h.detach(), self.k, alive)  # who may talk
                eye = torch.eye(N, device=h.device) * alive.unsqueeze(-1)  # and oneself
                graph = self.gate(h, mask=alive) * (candidates + eye).clamp(max=1.0)  # learned gate
            m = F.elu(self.gat(h, graph, mask=alive))  # [B, N, H]
            z = torch.cat([h, m], dim=-1)
            return PolicyOutput(logits=self.policy_head(z), value=self.value_head(z).squeeze(-1),
                                state=(h, c), graphs=graph.unsqueeze(0))


def main(argv=None):
    import subprocess
    import sys

    ap = argparse.ArgumentParser()
    ap.add_argument("--total-steps", default="1e5")
    ap.add_argument("--run-dir", default="runs/example_custom_policy")
    ap.add_argument("--num-envs", default="64")
    args = ap.parse_args(argv)
    # the command line itself; --import makes it (and eval / resume later) find the policy
    return subprocess.call([sys.executable, "-m", "magicgnn", "train", "predator_prey",
                            "--policy", "knn_gated_gat", "--import", __file__,
                            "--env-opt", "dim=5", "n_predators=3", "vision=1", "max_steps=20",
                            "--policy-opt", "hidden_size=32", "k=2",
                            "--rollout-steps", "20", "--lr", "5e-3", "--total-steps", args.total_steps,
                            "--num-envs", args.num_envs,
                            "--run-dir", args.run_dir, "--force"])  # an example starts over in its folder


if __name__ == "__main__":
    main()
