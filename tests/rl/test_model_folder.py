"""``magicgnn export``: a model folder (run.json + float32 model.pt) that ``magicgnn eval`` reads
as it reads the run folder, with the same figures, a fraction of the checkpoint's size."""
import json
import os

import pytest
import torch

from magicgnn import cli
from magicgnn.rl.checkpoint import load_checkpoint
from magicgnn.runs.model_folder import WEIGHTS, state_dict_bytes

torch.set_num_threads(1)
SMALL = ["traffic_junction_easy", "--policy", "magic", "--policy-opt", "hidden_size=16",
         "--num-envs", "4", "--rollout-steps", "20", "--no-progress", "--set", "tensorboard=false"]
EVAL = ["--episodes", "8", "--num-envs", "4", "--no-media", "--no-progress"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("runs") / "tj_magic_seed0")
    assert cli.main(["train", *SMALL, "--total-steps", "160", "--run-dir", path]) == 0
    return path


def test_export_then_eval_gives_the_run_folders_figures(run, tmp_path, capsys):
    model = str(tmp_path / "models" / "tj_easy_magic")
    assert cli.main(["eval", run, *EVAL]) == 0
    assert cli.main(["export", run, model]) == 0
    assert "magicgnn eval " + model in capsys.readouterr().out
    assert sorted(os.listdir(model)) == ["eval.json", "model.pt", "run.json"]  # nothing else
    with open(os.path.join(run, "run.json")) as f, open(os.path.join(model, "run.json")) as g:
        assert json.load(f) == json.load(g)
    weights = load_checkpoint(os.path.join(model, WEIGHTS))
    ck = load_checkpoint(os.path.join(run, "checkpoint.pt"))
    assert set(weights["model"]) == set(ck["model"])
    assert all(v.dtype == torch.float32 for v in weights["model"].values() if v.is_floating_point())
    assert weights["global_step"] == ck["global_step"] == 160
    assert os.path.getsize(os.path.join(model, WEIGHTS)) < os.path.getsize(os.path.join(run, "checkpoint.pt"))
    assert state_dict_bytes(weights["model"]) == state_dict_bytes(ck["model"])

    out = str(tmp_path / "eval_of_model")
    assert cli.main(["eval", model, *EVAL, "--out", out]) == 0
    with open(os.path.join(run, "eval.json")) as f, open(os.path.join(out, "eval.json")) as g:
        a, b = json.load(f), json.load(g)
    for mode in ("stochastic", "deterministic"):
        assert a[mode] == b[mode]  # same weights, seed and env: the same episodes


def test_export_refuses_an_existing_model_and_resume_refuses_a_model_folder(run, tmp_path, capsys):
    model = str(tmp_path / "m")
    assert cli.main(["export", run, model]) == 0
    assert cli.main(["export", run, model]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli.main(["export", run, model, "--force"]) == 0
    assert cli.main(["train", "--run-dir", model, "--resume", "--no-progress"]) == 2
    assert "checkpoint" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "nothing"), model]) == 2


def test_eval_of_a_model_folder_never_replaces_its_recorded_figures(run, tmp_path, capsys):
    assert cli.main(["eval", run, *EVAL]) == 0
    model = str(tmp_path / "release")
    assert cli.main(["export", run, model]) == 0
    recorded = open(os.path.join(model, "eval.json"), "rb").read()
    capsys.readouterr()
    assert cli.main(["eval", model, "--episodes", "2", "--num-envs", "2", "--no-media",
                     "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "model folder" in err and "--out" in err and len(err.strip().splitlines()) == 1
    assert open(os.path.join(model, "eval.json"), "rb").read() == recorded
    out = str(tmp_path / "new_eval")
    assert cli.main(["eval", model, "--episodes", "2", "--num-envs", "2", "--no-media",
                     "--no-progress", "--out", out]) == 0
    assert os.path.isfile(os.path.join(out, "eval.json"))
    assert open(os.path.join(model, "eval.json"), "rb").read() == recorded


def test_exported_files_name_no_folder_of_this_machine(run, tmp_path):
    """A model folder travels to other machines: its JSON files give the run's paths relative
    to the runs folder (``tj_magic_seed0/graphs.png``), never this machine's absolute ones."""
    from magicgnn.runs.model_folder import portable_paths
    assert cli.main(["eval", run, *EVAL]) == 0
    model = str(tmp_path / "portable")
    assert cli.main(["export", run, model]) == 0
    root = os.path.dirname(os.path.dirname(run))
    for name in ("eval.json", "run.json"):
        with open(os.path.join(model, name)) as f:
            assert root not in f.read()
    with open(os.path.join(model, "eval.json")) as f:
        assert json.load(f)["run_dir"] == os.path.relpath(run, root)
    assert portable_paths({"a": ["/elsewhere/x", root + "/e/r"]}, root) == {"a": ["/elsewhere/x", "e/r"]}
