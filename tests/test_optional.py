"""Every optional part, missing, gives one line naming its install step and exit status 2; the
default commands work without the ``viz`` extra (TensorBoard and media off with one line).

Each case runs in a fresh interpreter with the package hidden (``sys.modules[name] = None``, so
its import fails as if it were not installed), from a folder outside the repository."""
import json
import os
import subprocess
import sys

import pytest

from magicgnn import _optional

SMALL = ["predator_prey", "--policy", "magic", "--env-opt", "dim=5", "n_predators=2",
         "max_steps=10", "--policy-opt", "hidden_size=16", "--num-envs", "4",
         "--rollout-steps", "10", "--no-progress", "--total-steps", "40"]
HINT = "  (--debug for the traceback)"

# runs each command line in one fresh interpreter with the packages hidden, and prints, as JSON,
# each one's exit status, stdout and stderr (one interpreter: torch is imported once)
_RUN = """
import contextlib, io, json, runpy, sys
for name in {hidden!r}:
    sys.modules[name] = None
from magicgnn.cli import main
results = []
for cmd in {commands!r}:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            if cmd[0] == "-m":  # python -m MODULE
                runpy.run_module(cmd[1], run_name="__main__")
                rc = 0
            elif cmd[0] == "import":
                __import__(cmd[1])
                rc = 0
            else:
                rc = main(cmd)
        except SystemExit as e:
            rc = e.code
        except ImportError as e:
            rc, err = 1, io.StringIO(type(e).__name__ + ": " + str(e))
    results.append(dict(rc=rc, out=out.getvalue(), err=err.getvalue().strip()))
print(json.dumps(results))
"""


def run_hidden(hidden, commands, cwd):
    code = _RUN.format(hidden=list(hidden), commands=[list(c) for c in commands])
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


MISSING = [  # (command, the one line it must print)
    (["train", "highway_junction", "--total-steps", "10", "--run-dir", "r"],
     "magicgnn train: error: highway_junction (highway-env's road network) needs 'highway_env', "
     "which is not installed: pip install 'magicgnn[highway]'"),
    (["train", "grf_3v2", "--total-steps", "10", "--run-dir", "r"],
     "magicgnn train: error: grf_3v2 (Google Research Football) needs 'gfootball', which is not "
     f"installed: {_optional.INSTALL['gfootball']}"),
    (["train", "pettingzoo:mpe2.simple_spread_v3", "--total-steps", "10", "--run-dir", "r"],
     "magicgnn train: error: pettingzoo:mpe2.simple_spread_v3 needs 'mpe2', which is not "
     f"installed: {_optional.INSTALL['mpe2']}"),
    (["train", "vmas:balance", "--total-steps", "10", "--run-dir", "r"],
     "magicgnn train: error: vmas: the VMAS simulator is not installed (pip install 'magicgnn[vmas]')"),
    (["plot", "nowhere"],
     "magicgnn plot: error: magicgnn plot needs 'matplotlib', which is not installed: "
     "pip install 'magicgnn[viz]'"),
]


def test_a_missing_optional_part_is_one_line_and_exit_2_and_leaves_no_run_folder(tmp_path):
    hidden = ["highway_env", "gfootball", "mpe2", "vmas", "matplotlib", "tensordict"]
    expected = "pip install 'magicgnn[benchmarl]'"
    modules = ["magicgnn.integrations.benchmarl", "magicgnn.integrations.torchrl"]
    commands = ([c for c, _ in MISSING] + [["import", m] for m in modules]
                + [["-m", m] for m in modules])
    results = run_hidden(hidden, commands, tmp_path)
    for (cmd, line), r in zip(MISSING, results):
        assert (r["rc"], r["err"]) == (2, line + HINT), cmd
    assert not (tmp_path / "r").exists()  # no empty run folder left behind
    for m, r in zip(modules, results[len(MISSING):len(MISSING) + 2]):  # imported: an ImportError
        assert (r["rc"], r["err"]) == (1, f"MissingExtra: {m} needs 'tensordict', which is not "
                                          f"installed: {expected}")
    for m, r in zip(modules, results[len(MISSING) + 2:]):  # python -m: the line, exit status 2
        assert (r["rc"], r["err"]) == (2, f"{m}: error: {m} needs 'tensordict', which is not "
                                          f"installed: {expected}")


def test_without_the_viz_extra_train_and_eval_work_and_plot_names_it(tmp_path):
    train, ev, plot = run_hidden(
        ["tensorboard", "matplotlib", "imageio"],
        [["train", *SMALL, "--run-dir", "run"],
         ["eval", "run", "--episodes", "4", "--num-envs", "2", "--no-progress"], ["plot", "run"]],
        tmp_path)
    assert train["rc"] == 0, train["err"]
    assert train["err"] == ("magicgnn: TensorBoard logging needs 'tensorboard', which is not "
                            "installed: pip install 'magicgnn[viz]'; logging to metrics.csv only")
    # no folder named that is not there
    assert not (tmp_path / "run" / "tb").exists() and "tb/" not in train["out"]
    assert ev["rc"] == 0, ev["err"]
    assert ev["err"] == ("magicgnn eval: the graph heatmap and episode GIF needs 'matplotlib', "
                         "which is not installed: pip install 'magicgnn[viz]'; skipped "
                         "(--no-media leaves them out)")
    report = json.loads((tmp_path / "run" / "eval.json").read_text())
    assert report["stochastic"]["episodes"] >= 4 and "heatmap" not in report
    assert plot["rc"] == 2
    assert plot["err"] == ("magicgnn plot: error: magicgnn plot needs 'matplotlib', which is "
                           "not installed: pip install 'magicgnn[viz]'" + HINT)


def test_require_and_available(monkeypatch):
    assert _optional.require("json", "viz", "x").dumps(1) == "1"
    assert _optional.available("json") and not _optional.available("no_such_package_xyz")
    monkeypatch.setitem(sys.modules, "json_blocked_xyz", None)
    assert not _optional.available("json_blocked_xyz")
    with pytest.raises(_optional.MissingExtra, match=r"^the thing needs 'no_such_package_xyz', "
                                                     r"which is not installed: pip install 'magicgnn\[viz\]'$"):
        _optional.require("no_such_package_xyz.sub", "viz", "the thing")
    with pytest.raises(ValueError, match="extra"):
        _optional.require("json", "nope", "x")
