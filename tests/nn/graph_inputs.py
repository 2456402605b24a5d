"""Random agent states and alive masks shared by the graph-layer tests."""
import torch


def inputs(b=3, n=5, c=16, seed=0):
    """``x`` [b, n, c] standard normal and an alive mask [b, n] (about 3 in 4 alive, agent 0
    always), from a generator seeded with ``seed``."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, n, c, generator=g)
    mask = torch.rand(b, n, generator=g) < 0.75
    mask[:, 0] = True
    return x, mask
