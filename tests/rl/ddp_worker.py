"""Run by tests/rl/test_distributed.py under torchrun: a tiny data-parallel training."""
import os
import sys

import torch

from magicgnn.rl import distributed
from magicgnn.rl.config import TrainConfig
from magicgnn.runs import train_run

torch.set_num_threads(1)
out = sys.argv[1]
ctx = distributed.init()
torch.manual_seed(0)
algo = sys.argv[2] if len(sys.argv) > 2 else "paper"  # mappo: minibatches, value normalisation
cfg = TrainConfig.for_algo(algo, num_envs=8, rollout_steps=5, total_steps=8 * 5 * 3, progress=False,
                           tensorboard=False, checkpoint_every=0)
init = {}


def factory(name, obs_dim, num_actions, **options):
    from magicgnn import policies

    p = policies.make(name, obs_dim, num_actions, **options)
    init.update({k: v.detach().clone() for k, v in p.state_dict().items()})
    init["_policy"] = p
    return p


captured = {}
orig = distributed.DistContext.all_reduce_grads


def spy(self, params):  # record the summed gradients of the last update
    params = list(params)
    orig(self, params)
    captured["grad"] = torch.cat([p.grad.reshape(-1) for p in params])


distributed.DistContext.all_reduce_grads = spy
for run in ("run_again", "run"):  # twice with one seed: the same result (determinism)
    m = train_run("predator_prey", "magic", env_options=dict(dim=5, n_predators=2, vision=1, max_steps=10),
                  policy_options=dict(hidden_size=16), config=cfg, run_dir=os.path.join(out, run),
                  dist_ctx=ctx, policy_factory=factory)
from magicgnn.rl.checkpoint import load_checkpoint

ck = load_checkpoint(os.path.join(out, "run", "checkpoint.pt"))
policy = init.pop("_policy")
assert all(torch.equal(ck["model"][k], v) for k, v in policy.state_dict().items()) or ctx.rank != 0
torch.save({"init": init, "final": {k: v.detach().clone() for k, v in policy.state_dict().items()}, "grad": captured["grad"], "metrics": m,
            "world": ctx.world_size, "rank": ctx.rank}, os.path.join(out, f"rank{ctx.rank}.pt"))
ctx.close()
