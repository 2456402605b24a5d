import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from magicgnn import cli
from magicgnn.rl.checkpoint import load_checkpoint

torch.set_num_threads(1)
SMALL = ["predator_prey", "--policy", "magic", "--env-opt", "dim=5", "n_predators=2", "max_steps=10",
         "--policy-opt", "hidden_size=16", "--num-envs", "4", "--rollout-steps", "10", "--no-progress"]


def test_train_eval_plot_end_to_end(tmp_path, capsys):
    runs = []
    for seed in (0, 1):
        run = str(tmp_path / f"pp_magic_seed{seed}")
        assert cli.main(["train", *SMALL, "--total-steps", "120", "--seed", str(seed), "--run-dir", run,
                         "--set", "tensorboard=false", "entropy_coef=0.01"]) == 0
        runs.append(run)
    spec = json.load(open(os.path.join(runs[0], "run.json")))
    assert spec["env_options"] == {"dim": 5, "n_predators": 2, "max_steps": 10}
    assert spec["train"]["entropy_coef"] == 0.01 and spec["train"]["num_envs"] == 4
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert cli.main(["eval", runs[0], "--episodes", "4", "--num-envs", "2"]) == 0
        assert torch.get_num_threads() == 1  # --threads 1 by default, like train
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    assert "deterministic" in out and "efficiency" in out
    report = json.load(open(os.path.join(runs[0], "eval.json")))
    assert report["stochastic"]["episodes"] == 4 and len(report["stochastic"]["density"]) == 2
    assert {"improvement", "density", "efficiency"} <= set(report["efficiency_stochastic"])
    for name in ("graphs.png", "episode.gif"):
        assert os.path.getsize(os.path.join(runs[0], name)) > 100
    png = str(tmp_path / "curves.png")
    assert cli.main(["plot", *runs, "--metric", "charts/episodic_return", "--out", png]) == 0
    assert os.path.getsize(png) > 1000


def test_eval_on_another_environment(tmp_path, capsys):
    """--env / --env-opt: the policy acts in an environment other than its run's (transfer),
    the report says which; a mismatched observation size and a missing --out fail in one line."""
    run = str(tmp_path / "run")
    assert cli.main(["train", *SMALL, "--total-steps", "40", "--run-dir", run,
                     "--set", "tensorboard=false"]) == 0
    out = str(tmp_path / "transfer")
    assert cli.main(["eval", run, "--env-opt", "max_steps=3", "--episodes", "4", "--num-envs", "2",
                     "--no-media", "--out", out]) == 0
    report = json.load(open(os.path.join(out, "eval.json")))
    assert report["env_options"] == {"dim": 5, "n_predators": 2, "max_steps": 3}
    assert report["stochastic"]["episodes"] == 4 and report["stochastic"]["steps_taken"] <= 3
    assert not os.path.exists(os.path.join(run, "eval.json"))  # the run's own results untouched
    capsys.readouterr()
    for argv, message in (
            (["eval", run, "--env-opt", "max_steps=3"], "give --out"),
            (["eval", run, "--env", "predator_prey", "--env-opt", "dim=7", "--out", out],
             "differ from the run's")):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err


def test_eval_with_policy_options_that_keep_the_weights(tmp_path, capsys):
    """--policy-opt at eval: MAGIC's attention pruning on a trained run, reported in eval.json;
    refused without --out, and an option that changes the weights' shapes fails in one line."""
    run = str(tmp_path / "run")
    assert cli.main(["train", *SMALL, "--total-steps", "40", "--run-dir", run,
                     "--set", "tensorboard=false"]) == 0
    out = str(tmp_path / "pruned")
    assert cli.main(["eval", run, "--policy-opt", "attention_topk=1", "--episodes", "4",
                     "--num-envs", "2", "--no-media", "--out", out]) == 0
    report = json.load(open(os.path.join(out, "eval.json")))
    assert report["policy_options"] == {"attention_topk": 1}
    for mode in ("stochastic", "deterministic"):  # at most one sender of 2 per receiver
        assert all(0 < d <= 0.5 for d in report[mode]["density"]), report[mode]["density"]
    capsys.readouterr()
    for argv, message in ((["eval", run, "--policy-opt", "attention_topk=1"], "give --out"),
                          (["eval", run, "--policy-opt", "hidden_size=8", "--out", out], "")):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err


def test_resume_extends_a_finished_run(tmp_path, capsys):
    run = str(tmp_path / "r")
    cli.main(["train", *SMALL, "--total-steps", "40", "--run-dir", run, "--set", "tensorboard=false"])
    assert load_checkpoint(os.path.join(run, "checkpoint.pt"))["update"] == 1
    cli.main(["train", "--run-dir", run, "--resume", "--total-steps", "80", "--no-progress"])
    assert load_checkpoint(os.path.join(run, "checkpoint.pt"))["update"] == 2
    # a run folder written by another version, with a setting this one does not know
    spec = json.load(open(os.path.join(run, "run.json")))
    spec["train"]["no_such_setting"] = 1
    json.dump(spec, open(os.path.join(run, "run.json"), "w"))
    assert cli.main(["train", "--run-dir", run, "--resume", "--total-steps", "120", "--no-progress"]) == 2
    assert "unknown TrainConfig field(s) ['no_such_setting']" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown TrainConfig field.*no_such_setting"):  # --debug
        cli.main(["train", "--run-dir", run, "--resume", "--no-progress", "--debug"])


def test_bad_options_fail_clearly(tmp_path, capsys):
    for argv, message in (
            (["train", *SMALL, "--set", "learning_rate=1", "--run-dir", str(tmp_path / "x")],
             "unknown TrainConfig field"),
            (["train", *SMALL, "--env-opt", "dimm=3", "--run-dir", str(tmp_path / "y")],
             "unknown PredatorPreyConfig field(s) ['dimm']"),
            (["train", "--policy", "magic"], "expected an environment name or --preset")):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err


def test_presets_command_lists_every_preset(capsys):
    cli.main(["presets"])
    out = capsys.readouterr().out
    for name in ("pp5", "pp10", "tj_easy", "tj_medium", "tj_hard", "soccer", "highway_junction"):
        assert name in out


def test_sigterm_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    run = tmp_path / "sig"
    cmd = [sys.executable, "-m", "magicgnn", "train", *SMALL, "--total-steps", "1e7", "--run-dir", str(run),
           "--checkpoint-every", "100000", "--set", "tensorboard=false"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.time() + 120
        while time.time() < deadline:  # wait until it has trained a few updates
            p = run / "metrics.csv"
            if p.exists() and len(p.read_text().splitlines()) >= 4:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stdout.read()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "interrupted; checkpoint saved" in out
    ck = load_checkpoint(run / "checkpoint.pt")
    assert 3 <= ck["update"] < 1e7 / 40
    # and the run continues from there
    cli.main(["train", "--run-dir", str(run), "--resume", "--total-steps", str((ck["update"] + 1) * 40),
              "--no-progress"])
    assert load_checkpoint(run / "checkpoint.pt")["update"] == ck["update"] + 1


def test_fields_lists_every_setting_with_the_algorithms_and_presets_values(capsys):
    import dataclasses

    from magicgnn.cli import main
    from magicgnn.rl.config import TrainConfig

    assert main(["fields", "--algo", "mappo"]) == 0
    out = capsys.readouterr().out
    assert "num_minibatches = 2" in out and "value_norm = True" in out
    names = [line.split(" = ")[0] for line in out.splitlines() if not line.startswith(" ")]
    assert names == [f.name for f in dataclasses.fields(TrainConfig)]
    assert main(["fields", "--preset", "pp10"]) == 0
    assert "lr = 0.0003" in capsys.readouterr().out
    assert main(["fields", "--preset", "pp7"]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_repeated_option_flags_add_up_and_the_last_value_of_a_key_wins():
    from magicgnn.cli import _pairs, build_parser

    args = build_parser().parse_args(
        ["train", "predator_prey", "--set", "gamma=0.9", "--env-opt", "dim=5", "--set", "lr=0.01",
         "gamma=0.5", "--env-opt", "observation=coordinates", "--policy-opt", "hidden_size=8"])
    assert _pairs(args.set, "--set") == {"gamma": 0.5, "lr": 0.01}
    assert _pairs(args.env_opt, "--env-opt") == {"dim": 5, "observation": "coordinates"}
    assert _pairs(args.policy_opt, "--policy-opt") == {"hidden_size": 8}
    args = build_parser().parse_args(["train", "predator_prey", "--import", "a.py", "--import", "b"])
    assert args.imports == ["a.py", "b"]
    args = build_parser().parse_args(["eval", "runs/x", "--env-opt", "dim=5", "--env-opt", "vision=0"])
    assert _pairs(args.env_opt, "--env-opt") == {"dim": 5, "vision": 0}


def test_init_from_starts_a_run_from_another_runs_weights_on_another_grid(tmp_path, capsys):
    """A curriculum step: weights trained on a 5x5 grid (coordinates observations, the same
    inputs on every grid size) start a run on a 7x7 grid; the new run's first checkpoint moved
    away from them by one update only, its run.json records the source, and it resumes."""
    small = ["predator_prey", "--policy", "magic", "--env-opt", "n_predators=2", "max_steps=10",
             "observation=coordinates", "--policy-opt", "hidden_size=16", "--num-envs", "4",
             "--rollout-steps", "10", "--no-progress", "--set", "tensorboard=false"]
    first, second = str(tmp_path / "first"), str(tmp_path / "second")
    assert cli.main(["train", *small, "--env-opt", "dim=5", "--total-steps", "80", "--run-dir", first]) == 0
    source = load_checkpoint(os.path.join(first, "checkpoint.pt"))["model"]
    assert cli.main(["train", *small, "--env-opt", "dim=7", "--total-steps", "40", "--lr", "1e-12",
                     "--seed", "5", "--run-dir", second, "--init-from", first]) == 0
    ck = load_checkpoint(os.path.join(second, "checkpoint.pt"))
    assert ck["update"] == 1 and ck["global_step"] == 40  # counters start afresh
    # one update at lr 1e-12 leaves the weights where the source left them (a fresh init would not)
    assert all(torch.allclose(ck["model"][k], v, atol=1e-6) for k, v in source.items())
    assert json.load(open(os.path.join(second, "run.json")))["init_from"] == first
    assert cli.main(["train", "--run-dir", second, "--resume", "--total-steps", "80", "--no-progress"]) == 0
    assert load_checkpoint(os.path.join(second, "checkpoint.pt"))["update"] == 2
    capsys.readouterr()
    # one-line errors: another policy, weights of another size, no weights there, with --resume
    for argv, message in (
            (["--policy", "commnet", "--run-dir", str(tmp_path / "a"), "--init-from", first],
             "holds a 'magic' policy, this run trains 'commnet'"),
            (["--policy-opt", "hidden_size=8", "--run-dir", str(tmp_path / "b"), "--init-from", first],
             "weights do not fit this run's"),
            (["--run-dir", str(tmp_path / "c"), "--init-from", str(tmp_path)],
             "expected a run folder (run.json and checkpoint.pt) or a model folder")):
        assert cli.main(["train", *small, "--total-steps", "40", *argv]) == 2
        err = capsys.readouterr().err
        assert "init_from" in err and message in err and len(err.strip().splitlines()) == 1, err
    assert cli.main(["train", "--run-dir", second, "--resume", "--init-from", first]) == 2
    assert "--resume and --init-from: choose one" in capsys.readouterr().err
