import numpy as np
import pytest
import torch

from magicgnn.envs import make
from magicgnn.envs.array_pool import ArrayPool


def test_pool_reuses_only_dropped_arrays():
    pool = ArrayPool((4, 3), max_arrays=3)
    a = pool.empty()
    b = pool.empty()
    assert not np.shares_memory(a, b)
    a_id = id(a)
    del a
    assert id(pool.empty()) == a_id  # dropped -> handed out again
    view = b[1:]
    tensor = torch.from_numpy(pool.empty())
    c = pool.empty()
    assert not np.shares_memory(c, view) and not np.shares_memory(c, tensor.numpy())


@pytest.mark.parametrize("name", ["traffic_junction_hard", "predator_prey_5"])
def test_returned_arrays_are_never_overwritten_while_held(name):
    """The envs recycle their observation arrays (``envs/array_pool.py``) only once callers drop
    them: arrays (and views, and torch tensors made from them) kept by a caller stay intact."""
    env = make(name, num_envs=8, seed=0, max_steps=6)
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    kept, copies = [], []
    for step in range(20):
        obs, _, _, _, info = env.step(rng.integers(0, env.num_actions, (8, env.num_agents)))
        if step % 3 == 0:
            kept.append(obs[2:])  # a view keeps the whole array alive
            kept.append(info["final_obs"])
            copies += [obs[2:].copy(), info["final_obs"].copy()]
        else:
            del obs, info  # dropped: may be recycled
    for held, copy in zip(kept, copies):
        np.testing.assert_array_equal(held, copy)
