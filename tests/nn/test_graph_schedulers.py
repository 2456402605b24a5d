import pytest
import torch

from magicgnn.nn import CompleteScheduler, FixedScheduler

x = torch.randn(2, 4, 3)
mask = torch.tensor([[True, False, True, True], [True, True, True, True]])


def test_complete():
    adj = CompleteScheduler()(x, mask)
    assert adj.shape == (2, 4, 4)
    expected = (mask[:, :, None] & mask[:, None, :]).float()
    assert torch.equal(adj, expected)
    no_loops = CompleteScheduler(self_loops="remove")(x, mask)
    assert torch.equal(no_loops, expected * (1 - torch.eye(4)))
    assert torch.equal(CompleteScheduler(self_loops="add")(x), torch.ones(2, 4, 4))
    assert repr(CompleteScheduler()) == "CompleteScheduler(self_loops='keep')"


def test_fixed_2d_and_3d():
    ring = torch.roll(torch.eye(4), 1, dims=1)
    adj = FixedScheduler(ring)(x, mask)
    assert torch.equal(adj[1], ring)
    assert torch.all(adj[0, 1] == 0) and torch.all(adj[0, :, 1] == 0)
    per_env = torch.rand(2, 4, 4)
    assert torch.equal(FixedScheduler(per_env)(x), per_env)
    assert FixedScheduler(ring).state_dict()["adj"].shape == (4, 4)
    assert repr(FixedScheduler(ring)) == "FixedScheduler(N=4)"


def test_fixed_bad_input():
    with pytest.raises(ValueError, match=r"adj must have shape \[N, N\]"):
        FixedScheduler(torch.ones(3, 4))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        FixedScheduler(2 * torch.ones(3, 3))
    with pytest.raises(ValueError, match="N = 3"):
        FixedScheduler(torch.ones(3, 3))(x)
    with pytest.raises(ValueError, match="batch size B = 2"):
        FixedScheduler(torch.ones(3, 4, 4))(x)
