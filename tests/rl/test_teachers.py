"""Teachers: behaviour cloning drives a student to the teacher's actions, DAgger mixing keeps PPO's
ratios exact, the policy gradient skips the teacher's steps, and resume is exact (or refused in
one line when the teacher cannot be rebuilt)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from magicgnn.rl import teachers
from magicgnn.rl.config import TrainConfig
from magicgnn.rl.rollout import Collector, replay
from magicgnn.rl.trainer import Trainer
from magicgnn.runs import train_run

from .fakes import FakeEnv, TinyPolicy

torch.set_num_threads(1)


def zero_teacher(env, obs, alive):
    """Always action 0: the reward of FakeEnv prefers 1, so only the teacher's pull gets there."""
    return np.zeros(np.shape(alive), np.int64)


def index_teacher(env, obs, alive):
    """Action 1 for agent 0, 0 for the others (read from the agent-index feature obs[..., 2])."""
    return (obs[..., 2] < 0.1).astype(np.int64)


teachers._USER.setdefault("test_zero", zero_teacher)
teachers._USER.setdefault("test_index", index_teacher)


def cfg(**kw):
    base = dict(num_envs=4, rollout_steps=6, tbptt=3, total_steps=4 * 6 * 4, progress=False,
                tensorboard=False, checkpoint_every=0, lr=1e-2)
    return TrainConfig.for_algo(kw.pop("algo", "paper"), **{**base, **kw})


def trainer(config, log_dir=None):
    torch.manual_seed(config.seed)
    env = FakeEnv(config.num_envs, seed=config.seed)
    return Trainer(env, TinyPolicy(env.obs_dim, env.num_actions), config, log_dir=log_dir)


def params(t):
    return torch.cat([p.detach().reshape(-1) for p in t.policy.parameters()])


@pytest.mark.parametrize("algo", ["paper", "ppo"])
def test_cloning_drives_the_student_to_the_teachers_actions(algo):
    # cloning alone (the teacher acts everywhere): agreement goes from chance to ~1
    t = trainer(cfg(algo=algo, teacher="test_index", bc_coef=1.0, teacher_pretrain_steps=10**6,
                    total_steps=4 * 6 * 40, lr=3e-2))
    t._seed_everything()
    t.collector.reset(seed=0)
    first = t.train_one_update()["teacher/agreement"]
    for _ in range(39):
        last = t.train_one_update()
    assert first < 0.8
    assert last["teacher/agreement"] > 0.97
    assert last["teacher/executed"] == 1.0 and last["teacher/beta"] == 1.0
    assert last["teacher/bc_loss"] < 0.2


def test_without_cloning_the_fake_env_reward_pulls_the_other_way():
    # the control: the same updates with the teacher only watching, the reward alone
    t = trainer(cfg(teacher="test_zero", total_steps=4 * 6 * 40, lr=3e-2))
    t._seed_everything()
    t.collector.reset(seed=0)
    for _ in range(40):
        m = t.train_one_update()
    assert m["teacher/agreement"] < 0.5 and m["teacher/executed"] == 0.0


def test_dagger_executes_the_teachers_action_and_ppo_ratios_start_at_one():
    torch.manual_seed(0)
    env = FakeEnv(8, seed=0)
    pol = TinyPolicy(env.obs_dim, env.num_actions)
    col = Collector(env, pol, action_seed=3)
    col.teacher, col.teacher_beta = zero_teacher, 0.5
    col.reset(seed=0)
    batch = col.collect(12, tbptt=4, grad=False)
    taken = batch.by_teacher & batch.alive
    assert 0.3 < taken.float().sum() / batch.alive.float().sum() < 0.7  # beta 0.5 per agent-step
    assert torch.all(batch.actions[batch.by_teacher] == 0)
    assert torch.any(batch.actions[~batch.by_teacher & batch.alive] == 1)  # the student's own
    lp, _, _, _, label_lp = replay(pol, batch, tbptt=4, teacher=True)
    # old log-probs are the student's of the executed action: the first PPO ratio is exactly 1
    assert torch.allclose(lp, batch.log_prob, atol=1e-6)
    assert torch.allclose(label_lp, batch.teacher_log_prob, atol=1e-6)
    assert torch.allclose(lp[batch.by_teacher], label_lp[batch.by_teacher], atol=1e-6)


def test_the_policy_gradient_skips_the_steps_the_teacher_took():
    # the teacher acts everywhere and cloning is off: the action head gets no gradient at all
    t = trainer(cfg(teacher="test_zero", dagger_beta=1.0, entropy_coef=0.0))
    before = t.policy.pi.weight.detach().clone()
    v_before = t.policy.v.weight.detach().clone()
    t.train()
    assert torch.equal(t.policy.pi.weight, before)
    assert not torch.equal(t.policy.v.weight, v_before)  # the value head learns the returns


def test_the_decays_start_after_the_pretraining():
    c = cfg(teacher="test_zero", bc_coef=2.0, bc_decay_steps=100, dagger_beta=0.4,
            dagger_beta_decay_steps=200, teacher_pretrain_steps=50)
    assert c.dagger_beta_at(49) == 1.0 and c.dagger_beta_at(50) == pytest.approx(0.4)
    assert c.dagger_beta_at(150) == pytest.approx(0.2) and c.dagger_beta_at(400) == 0.0
    assert c.bc_coef_at(0) == 2.0 and c.bc_coef_at(100) == pytest.approx(1.0)
    assert c.bc_coef_at(1000) == 0.0


@pytest.mark.parametrize("algo", ["paper", "ppo", "mappo"])
def test_resume_with_a_teacher_is_exact(tmp_path, algo):
    extra = dict(teacher="test_index", bc_coef=0.5, bc_decay_steps=4 * 6 * 3, dagger_beta=0.5,
                 dagger_beta_decay_steps=4 * 6 * 3, teacher_pretrain_steps=4 * 6)
    if algo == "mappo":
        extra.update(num_envs=4, rollout_steps=6, num_minibatches=2)
    straight = trainer(cfg(algo=algo, checkpoint_every=2, **extra), str(tmp_path / "a"))
    straight.train()
    first = trainer(cfg(algo=algo, checkpoint_every=2, **{**extra, "total_steps": 4 * 6 * 2}),
                    str(tmp_path / "b"))
    first.train()
    resumed = trainer(cfg(algo=algo, checkpoint_every=2, **extra), str(tmp_path / "b"))
    resumed.train(resume=True)
    assert resumed.update == straight.update == 4
    assert torch.equal(params(resumed), params(straight))
    assert resumed.last_metrics["teacher/agreement"] == straight.last_metrics["teacher/agreement"]


def test_a_run_whose_teacher_is_gone_resumes_with_one_line(tmp_path):
    config = cfg(teacher="test_gone", bc_coef=1.0, total_steps=4 * 6 * 2, checkpoint_every=1)
    common = dict(env="predator_prey", policy="commnet",
                  env_options=dict(dim=5, n_predators=2, vision=0, max_steps=10))
    # a teacher for predator-prey's 5 actions: always "stay"
    teachers._USER["test_gone"] = lambda env, obs, alive: np.full(np.shape(alive), 4, np.int64)
    train_run(**common, config=config, run_dir=str(tmp_path / "r"))
    del teachers._USER["test_gone"]
    with pytest.raises(ValueError, match=r"teacher: no teacher 'test_gone'"):
        train_run(**common, config=config.replace(total_steps=4 * 6 * 3), run_dir=str(tmp_path / "r"),
                  resume=True)


def test_teacher_names_and_actions_are_checked():
    with pytest.raises(ValueError, match="teacher: no teacher 'nope'"):
        teachers.make("nope")
    with pytest.raises(ValueError, match="no module 'no_such_module_xyz'"):
        teachers.make("no_such_module_xyz:act")
    with pytest.raises(ValueError, match="has no function 'nothing'"):
        teachers.make("json:nothing")
    env = FakeEnv(2, seed=0)
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"teacher: expected integer actions of shape \(2, 3\)"):
        teachers.teacher_actions(lambda e, o, a: np.zeros((2, 2), np.int64), env, obs, info["alive"])
    with pytest.raises(ValueError, match=r"teacher: expected actions in \[0, 2\)"):
        teachers.teacher_actions(lambda e, o, a: np.full((2, 3), 2), env, obs, info["alive"])
    with pytest.raises(ValueError, match="bc_coef: expected 0 without a teacher"):
        TrainConfig(bc_coef=1.0)
    with pytest.raises(ValueError, match=r"dagger_beta: expected a float in \[0, 1\]"):
        TrainConfig(teacher="test_zero", dagger_beta=1.5)
    with pytest.raises(ValueError, match="name: 'highway_yield' is a built-in teacher"):
        teachers.register("highway_yield", zero_teacher)
    assert {"highway_yield", "soccer_run_and_shoot", "soccer_passing"} <= set(teachers.available())


def test_a_module_teacher_is_found_and_a_stored_one_needs_trust(tmp_path):
    # from the command line in a folder with the user's module: trained, then resumed only
    # with --trust-imports (importing the module runs its code)
    (tmp_path / "my_teacher.py").write_text(
        "import numpy as np\n"
        "def stay(env, obs, alive):\n"
        "    return np.full(np.shape(alive), 4, np.int64)\n")
    base = [sys.executable, "-m", "magicgnn", "train", "predator_prey", "--policy", "commnet",
            "--env-opt", "dim=5", "n_predators=2", "vision=0", "max_steps=10", "--run-dir", "r",
            "--no-progress", "--num-envs", "4", "--rollout-steps", "5"]
    env = {**os.environ, "PYTHONPATH": ""}
    run = lambda *extra: subprocess.run(base + list(extra), cwd=tmp_path, capture_output=True,
                                        text=True, env=env)
    fresh = run("--total-steps", "20", "--set", "teacher=my_teacher:stay", "bc_coef=1.0")
    assert fresh.returncode == 0, fresh.stderr
    header = open(tmp_path / "r" / "metrics.csv").readline()
    assert "teacher/agreement" in header and "teacher/bc_loss" in header
    refused = run("--resume", "--total-steps", "40")
    assert refused.returncode != 0
    last = refused.stderr.strip().splitlines()[-1]
    assert "the teacher 'my_teacher:stay'" in last and "--trust-imports" in last
    trusted = run("--resume", "--total-steps", "40", "--trust-imports")
    assert trusted.returncode == 0, trusted.stderr
    assert json.load(open(tmp_path / "r" / "run.json"))["train"]["teacher"] == "my_teacher:stay"


@pytest.mark.parametrize("name, env_name", [("highway_yield", "highway_junction"),
                                            ("soccer_run_and_shoot", "soccer_3v2"),
                                            ("soccer_passing", "soccer_3v2")])
def test_the_builtin_teachers_act_in_their_envs(name, env_name):
    from magicgnn.envs import make

    if env_name == "highway_junction":
        pytest.importorskip("highway_env")
    env = make(env_name, num_envs=3, seed=0)
    obs, info = env.reset(seed=0)
    teacher = teachers.make(name)
    for _ in range(5):
        acts = teachers.teacher_actions(teacher, env, obs, info["alive"])
        assert acts.shape == (3, env.num_agents)
        obs, _, _, _, info = env.step(acts)
    env.close()


def test_evaluating_a_run_does_not_ask_to_trust_its_teacher(tmp_path, monkeypatch):
    from magicgnn.runs.loading import run_imports

    (tmp_path / "loose_teacher.py").write_text("def act(env, obs, alive):\n    return 0\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))  # found as a loose file, as `python -m` would
    spec = {"env": "predator_prey", "imports": [], "train": {"teacher": "loose_teacher:act"}}
    assert run_imports(spec, str(tmp_path), [], trust=False, training=False) == []
    with pytest.raises(ValueError, match="names the teacher 'loose_teacher:act'"):
        run_imports(spec, str(tmp_path), [], trust=False)
    assert run_imports(spec, str(tmp_path), ["loose_teacher"], trust=False) == ["loose_teacher"]
    # an installed module needs no trust (here the standard library)
    spec["train"]["teacher"] = "json:dumps"
    assert run_imports(spec, str(tmp_path), [], trust=False) == []
