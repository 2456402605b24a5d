"""What the command line promises: untrusted run folders, existing runs, resume rules, damaged or
misplaced files and user mistakes give one line on stderr and exit status 2 (``--debug``: the
traceback), and its output says what it did."""
import importlib
import json
import os
import shutil

import numpy as np
import pytest
import torch

from magicgnn import cli
from magicgnn.runs import loading
E = importlib.import_module("magicgnn.rl.evaluate")  # (magicgnn.rl.evaluate is also a function)
P = importlib.import_module("magicgnn.runs.plotting")

torch.set_num_threads(1)
SMALL = ["predator_prey", "--policy", "magic", "--env-opt", "dim=5", "n_predators=2", "max_steps=10",
         "--policy-opt", "hidden_size=16", "--num-envs", "4", "--rollout-steps", "10", "--no-progress",
         "--set", "tensorboard=false"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = str(tmp_path_factory.mktemp("runs") / "pp_magic_seed0")
    assert cli.main(["train", *SMALL, "--total-steps", "40", "--run-dir", run]) == 0
    return run


@pytest.fixture
def run(trained, tmp_path):
    """A private copy of the trained run."""
    path = str(tmp_path / "pp_magic_seed0")
    shutil.copytree(trained, path)
    return path


def fails(argv, capsys, *needles):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


# ------------------------------------------------------------------ 2. untrusted run folders
def plant(run, tmp_path, name):
    marker = tmp_path / "ran.txt"
    evil = tmp_path / f"evil_{name}.py"  # (a module is imported once per process)
    evil.write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    spec = json.load(open(os.path.join(run, "run.json")))
    spec["imports"] = [str(evil)]
    json.dump(spec, open(os.path.join(run, "run.json"), "w"))
    return evil, marker


@pytest.mark.parametrize("command", ["eval", "resume"])
def test_a_run_folder_does_not_run_its_imports_unless_trusted(run, tmp_path, capsys, command):
    evil, marker = plant(run, tmp_path, command)
    argv = (["eval", run, "--episodes", "2", "--num-envs", "2", "--no-media", "--no-progress"]
            if command == "eval" else
            ["train", "--run-dir", run, "--resume", "--total-steps", "80", "--no-progress"])
    fails(argv, capsys, "asks to import", "--trust-imports")
    assert not marker.exists()
    assert cli.main(argv + ["--trust-imports"]) == 0 and marker.exists()
    assert cli.main(argv + ["--import", str(evil)]) == 0  # named by the user: trusted


@pytest.mark.parametrize("command", ["eval", "resume"])
@pytest.mark.parametrize("where", ["cwd", "path"])
def test_a_module_named_by_the_env_field_is_not_imported_unless_trusted(
        run, tmp_path, capsys, monkeypatch, command, where):
    """run.json's ``"env": "pettingzoo:MODULE"`` with MODULE.py in the run folder: refused while
    the folder is the working directory of ``python -m magicgnn`` (on sys.path) or on the path,
    unless trusted; an installed module (pettingzoo's own) needs no trust."""
    name = f"evil_plugin_{command}_{where}"
    marker = tmp_path / f"{name}.ran"
    open(os.path.join(run, f"{name}.py"), "w").write(f"open({str(marker)!r}, 'w').write('ran')\n")
    spec = json.load(open(os.path.join(run, "run.json")))
    spec["env"] = f"pettingzoo:{name}"
    json.dump(spec, open(os.path.join(run, "run.json"), "w"))
    monkeypatch.syspath_prepend(run)  # python -m from the folder, or PYTHONPATH=folder
    if where == "cwd":
        monkeypatch.chdir(run)
    target = "." if where == "cwd" else run
    argv = (["eval", target, "--episodes", "2", "--num-envs", "2", "--no-media", "--no-progress"]
            if command == "eval" else
            ["train", "--run-dir", target, "--resume", "--total-steps", "80", "--no-progress"])
    fails(argv, capsys, "names the environment", "not installed code", "--trust-imports")
    assert not marker.exists()
    assert cli.main(argv + ["--trust-imports"]) == 2  # trusted: imported (it is no PettingZoo env)
    assert marker.exists()
    assert loading._installed("pettingzoo.sisl") and loading._installed("json")
    assert not loading._installed(name)


def test_a_registered_env_trains_evaluates_and_resumes_by_name(tmp_path, capsys, monkeypatch):
    """``magicgnn.envs.register`` in a module of the working directory, given as ``--import``."""
    from magicgnn import envs
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my_rendezvous_envs.py").write_text(
        "from magicgnn import envs\n"
        "def small(num_envs=1, seed=None, **options):\n"
        "    return envs.make('predator_prey', num_envs=num_envs, seed=seed,\n"
        "                     **{'dim': 5, 'n_predators': 2, 'max_steps': 10, **options})\n"
        "envs.register('my_rendezvous', small)\n")
    common = ["--policy-opt", "hidden_size=16", "--num-envs", "4", "--rollout-steps", "10",
              "--no-progress", "--set", "tensorboard=false"]
    assert cli.main(["train", "my_rendezvous", "--import", "my_rendezvous_envs", *common,
                     "--total-steps", "40", "--run-dir", "r"]) == 0
    assert json.load(open("r/run.json"))["imports"] == ["my_rendezvous_envs"]
    assert "my_rendezvous" in envs.available()
    ev = ["eval", "r", "--episodes", "2", "--num-envs", "3", "--no-media", "--no-progress"]
    assert cli.main(ev + ["--import", "my_rendezvous_envs"]) == 0
    assert json.load(open("r/eval.json"))["env"] == "my_rendezvous"
    assert cli.main(["train", "--run-dir", "r", "--resume", "--total-steps", "80", "--no-progress",
                     "--import", "my_rendezvous_envs"]) == 0
    assert load_update("r") == 2
    capsys.readouterr()
    fails(ev, capsys, "asks to import")  # the stored import still needs trust
    with pytest.raises(ValueError, match="built-in"):
        envs.register("predator_prey", envs.make)
    with pytest.raises(ValueError, match="already registered"):
        envs.register("my_rendezvous", lambda **kw: None)
    with pytest.raises(ValueError, match="factory"):
        envs.register("x_env", 3)


@pytest.mark.parametrize("other,needle", [
    (["--policy", "commnet"], "written for commnet on predator_prey, this run is magic on predator_prey"),
    (["--policy-opt", "hidden_size=8"], "of other sizes (first "),
])
def test_a_checkpoint_of_another_run_is_one_line_on_eval_and_resume(run, tmp_path, capsys, other, needle):
    """A CommNet checkpoint, or MAGIC weights of another size, in a MAGIC run folder."""
    argv = [a for a in SMALL]
    if other[0] == "--policy":
        argv[argv.index("magic")] = "commnet"
    else:
        argv[argv.index("hidden_size=16")] = "hidden_size=8"
    foreign = str(tmp_path / "foreign")
    assert cli.main(["train", *argv, "--total-steps", "40", "--run-dir", foreign]) == 0
    shutil.copy(os.path.join(foreign, "checkpoint.pt"), os.path.join(run, "checkpoint.pt"))
    capsys.readouterr()
    for cmd in (["eval", run, "--episodes", "2", "--num-envs", "2", "--no-media", "--no-progress"],
                ["train", "--run-dir", run, "--resume", "--total-steps", "80", "--no-progress"]):
        fails(cmd, capsys, "checkpoint.pt", needle)


def test_force_replaces_a_tb_link_without_writing_through_it(run, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.rmtree(os.path.join(run, "tb"), ignore_errors=True)
    os.symlink(outside, os.path.join(run, "tb"))
    argv = [a if a != "tensorboard=false" else "tensorboard=true" for a in SMALL]
    assert cli.main(["train", *argv, "--total-steps", "40", "--run-dir", run, "--force"]) == 0
    assert list(outside.iterdir()) == []  # nothing written into the linked folder
    assert not os.path.islink(os.path.join(run, "tb")) and os.listdir(os.path.join(run, "tb"))


def test_a_second_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_presets", interrupted)
    assert cli.main(["presets"]) == 130
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "interrupted again" in err
    with pytest.raises(KeyboardInterrupt):
        cli.main(["presets", "--debug"])


def load_update(run_dir):
    from magicgnn.rl.checkpoint import load_checkpoint
    return load_checkpoint(os.path.join(run_dir, "checkpoint.pt"))["update"]


# ------------------------------------------------------------------ 3. an existing run
def test_a_fresh_train_refuses_an_existing_run_and_force_replaces_it(run, capsys):
    before = open(os.path.join(run, "metrics.csv")).read()
    fails(["train", *SMALL, "--total-steps", "40", "--run-dir", run], capsys,
          "already holds a run", "--resume", "--force")
    assert open(os.path.join(run, "metrics.csv")).read() == before
    assert cli.main(["train", *SMALL, "--total-steps", "80", "--run-dir", run, "--force"]) == 0
    assert json.load(open(os.path.join(run, "run.json")))["train"]["total_steps"] == 80


def _hold_lock(run):
    """A second process that holds ``run``'s training lock until killed."""
    import subprocess
    import sys

    code = ("import sys, time; from magicgnn.runs.run_dir import training_lock\n"
            "with training_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", code, run], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_run_folder_holds_one_training_at_a_time_and_a_killed_one_leaves_no_lock(run, capsys):
    before = {name: open(os.path.join(run, name), "rb").read() for name in ("metrics.csv", "checkpoint.pt")}
    proc = _hold_lock(run)
    try:
        err = fails(["train", "--run-dir", run, "--resume", "--total-steps", "80"], capsys,
                    "is in use", f"pid {proc.pid}")
        assert run in err
        fails(["train", *SMALL, "--total-steps", "40", "--run-dir", run, "--force"], capsys, "is in use")
        after = {name: open(os.path.join(run, name), "rb").read() for name in before}
        assert after == before  # --force deleted nothing of the run in progress
    finally:
        proc.kill()  # SIGKILL: no clean-up code runs, the OS drops the lock
        proc.wait()
    assert cli.main(["train", "--run-dir", run, "--resume", "--total-steps", "80", "--no-progress"]) == 0


def test_the_training_lock_is_reentrant_and_a_resume_does_not_create_a_folder(tmp_path):
    from magicgnn.runs.run_dir import training_lock

    with training_lock(str(tmp_path / "a")):
        with training_lock(str(tmp_path / "a")):  # train_run, then Trainer.train
            pass
    with training_lock(str(tmp_path / "missing"), create=False):
        pass
    assert not (tmp_path / "missing").exists()


# ------------------------------------------------------------------ 5. resume rules
@pytest.mark.parametrize("extra, needle", [
    (["--policy", "commnet"], "--policy 'commnet'"), (["--num-envs", "8"], "--num-envs 8"),
    (["--lr", "0.5"], "--lr 0.5"), (["predator_prey_5"], "ENV 'predator_prey_5'"),
    (["--env-opt", "dim=6"], "--env-opt dim= 6"), (["--set", "gamma=0.5"], "--set gamma= 0.5"),
    (["--preset", "pp5"], "--preset 'pp5'"),
])
def test_resume_refuses_options_that_would_change_the_run(run, capsys, extra, needle):
    fails(["train", "--run-dir", run, "--resume", "--no-progress", *extra], capsys,
          "--resume keeps the run's settings", needle)


def test_resume_applies_checkpoint_every_time_limit_and_equal_options(run, capsys):
    from magicgnn.rl.checkpoint import load_checkpoint

    assert cli.main(["train", "--run-dir", run, "--resume", "--no-progress", "--total-steps", "120",
                     "--checkpoint-every", "1", "--time-limit", "1000", "--num-envs", "4",
                     "--policy", "magic"]) == 0
    cfg = load_checkpoint(os.path.join(run, "checkpoint.pt"))["config"]
    assert cfg["checkpoint_every"] == 1 and cfg["time_limit_s"] == 1000 and cfg["total_steps"] == 120
    assert "resuming from update 1" in capsys.readouterr().out


# ------------------------------------------------------------------ 6. damage, misplacement
@pytest.mark.parametrize("damage", ["flip", "truncate", "empty"])
def test_a_damaged_checkpoint_is_one_clear_line(run, capsys, damage):
    path = os.path.join(run, "checkpoint.pt")
    data = bytearray(open(path, "rb").read())
    if damage == "flip":
        w = torch.load(path, weights_only=True)["model"]
        big = max(w.values(), key=lambda t: t.numel()).numpy().tobytes()
        at = bytes(data).find(big[64:96])
        data[at + 1] ^= 0x55
    data = data if damage == "flip" else data[: len(data) // 2 if damage == "truncate" else 0]
    open(path, "wb").write(bytes(data))
    fails(["eval", run, "--episodes", "2", "--num-envs", "2", "--no-media"], capsys, "checkpoint",
          {"flip": "corrupt", "truncate": "truncated", "empty": "empty"}[damage])
    fails(["train", "--run-dir", run, "--resume", "--no-progress"], capsys, "checkpoint")


def test_a_run_dir_that_is_a_file_fails_before_anything_is_built(tmp_path, capsys, monkeypatch):
    path = tmp_path / "afile"
    path.write_text("x")
    import magicgnn.envs

    monkeypatch.setattr(magicgnn.envs, "make", lambda *a, **k: pytest.fail("env built"))
    fails(["train", *SMALL, "--run-dir", str(path)], capsys, "is a file")


def test_an_unwritable_eval_folder_fails_before_the_evaluation(run, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(E, "evaluate", lambda *a, **k: pytest.fail("evaluated"))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    fails(["eval", run, "--out", str(blocker / "sub")], capsys, "--out")

    import tempfile

    def read_only(*a, **k):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    fails(["eval", run], capsys, "cannot write in", "Read-only file system")


# ------------------------------------------------------------------ 7. user mistakes
def test_user_mistakes_are_one_line_and_debug_shows_the_traceback(run, tmp_path, capsys):
    fails(["train", "no_such_env", "--run-dir", str(tmp_path / "a")], capsys,
          "unknown environment 'no_such_env'")
    fails(["train", *SMALL, "--policy", "no_such_policy", "--run-dir", str(tmp_path / "b")], capsys,
          "unknown policy 'no_such_policy'")
    fails(["eval", str(tmp_path / "missing")], capsys, "no run folder")
    fails(["train", "--run-dir", str(tmp_path / "missing"), "--resume"], capsys, "does not exist")
    fails(["train", *SMALL, "--import", "no_such_module_xyz", "--run-dir", str(tmp_path / "c")],
          capsys, "no module 'no_such_module_xyz'")
    spec_path = os.path.join(run, "run.json")
    open(spec_path, "w").write("{not json")
    fails(["eval", run], capsys, "run.json", "not valid JSON")
    json.dump({"env": "predator_prey"}, open(spec_path, "w"))
    fails(["eval", run], capsys, "missing field")
    with pytest.raises(ValueError, match="missing field"):
        cli.main(["--debug", "eval", run])


# ------------------------------------------------------------------ 9. output a person reads
def test_presets_has_a_header_and_eval_options_are_described(capsys):
    cli.main(["presets"])
    assert capsys.readouterr().out.splitlines()[0].split()[:3] == ["preset", "environment", "policy"]
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["eval"]
    undocumented = [a.dest for a in sub._actions if a.dest != "help" and not a.help]
    assert not undocumented


def test_a_rounded_budget_is_announced(tmp_path, capsys):
    assert cli.main(["train", *SMALL, "--total-steps", "50", "--run-dir", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "total steps 50 rounded up to 80 (2 whole updates of 40 env steps)" in out
    # (tensorboard=false in SMALL: the closing line names no tb/ folder that was not written)
    assert "results in" in out and "tensorboard --logdir" not in out


def test_plot_goes_into_the_run_folder_with_a_title_and_readable_labels(run, monkeypatch, tmp_path):
    import matplotlib.figure

    seen = {}
    real = matplotlib.figure.Figure.savefig

    def spy(fig, path, *a, **k):
        ax = fig.axes[0]
        seen.update(title=ax.get_title(), y=ax.get_ylabel(), x=ax.get_xlabel())
        return real(fig, path, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    assert cli.main(["plot", run, "--metric", "charts/success"]) == 0
    assert os.path.isfile(os.path.join(run, "learning_curves.png")) and not os.listdir(".")
    assert "success rate" in seen["y"] and "charts/success" in seen["y"]
    assert "success rate" in seen["title"] and "standard error" in seen["title"]
    assert seen["x"] == "env steps"


def test_the_heatmap_says_what_it_shows(tmp_path, monkeypatch):
    import matplotlib.figure

    texts = []
    real = matplotlib.figure.Figure.savefig

    def spy(fig, path, *a, **k):
        texts.extend([fig._suptitle.get_text() if fig._suptitle else ""]
                     + [ax.get_ylabel() for ax in fig.axes])
        return real(fig, path, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    graphs = np.random.default_rng(0).integers(0, 2, (5, 2, 3, 3)).astype(float)
    P.plot_graph_heatmaps(graphs, str(tmp_path / "g.png"), title="one deterministic episode")
    assert any("1 on, 0 off" in t for t in texts)  # the colour bar's label


def test_the_eval_heatmap_title_names_the_deterministic_episode(run, monkeypatch):
    seen = {}
    monkeypatch.setattr(P, "plot_graph_heatmaps", lambda g, path, title="": seen.setdefault("t", title) and path)
    assert cli.main(["eval", run, "--episodes", "2", "--num-envs", "2", "--no-progress"]) == 0
    assert "deterministic episode" in seen["t"] and "greedy" in seen["t"]


def test_gif_frames_last_1000_over_fps_ms_and_carry_a_caption(tmp_path):
    from PIL import Image

    frames = [np.full((20, 30, 3), 40 * t, np.uint8) for t in range(3)]
    path = P.save_gif(frames, str(tmp_path / "e.gif"), fps=4,
                      legend=[("predator", (40, 90, 200)), ("prey", (220, 60, 40))], title="pp")
    with Image.open(path) as im:
        assert im.n_frames == 3 and im.info["duration"] == 250
        assert im.size[0] == 30 and im.size[1] > 20  # the caption strip below the frame


def test_eval_progress_counts_the_episodes_evaluate_counts(run):
    import io

    from magicgnn import envs, policies
    from magicgnn.rl.progress import EpisodeProgress

    env = envs.make("predator_prey", num_envs=2, seed=0, dim=5, n_predators=2, max_steps=10)
    policy = policies.make("magic", env.obs_dim, env.num_actions, hidden_size=16)
    out = io.StringIO()
    progress = EpisodeProgress(env, 5, enabled=True, file=out)
    progress.phase("stochastic")
    r = E.evaluate(policy, progress, 5, seed=0)
    assert progress.bar.n == progress.bar.total == 6 == r.episodes
    progress.phase("blocked", runs=2)
    E.communication_efficiency(policy, progress, 5, seed=0)
    assert progress.bar.n == 12
    progress.finish()
    assert "stochastic" in out.getvalue() and "6/6" in out.getvalue() and "12/12" in out.getvalue()


def test_readme_says_where_the_main_jobs_results_go():
    import pathlib

    readme = (pathlib.Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert "results go" in readme.lower() and "metrics.csv" in readme
