"""Training, evaluation, plots and resume on the adapters' environments, by name, as a user
would: ``train_run("pettingzoo:...")`` / ``train_run("vmas:...")`` and the command line."""
import json
import math
import os

import pytest
import torch

from magicgnn import cli
from magicgnn.envs import make
from magicgnn.policies import make as make_policy
from magicgnn.rl import TrainConfig, evaluate
from magicgnn.rl.checkpoint import load_checkpoint
from magicgnn.runs import train_run

torch.set_num_threads(1)

PURSUIT = ("pettingzoo:pettingzoo.sisl.pursuit_v6", {"max_cycles": 5, "n_evaders": 10})
BALANCE = ("vmas:balance", {"max_steps": 5})


def _needs(name):
    pytest.importorskip("scipy" if name.startswith("pettingzoo") else "vmas")


@pytest.mark.parametrize("name, options", [PURSUIT, BALANCE], ids=["pursuit", "balance"])
def test_train_run_and_evaluate(name, options, tmp_path):
    _needs(name)
    cfg = TrainConfig(num_envs=4, rollout_steps=10, total_steps=4 * 10 * 3, progress=False,
                      tensorboard=False, checkpoint_every=0, seed=0)
    out = train_run(name, "magic", env_options=options, policy_options={"hidden_size": 16},
                    config=cfg, run_dir=str(tmp_path))
    assert out["update"] == 3 and math.isfinite(out["losses/value_loss"])
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck["run_spec"]["env"] == name and ck["run_spec"]["env_options"] == options
    env = make(name, num_envs=2, seed=1, **options)
    policy = make_policy("magic", env.obs_dim, env.num_actions, hidden_size=16)
    policy.load_state_dict(ck["model"])
    r = evaluate(policy, env, episodes=4)
    assert r.episodes == 4 and 1 <= r.steps_taken <= 5 and math.isfinite(r.episodic_return)
    env.close()


@pytest.mark.parametrize("name, options", [PURSUIT, BALANCE], ids=["pursuit", "balance"])
def test_command_line_train_resume_eval_plot(name, options, tmp_path, capsys):
    _needs(name)
    run = str(tmp_path / "run")
    env_opts = [f"{k}={v}" for k, v in options.items()]
    base = ["train", name, "--env-opt", *env_opts, "--policy-opt", "hidden_size=16",
            "--num-envs", "2", "--rollout-steps", "10", "--no-progress", "--set", "tensorboard=false"]
    assert cli.main([*base, "--total-steps", "20", "--run-dir", run]) == 0
    assert cli.main(["train", "--run-dir", run, "--resume", "--total-steps", "40", "--no-progress"]) == 0
    assert load_checkpoint(os.path.join(run, "checkpoint.pt"))["update"] == 2
    assert cli.main(["eval", run, "--episodes", "2", "--num-envs", "2", "--no-progress"]) == 0
    report = json.load(open(os.path.join(run, "eval.json")))
    assert report["env"] == name and report["stochastic"]["episodes"] == 2
    assert os.path.getsize(os.path.join(run, "graphs.png")) > 100
    png = str(tmp_path / "curves.png")
    assert cli.main(["plot", run, "--metric", "charts/episodic_return", "--out", png]) == 0
    assert os.path.getsize(png) > 1000
    capsys.readouterr()
    # a misspelled option of the environment: one line, exit status 2
    assert cli.main(["train", name, "--env-opt", "no_such_option=1", "--no-progress",
                     "--run-dir", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "no_such_option" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("name, message", [
    ("pettingzoo:no_such_module_xyz", "no module 'no_such_module_xyz'"),
    ("vmas:no_such_scenario", "unknown scenario"),
])
def test_command_line_unknown_names_are_one_line(name, message, tmp_path, capsys):
    if name.startswith("vmas"):
        pytest.importorskip("vmas")
    assert cli.main(["train", name, "--no-progress", "--run-dir", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
