import os
import subprocess
import sys

import pytest
import torch

from magicgnn.rl.checkpoint import load_checkpoint

HERE = os.path.dirname(__file__)


@pytest.mark.parametrize("algo", ["paper", "mappo"])
def test_two_process_gloo_training_stays_in_sync(tmp_path, algo):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           os.path.join(HERE, "ddp_worker.py"), str(tmp_path), algo]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["world"] == r1["world"] == 2
    # the ranks step different environments, yet apply the same summed gradient
    assert torch.equal(r0["grad"], r1["grad"]) and r0["grad"].abs().sum() > 0
    for k in r0["init"]:
        assert torch.equal(r0["init"][k], r1["init"][k])
    for k in r0["final"]:
        assert torch.equal(r0["final"][k], r1["final"][k]), k
    changed = [k for k in r0["final"] if not torch.equal(r0["final"][k], r0["init"][k])]
    assert changed
    again = load_checkpoint(tmp_path / "run_again" / "checkpoint.pt")["model"]
    for k in again:  # same seed and world size: the same parameters
        assert torch.equal(again[k], r0["final"][k]), k
    ck = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert ck["world_size"] == 2 and len(ck["ranks"]) == 2
    assert not torch.equal(ck["ranks"][0]["rng"]["torch"], ck["ranks"][1]["rng"]["torch"])
    assert ck["global_step"] == 8 * 5 * 3
    if algo == "mappo":  # the running return statistics agree too (reduced over both ranks)
        assert ck["value_norm"]["debias"] > 0
        assert r0["metrics"]["charts/value_norm_std"] == r1["metrics"]["charts/value_norm_std"]


def test_a_lost_rank_is_one_line_naming_it(monkeypatch):
    """A collective that fails because the other process is gone (gloo raises a RuntimeError,
    'Connection closed by peer') becomes one LostRankError line (the CLI prints it, exit 2)."""
    import torch
    from magicgnn.rl import distributed as D

    def broken(*args, **kwargs):
        raise RuntimeError("[../gloo/transport/tcp/pair.cc:534] Connection closed by peer [127.0.0.1]:1234\nmore")

    monkeypatch.setattr(D.dist, "all_reduce", broken)
    ctx = D.DistContext(rank=0, world_size=2)
    with pytest.raises(D.LostRankError, match=r"^rank 0 of 2: all_reduce failed: rank 1 is gone") as info:
        ctx.all_reduce_sum(torch.zeros(1))
    assert "\n" not in str(info.value) and "--resume" in str(info.value)
    with pytest.raises(D.LostRankError, match=r"one of ranks \[0, 2\] is gone"):
        D.DistContext(rank=1, world_size=3).any(True)
