"""The GPU path (``--set device=cuda``): skipped where no CUDA device is present."""
import pytest
import torch

from magicgnn import envs, policies
from magicgnn.rl.config import TrainConfig
from magicgnn.rl.evaluate import evaluate
from magicgnn.rl.rollout import Collector, replay
from magicgnn.rl.trainer import Trainer

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")

LEARNED = dict(hidden_size=16, graphs=["learned", "learned"], heads=[2, 1], gat_hidden_size=8)


def _policy_env(B=4):
    env = envs.make("predator_prey", num_envs=B, seed=0, dim=5, n_predators=3, vision=1, max_steps=8)
    torch.manual_seed(0)
    return policies.make("magic", env.obs_dim, env.num_actions, **LEARNED).cuda(), env


@pytest.mark.parametrize("record_noise", [False, True])
def test_replay_on_the_gpu_redraws_the_collection_noise(record_noise):
    pol, env = _policy_env()
    col = Collector(env, pol, action_seed=0, device="cuda")
    col.reset(seed=0)
    batch = col.collect(6, tbptt=3, grad=False, record_noise=record_noise)
    assert batch.obs.is_cuda and batch.cuda_rng_state is not None
    rows = torch.arange(4, device="cuda") if record_noise else None
    lp, _, val, _ = replay(pol, batch, tbptt=3, envs=rows)
    torch.testing.assert_close(lp.detach(), batch.log_prob, rtol=0, atol=1e-5)


@pytest.mark.parametrize("algo", ["paper", "ppo", "mappo"])
def test_training_on_the_gpu_runs_and_matches_its_own_seed(algo):
    outs = []
    for _ in range(2):
        pol, env = _policy_env()
        cfg = TrainConfig.for_algo(algo, num_envs=4, rollout_steps=6, tbptt=3, total_steps=48,
                                   device="cuda", progress=False, tensorboard=False)
        t = Trainer(env, pol, cfg)
        t.train()
        outs.append(torch.cat([p.detach().reshape(-1).cpu() for p in pol.parameters()]))
    assert torch.allclose(outs[0], outs[1])


def test_evaluate_on_the_gpu_is_reproducible_and_leaves_the_caller_rng():
    pol, env = _policy_env()
    before = torch.cuda.get_rng_state()
    a = evaluate(pol, env, episodes=8, seed=3)
    b = evaluate(pol, env, episodes=8, seed=3)
    assert a.to_dict() == b.to_dict()
    assert torch.equal(torch.cuda.get_rng_state(), before)
