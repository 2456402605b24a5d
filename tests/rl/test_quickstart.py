import copy
import json
import os

import pytest
import torch

from magicgnn.rl import TrainConfig
from magicgnn.runs import Comparison, from_preset, train_and_compare
from magicgnn.rl.evaluate import evaluate
from magicgnn.rl.trainer import Trainer

from .fakes import FakeEnv, TinyPolicy

torch.set_num_threads(1)


def config():
    return TrainConfig.for_algo("paper", num_envs=4, rollout_steps=6, tbptt=3, total_steps=4 * 6 * 3,
                                progress=False, tensorboard=False, checkpoint_every=0, lr=1e-2)


def params(policy):
    return torch.cat([p.detach().reshape(-1) for p in policy.parameters()])


def test_train_and_compare_is_evaluate_train_evaluate(tmp_path):
    cfg = config()
    torch.manual_seed(0)
    policy = TinyPolicy(4, 2)
    untrained = copy.deepcopy(policy)
    seen = []

    def on_before(result):  # called before training: the parameters are still the initial ones
        seen.append((result, torch.equal(params(policy), params(untrained))))

    spec = {"env": "fake", "policy": "tiny"}
    out = train_and_compare(FakeEnv(4, seed=0), policy, cfg, FakeEnv(4, seed=9), episodes=8, seed=5,
                            run_dir=str(tmp_path), run_spec=spec, on_before=on_before)
    assert isinstance(out, Comparison)
    before, after, trainer = out
    assert seen == [(before, True)]
    assert trainer.global_step == cfg.total_steps and trainer.policy is policy
    assert not torch.equal(params(policy), params(untrained))  # trained in place
    # both results are plain evaluations on the same seeded episodes
    assert before == evaluate(untrained, FakeEnv(4, seed=9), episodes=8, seed=5)
    assert after == evaluate(policy, FakeEnv(4, seed=9), episodes=8, seed=5)
    with open(os.path.join(tmp_path, "run.json")) as f:
        stored = json.load(f)
    assert stored["env"] == "fake" and stored["train"]["total_steps"] == cfg.total_steps

    # the same steps written out give the same trained policy
    torch.manual_seed(0)
    by_hand = TinyPolicy(4, 2)
    evaluate(by_hand, FakeEnv(4, seed=9), episodes=8, seed=5)
    Trainer(FakeEnv(4, seed=0), by_hand, cfg).train()
    assert torch.equal(params(by_hand), params(policy))


def test_from_preset_builds_a_seeded_run():
    run = from_preset("tj_easy", num_envs=3, seed=2, eval_envs=2, eval_seed=7, total_steps=60,
                      rollout_steps=20)
    assert run.config.num_envs == 3 and run.config.seed == 2 and run.config.total_steps == 60
    assert run.config.rollout_steps == 20 and run.config.lr == run.preset.config().lr  # the rest: the preset's
    assert run.env.num_envs == 3 and run.test_env.num_envs == 2
    assert run.run_spec == {"env": "traffic_junction_easy", "env_options": {}, "policy": "magic",
                            "policy_options": run.preset.policy_options}
    again = from_preset("tj_easy", num_envs=3, seed=2, eval_envs=2, eval_seed=7)
    other = from_preset("tj_easy", num_envs=3, seed=3, eval_envs=2, eval_seed=7)
    assert torch.equal(params(run.policy), params(again.policy))
    assert not torch.equal(params(run.policy), params(other.policy))


def test_from_preset_policy_options_go_on_top_of_the_preset():
    run = from_preset("tj_easy", num_envs=2, eval_envs=2, policy_options={"head_hidden": 8})
    assert run.policy.head_trunk[0].out_features == 8
    assert run.policy.comm.graph_kinds == ["complete", "complete"]  # the preset's options stay
    assert run.run_spec["policy_options"] == {**run.preset.policy_options, "head_hidden": 8}


def test_from_preset_rejects_an_unknown_name():
    with pytest.raises(ValueError, match="unknown preset"):
        from_preset("no_such_preset", num_envs=2)
