"""Every shipped model folder (``models/*``, written by ``magicgnn export``) evaluates from a fresh
clone, and its deterministic figure agrees with the one recorded beside it (``eval.json``)
within the sampling error of a short evaluation."""
import json
import math
import os

import pytest
import torch

from magicgnn import cli

torch.set_num_threads(1)
ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models")
MODELS = sorted(d for d in (os.listdir(ROOT) if os.path.isdir(ROOT) else [])
                if os.path.isfile(os.path.join(ROOT, d, "model.pt")))
EPISODES = 200


@pytest.mark.parametrize("name", MODELS)
def test_shipped_model_evaluates_to_its_recorded_figure(name, tmp_path):
    model = os.path.join(ROOT, name)
    assert os.path.getsize(os.path.join(model, "model.pt")) < 8e6  # weights only
    out = str(tmp_path / name)
    assert cli.main(["eval", model, "--episodes", str(EPISODES), "--num-envs", "100",
                     "--no-media", "--no-progress", "--out", out]) == 0
    with open(os.path.join(out, "eval.json")) as f:
        now = json.load(f)["deterministic"]
    with open(os.path.join(model, "eval.json")) as f:
        recorded = json.load(f)["deterministic"]
    env = json.load(open(os.path.join(model, "run.json")))["env"]
    if name.endswith(("_sparse", "_budget")):  # pruned / budgeted (issue 42): shipped as sparse
        assert sum(now["density"]) / len(now["density"]) <= 0.5
    if env.startswith("predator_prey"):  # steps taken: within 5 standard errors of the mean
        se = max(now["steps_taken_stderr"], 0.05)
        assert abs(now["steps_taken"] - recorded["steps_taken"]) < 5 * se
    else:  # success rate: within 4 binomial standard errors (and 5 points at least)
        p = recorded["success"]
        se = math.sqrt(max(p * (1 - p), 1e-4) / EPISODES)
        assert abs(now["success"] - p) < max(4 * se, 0.05)
