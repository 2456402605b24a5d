"""RunSpec: a preset plus overrides, run.json, and the rules of a resumed run, in one place."""
import json

import pytest
import torch

from magicgnn.rl.checkpoint import load_checkpoint
from magicgnn.rl.config import TrainConfig
from magicgnn.runs.run_spec import RunSpec
from magicgnn.runs import train, train_run

torch.set_num_threads(1)


def test_a_presets_options_go_with_its_own_env_and_policy():
    magic = RunSpec.build(preset="pp5", train={"total_steps": 100})
    assert magic.env == "predator_prey_5" and magic.policy_options["scheduler_encoder_heads"] == 8
    assert magic.train.value_coef == 0.015 and magic.train.total_steps == 100
    commnet = RunSpec.build(preset="pp5", policy="commnet")
    assert commnet.policy_options == {} and commnet.train.value_coef == 0.015
    small = RunSpec.build(preset="table4", env="predator_prey_10")  # another env: no env options
    assert small.env_options == {} and small.policy_options["rounds"] == 1


def test_overrides_win_and_another_algorithm_takes_its_own_hyperparameters():
    s = RunSpec.build(preset="tj_easy", policy_options={"head_hidden": 8},
                      env_options={"max_steps": 30}, train={"algo": "mappo", "seed": 3})
    assert s.policy_options["head_hidden"] == 8 and s.policy_options["graphs"] == ["complete"] * 2
    assert s.env_options == {"max_steps": 30}
    assert s.train.algo == "mappo" and s.train.lr == 7e-4 and s.train.seed == 3
    assert s.train.total_steps == 120_000_000  # the preset's budget stays
    bare = RunSpec.build(env="predator_prey", train={"algo": "ppo"})
    assert bare.train == TrainConfig.for_algo("ppo") and bare.policy == "magic"
    with pytest.raises(ValueError, match="env"):
        RunSpec.build()
    with pytest.raises(ValueError, match="unknown preset"):
        RunSpec.build(preset="pp7")
    with pytest.raises(ValueError, match="policy_options"):
        RunSpec("predator_prey", policy_options=[1])


def test_run_json_round_trip(tmp_path):
    s = RunSpec.build(preset="pp5", train={"seed": 4}, imports=["mymod"])
    s.save(str(tmp_path))
    assert RunSpec.load(str(tmp_path)) == s
    assert json.load(open(tmp_path / "run.json"))["train"]["seed"] == 4
    bad = s.to_dict()
    bad["train"]["learning_rate"] = 1
    (tmp_path / "run.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="run.json: field 'train'.*learning_rate"):
        RunSpec.load(str(tmp_path))
    # init_from travels through run.json; a run without it writes no such key
    assert "init_from" not in s.to_dict()
    warm = RunSpec.build(preset="pp5", init_from="models/pp5_magic")
    warm.save(str(tmp_path))
    assert RunSpec.load(str(tmp_path)) == warm and warm.to_dict()["init_from"] == "models/pp5_magic"
    with pytest.raises(ValueError, match="init_from: expected a run or model folder"):
        RunSpec.build(preset="pp5", init_from="")


def test_a_resumed_run_may_change_its_budget_only():
    s = RunSpec.build(preset="pp5")
    r = s.resumed({"total_steps": 10, "time_limit_s": 60.0, "lr": s.train.lr})
    assert r.train.total_steps == 10 and r.train.time_limit_s == 60.0 and r.env == s.env
    with pytest.raises(ValueError, match="lr=0.5 differs.*seed=9 differs"):
        s.resumed({"lr": 0.5, "seed": 9})
    with pytest.raises(ValueError, match="unknown"):
        s.resumed({"learning_rate": 1})
    s.check_same_run(RunSpec(s.env, s.policy))  # empty options: the run's
    with pytest.raises(ValueError, match="policy 'commnet' differs"):
        s.check_same_run(RunSpec(s.env, "commnet"))


def test_resume_conflicts_names_what_a_resume_may_not_change():
    s = RunSpec.build(preset="pp5")
    assert s.resume_conflicts(train={"total_steps": 10, "lr": s.train.lr}, env=s.env,
                              policy=s.policy) == []
    got = s.resume_conflicts(train={"lr": 0.5, "total_steps": 3}, env="traffic_junction_easy",
                             policy_options={"rounds": 2, "directed": False},
                             env_options={"no_such_key": 1})
    assert got == [("env", "traffic_junction_easy", s.env), ("env_options.no_such_key", 1, "<unset>"),
                   ("policy_options.directed", False, True),
                   ("lr", 0.5, s.train.lr)]


def test_train_takes_a_spec_and_resumes_from_its_run_json(tmp_path):
    spec = RunSpec.build(env="predator_prey", env_options=dict(dim=5, n_predators=2, vision=1,
                                                               max_steps=10),
                         policy_options=dict(hidden_size=16),
                         train=dict(num_envs=4, rollout_steps=5, total_steps=40, progress=False,
                                    tensorboard=False))
    train(spec, run_dir=str(tmp_path / "a"))
    train(RunSpec.load(str(tmp_path / "a")).resumed({"total_steps": 80}),
          run_dir=str(tmp_path / "a"), resume=True)
    ck = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert ck["update"] == 4 and ck["run_spec"]["policy_options"] == {"hidden_size": 16}
    # the old form, train_run(spec, ...), still works for a release, with a warning
    with pytest.warns(DeprecationWarning, match="magicgnn.runs.train"):
        train_run(spec, run_dir=str(tmp_path / "b"))
    assert load_checkpoint(tmp_path / "b" / "checkpoint.pt")["update"] == 2
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="RunSpec carries"):
        train_run(spec, config=TrainConfig())
