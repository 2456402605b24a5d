import pytest
import torch

OBS, ACT, HID = 6, 4, 8

# Small versions of every registered policy (and the published MAGIC variants).
SMALL = {
    "magic": dict(hidden_size=HID, gat_hidden_size=4, scheduler_encoder_channels=8,
                  scheduler_encoder_heads=2),
    "commnet": dict(hidden_size=HID),
    "ic3net": dict(hidden_size=HID),
    "tarmac_ic3net": dict(hidden_size=HID, key_channels=4),
    "gacomm": dict(hidden_size=HID, key_channels=4, hard_hidden_size=6),
    "no_comm": dict(hidden_size=HID),
}
# Number of graphs each policy reports per step.
ROUNDS = {"magic": 2, "commnet": 1, "ic3net": 1, "tarmac_ic3net": 1, "gacomm": 1, "no_comm": 0}


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
    torch.manual_seed(0)


def build(name, **extra):
    from magicgnn import policies

    return policies.make(name, OBS, ACT, **{**SMALL[name], **extra})


def random_state(policy, B, N, gen=None):
    """A non-trivial state (random h, c; gates open at random) of the policy's own shapes."""
    state = policy.initial_state(B, N)
    out = []
    for s in state:
        if s.dim() == 2:  # a gate
            out.append((torch.rand(B, N, generator=gen) > 0.3).float())
        else:
            out.append(torch.randn(*s.shape, generator=gen))
    return tuple(out)
