"""Every preset trains for one tiny update: its env overrides, policy options and settings fit."""
import math

import pytest
import torch

from magicgnn.runs import presets
from magicgnn.rl.checkpoint import load_checkpoint
from magicgnn.runs import train_run


@pytest.mark.parametrize("name", presets.available())
def test_preset_runs_one_tiny_update(name, tmp_path):
    if name == "highway_junction":
        pytest.importorskip("highway_env")
    torch.set_num_threads(1)
    p = presets.get(name)
    # 4 envs: at least the minibatches any preset splits its envs into (highway_junction: 2)
    cfg = p.config(num_envs=4, rollout_steps=3, total_steps=12, progress=False, tensorboard=False)
    out = train_run(p.env, p.policy, env_options=p.env_options, policy_options=p.policy_options,
                    config=cfg, run_dir=str(tmp_path))
    assert out["update"] == 1 and math.isfinite(out["losses/value_loss"])
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck["run_spec"]["policy_options"] == p.policy_options
    assert ck["config"]["algo"] == p.config().algo
