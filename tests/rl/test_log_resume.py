"""metrics.csv survives a kill during the resume rewrite, and is rebuilt from the checkpoint."""
import csv
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

from magicgnn import cli

torch.set_num_threads(1)
SMALL = ["predator_prey", "--policy", "magic", "--env-opt", "dim=5", "n_predators=2", "max_steps=10",
         "--policy-opt", "hidden_size=16", "--num-envs", "4", "--rollout-steps", "10", "--no-progress",
         "--set", "tensorboard=false"]


def updates(run) -> list:
    with open(os.path.join(run, "metrics.csv"), newline="") as f:
        return [int(r["update"]) for r in csv.DictReader(f)]


@pytest.fixture
def run(tmp_path):
    path = str(tmp_path / "run")
    assert cli.main(["train", *SMALL, "--total-steps", "80", "--checkpoint-every", "1",
                     "--run-dir", path]) == 0
    assert updates(path) == [1, 2]
    return path


def test_a_kill_while_resume_rewrites_the_log_keeps_every_row(run):
    # the child dies at its first write to metrics.csv (or a temporary file next to it)
    child = textwrap.dedent(f"""
        import builtins, os, signal, sys
        real_open = builtins.open

        class Killing:
            def __init__(self, f): self.f = f
            def write(self, data):
                self.f.write(data[: len(data) // 2]); self.f.flush()
                os.kill(os.getpid(), signal.SIGKILL)
            def __getattr__(self, name): return getattr(self.f, name)
            def __enter__(self): return self
            def __exit__(self, *exc): self.f.close()

        def killing_open(file, mode="r", *args, **kwargs):
            f = real_open(file, mode, *args, **kwargs)
            if os.path.basename(str(file)).startswith("metrics.csv") and ("w" in mode or "a" in mode):
                return Killing(f)
            return f

        builtins.open = killing_open
        from magicgnn import cli
        cli.main(["train", "--run-dir", {run!r}, "--resume", "--total-steps", "120", "--no-progress"])
    """)
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert updates(run) == [1, 2]
    # and the next resume goes on from there (and removes the killed writer's temporary file)
    assert cli.main(["train", "--run-dir", run, "--resume", "--total-steps", "120", "--no-progress"]) == 0
    assert updates(run) == [1, 2, 3]
    assert not [n for n in os.listdir(run) if ".tmp" in n]


@pytest.mark.parametrize("damage", ["empty", "missing", "short"])
def test_a_lost_log_is_rebuilt_from_the_checkpoint(run, damage, capsys):
    path = os.path.join(run, "metrics.csv")
    if damage == "missing":
        os.remove(path)
    else:
        lines = open(path).read().splitlines(keepends=True)
        open(path, "w").write("" if damage == "empty" else "".join(lines[:2]))
    assert cli.main(["train", "--run-dir", run, "--resume", "--total-steps", "120", "--no-progress"]) == 0
    assert updates(run) == [1, 2, 3]
    captured = capsys.readouterr()
    assert "rebuilt from the checkpoint's log" in captured.err
    assert "resuming from update 2" in captured.out
