"""Smoke test: every script in examples/ runs end to end with a tiny budget.

All scripts run in one subprocess (one import of torch / torch_geometric instead of five), each
as ``__main__`` with its own ``sys.argv``."""
import math
import os
import re
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = {
    "train_predator_prey.py": ["--total-steps", "1", "--eval-episodes", "4", "--threads", "1",
                               "--num-envs", "4"],
    "train_traffic_junction.py": ["--total-steps", "1", "--eval-episodes", "2", "--num-envs", "4",
                                  "--improved"],
    "train_soccer.py": ["--total-steps", "1", "--eval-episodes", "2", "--num-envs", "4"],
    "train_highway_junction.py": ["--total-steps", "1", "--eval-episodes", "1", "--num-envs", "2"],
    "custom_policy.py": ["--total-steps", "1", "--num-envs", "4"],
    "train_large_team.py": ["--total-steps", "1", "--eval-episodes", "2", "--num-envs", "2",
                            "--predators", "8"],
    "train_pettingzoo.py": ["--total-steps", "1", "--eval-episodes", "2", "--num-envs", "2"],
    "train_vmas.py": ["--total-steps", "1", "--eval-episodes", "2", "--num-envs", "4"],
    "benchmarl_vmas.py": ["--minutes", "0.01", "--frames", "20", "--n-envs", "2",
                          "--frames-per-batch", "10", "--minibatch", "10", "--epochs", "1",
                          "--max-steps", "5"],
}
# scripts whose --run-dir holds one run folder per policy
RUN_FOLDERS = {"train_pettingzoo.py": ["magic_seed0", "commnet_seed0"],
               "benchmarl_vmas.py": ["magic", "mlp", "gnn"]}
# scripts that print magicgnn.rl.comparison_line, one line per run folder above
COMPARED = ("train_predator_prey.py", "train_traffic_junction.py", "train_soccer.py",
            "train_pettingzoo.py", "train_vmas.py", "train_highway_junction.py",
            "train_large_team.py")
LINE = re.compile(r"^(\S+): before: (.+) \| after ([\d,]+) env steps \((\d+) s\): (.+)$", re.M)


def comparisons(section: str):
    """The ``comparison_line`` rows of one script's output: (env steps, before, after), each
    side a dict measure -> value."""
    parse = lambda side: {k: float(v) for k, v in re.findall(r"([a-z ]+) (-?[\d.]+|nan)", side)}
    return [(int(m[3].replace(",", "")), parse(m[2]), parse(m[5])) for m in LINE.finditer(section)]


def test_every_example_is_listed():
    found = {f for f in os.listdir(os.path.join(ROOT, "examples")) if f.endswith(".py")}
    assert found == set(SCRIPTS)


def test_examples_run_with_a_tiny_budget(tmp_path):
    for module in ("highway_env", "vmas", "scipy", "benchmarl"):
        pytest.importorskip(module)
    runner = textwrap.dedent(f"""
        import runpy, sys, os, torch
        torch.set_num_threads(1)
        for name, argv in {SCRIPTS!r}.items():
            sys.argv = [name] + argv + ["--run-dir", os.path.join({str(tmp_path)!r}, name)]
            print("=== " + name, flush=True)
            try:
                runpy.run_path(os.path.join({ROOT!r}, "examples", name), run_name="__main__")
            except SystemExit as e:
                if e.code not in (0, None):
                    raise
    """)
    proc = subprocess.run([sys.executable, "-c", runner], capture_output=True, text=True, timeout=300,
                          cwd=str(tmp_path), env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    from magicgnn.rl.checkpoint import load_checkpoint

    sections = dict(re.findall(r"^=== (\S+)\n(.*?)(?=^=== |\Z)", proc.stdout, re.M | re.S))
    assert set(sections) == set(SCRIPTS), sorted(sections)
    for name in SCRIPTS:
        runs = RUN_FOLDERS.get(name, ["."])
        for run in runs:
            assert os.path.isfile(tmp_path / name / run / "checkpoint.pt"), (name, run)
        if name not in COMPARED:
            continue
        steps = [load_checkpoint(tmp_path / name / run / "checkpoint.pt")["global_step"] for run in runs]
        rows = comparisons(sections[name])
        assert len(rows) == len(runs), (name, sections[name][-2000:])
        for (trained, before, after), checkpointed in zip(rows, steps):
            # the line reports what the run did: its env steps, the same measures before and
            # after, each a number (success a rate, steps taken at least 1)
            assert trained == checkpointed > 0, name
            assert before.keys() == after.keys() and before, (name, before, after)
            for side in (before, after):
                assert all(not math.isnan(v) for v in side.values()), (name, side)
                assert 0 <= side.get("success", 0) <= 1 and side.get("steps taken", 1) >= 1, side
