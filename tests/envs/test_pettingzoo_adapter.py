"""from_pettingzoo: the batched contract over any PettingZoo ParallelEnv.

The reference is our own simulators: wrapped as ParallelEnvs (make_parallel) and wrapped back
(from_pettingzoo) they must give what make() gives, exactly for a first episode and in
distribution over many. A small scripted ParallelEnv checks agents that appear and leave."""
import functools

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from magicgnn.envs import from_pettingzoo, make, make_parallel
from magicgnn.envs.conformance import check_batched_env, check_seeding

KEYS = ("alive", "arrived", "final_obs", "final_alive", "episode_done", "episode_success",
        "episode_length", "episode_return")


def wrapped(name, num_envs, seed, **overrides):
    return from_pettingzoo(functools.partial(make_parallel, name, **overrides), num_envs, seed=seed)


@pytest.mark.parametrize("name", ["predator_prey_5", "traffic_junction_easy"])
def test_round_trip_reproduces_the_first_episode_exactly(name):
    # one copy reset with the same seed is the same simulator: identical until its episode ends
    # (then the adapter resets the ParallelEnv once more, which draws a new start)
    direct, adapter = make(name, num_envs=1, seed=7), wrapped(name, 1, seed=7)
    for attr in ("num_agents", "obs_dim", "num_actions"):
        assert getattr(adapter, attr) == getattr(direct, attr), attr
    assert adapter.single_observation_space == direct.single_observation_space
    assert adapter.single_action_space == direct.single_action_space
    (o1, i1), (o2, i2) = direct.reset(seed=7), adapter.reset(seed=7)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["alive"], i2["alive"])
    rng = np.random.default_rng(0)
    arrivals = 0
    for t in range(200):
        a = rng.integers(0, direct.num_actions, size=(1, direct.num_agents))
        s1, s2 = direct.step(a), adapter.step(a)
        for x, y in zip(s1[1:4], s2[1:4]):  # rewards, terminated, truncated
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}")
        for k in KEYS:
            if k not in ("alive",) or not s1[4]["episode_done"][0]:
                np.testing.assert_array_equal(s1[4][k], s2[4][k], err_msg=f"step {t}: {k}")
        arrivals += int(s2[4]["arrived"].sum())
        if s1[4]["episode_done"][0]:
            break
        np.testing.assert_array_equal(s1[0], s2[0], err_msg=f"step {t}: obs")
    else:
        raise AssertionError("the episode did not end")
    if name.startswith("traffic"):
        assert arrivals > 0  # cars entered, and the adapter reported them where make() did


def _random_stats(env, steps, seed=0):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    lengths, success, returns, reward, obs = [], [], [], [], []
    for _ in range(steps):
        o, r, term, trunc, info = env.step(rng.integers(0, env.num_actions, size=(env.num_envs, env.num_agents)))
        done = info["episode_done"]
        lengths += info["episode_length"][done].tolist()
        success += info["episode_success"][done].tolist()
        returns += info["episode_return"][done].tolist()
        reward.append(r.mean())
        obs.append(o.mean())
    return {k: np.asarray(v, dtype=float) for k, v in
            dict(length=lengths, success=success, ret=returns, reward=reward, obs=obs).items()}


def test_round_trip_reproduces_predator_prey_statistics():
    # B copies of the wrapped env against one batch of B: the same distributions under random
    # actions (means within 4 standard errors of their difference)
    a = _random_stats(make("predator_prey_5", num_envs=8, seed=1), 600, seed=1)
    b = _random_stats(wrapped("predator_prey_5", 8, seed=1), 600, seed=2)
    assert len(a["length"]) > 60 and len(b["length"]) > 60
    for k in ("length", "success", "ret", "reward", "obs"):
        x, y = a[k], b[k]
        se = np.sqrt(x.var(ddof=1) / len(x) + y.var(ddof=1) / len(y))
        assert abs(x.mean() - y.mean()) <= 4 * se + 1e-9, (k, x.mean(), y.mean(), se)


@pytest.mark.parametrize("name", ["predator_prey_5", "traffic_junction_easy"])
def test_conformance_on_wrapped_presets(name):
    counts = check_batched_env(wrapped(name, 3, seed=0), num_steps=120)
    assert counts["episodes"] >= 3
    assert (counts["arrivals"] > 0) == name.startswith("traffic")


def test_pursuit_conformance_seeding_and_render():
    pytest.importorskip("scipy")
    name = "pettingzoo:pettingzoo.sisl.pursuit_v6"
    env = make(name, num_envs=2, seed=0, max_cycles=30)
    assert (env.num_agents, env.obs_dim, env.num_actions) == (8, 7 * 7 * 3, 5)
    counts = check_batched_env(env, num_steps=70)
    assert counts["episodes"] >= 4
    check_seeding(name, num_envs=2, num_steps=20, max_cycles=30)
    frame = env.render("rgb_array", index=0)  # copy 0 renders: the env offers rgb_array
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    with pytest.raises(NotImplementedError, match="render_mode"):
        env.render("rgb_array", index=1)
    env.close()


@pytest.mark.parametrize("module", ["simple_spread_v4", "simple_adversary_v3"])
def test_mpe2_conformance_where_installed(module):
    pytest.importorskip("mpe2")  # not in the test extra: its pygame-ce clashes (docs/extending.md)
    env = make(f"pettingzoo:mpe2.{module}", num_envs=2, seed=0, max_cycles=25)
    assert check_batched_env(env, num_steps=60)["episodes"] >= 4
    env.close()


class Scripted(ParallelEnv):
    """Agent a from the start, b appears at step 1, a terminates at step 2, c appears at step 3,
    every agent is truncated at step 4 (c's info says success). Observations differ in size
    (Box(2), Box(3), Discrete(4) one-hot); c's actions start at 1. Rewards: the step number."""

    metadata = {"name": "scripted", "render_modes": []}

    def __init__(self, action_space=None, render_mode=None):
        self.possible_agents = ["a", "b", "c"]
        self._obs = {"a": spaces.Box(-1, 1, (2,)), "b": spaces.Box(-1, 1, (3,)), "c": spaces.Discrete(4)}
        self._act = {a: action_space or spaces.Discrete(3, start=1 if a == "c" else 0)
                     for a in self.possible_agents}
        self.render_mode = render_mode
        self.received, self.seed = [], -100

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def _observe(self):
        return {a: (self.t % 4 if a == "c" else np.full(self._obs[a].shape, self.seed + self.t / 10, np.float32))
                for a in self.agents}

    def reset(self, seed=None, options=None):
        self.seed = self.seed + 100 if seed is None else seed
        self.t, self.agents = 0, ["a"]
        return self._observe(), {a: {} for a in self.agents}

    def step(self, actions):
        assert set(actions) == set(self.agents), (actions, self.agents)
        self.received.append(dict(actions))
        self.t += 1
        rewards = {a: float(self.t) for a in self.agents}
        term = {a: self.t == 2 and a == "a" for a in self.agents}
        trunc = {a: self.t == 4 for a in self.agents}
        infos = {a: {"success": a == "c"} for a in self.agents}
        obs = self._observe()
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        if self.t == 1:
            self.agents.append("b")
        if self.t == 3:
            self.agents.append("c")
        obs.update({a: v for a, v in self._observe().items() if a not in obs})
        return obs, rewards, term, trunc, infos


def test_agents_that_appear_and_leave():
    env = from_pettingzoo(Scripted, num_envs=2, seed=10, max_agents=5)
    assert (env.num_agents, env.obs_dim, env.num_actions) == (5, 4, 3)
    assert env.agent_names == ("a", "b", "c")
    obs, info = env.reset()
    np.testing.assert_array_equal(info["alive"], [[1, 0, 0, 0, 0]] * 2)
    np.testing.assert_allclose(obs[:, 0, :2], [[10, 10], [11, 11]])  # seeds 10 and 11
    assert not obs[:, 0, 2:].any() and not obs[:, 1:].any()  # padding and absent agents are zeros
    expect_alive = [[1, 1, 0], [0, 1, 0], [0, 1, 1]]
    expect_arrived = [[0, 1, 0], [0, 0, 0], [0, 0, 1]]
    for t in range(3):
        obs, rew, term, trunc, info = env.step(np.full((2, 5), 2))
        np.testing.assert_array_equal(info["alive"][:, :3], [expect_alive[t]] * 2, err_msg=str(t))
        np.testing.assert_array_equal(info["arrived"][:, :3], [expect_arrived[t]] * 2, err_msg=str(t))
        assert not info["alive"][:, 3:].any() and not term.any() and not trunc.any()
    # the agent that terminated at step 2 got its reward in its slot, then left
    assert env.envs[0].received[1] == {"a": 2, "b": 2}
    assert env.envs[0].received[2] == {"b": 2}  # (c enters in that step)
    np.testing.assert_array_equal(obs[0, 2], [0, 0, 0, 1])  # c's Discrete observation, one-hot
    obs, rew, term, trunc, info = env.step(np.zeros((2, 5), dtype=np.int64))
    assert trunc.all() and not term.any() and info["episode_done"].all()
    assert env.envs[0].received[3] == {"b": 0, "c": 1}  # c's Discrete(3, start=1): 1 + action
    assert info["episode_success"].all()  # c's info said success
    np.testing.assert_array_equal(info["episode_length"], [4, 4])
    np.testing.assert_allclose(info["episode_return"], [1 + 2 * 2 + 3 + 2 * 4] * 2)  # rewards 1, 2+2, 3, 4+4
    np.testing.assert_array_equal(rew[0, :3], [0, 4, 4])
    np.testing.assert_array_equal(info["final_alive"][:, :3], [[0, 1, 1]] * 2)
    np.testing.assert_array_equal(info["alive"][:, :3], [[1, 0, 0]] * 2)  # reset in the step
    assert not info["arrived"].any()  # a finished row starts a new episode: no arrivals
    np.testing.assert_allclose(obs[:, 0, :2], [[110, 110], [111, 111]])  # autoreset: no seed
    counts = check_batched_env(from_pettingzoo(Scripted, num_envs=3, seed=0), num_steps=30)
    assert counts["arrivals"] > 0 and counts["episodes"] > 0


@pytest.mark.parametrize("space, shown", [
    (spaces.Box(-1, 1, (2,)), "Box"),
    (spaces.MultiDiscrete([3, 3]), "MultiDiscrete"),
])
def test_non_discrete_actions_are_refused_naming_the_space(space, shown):
    with pytest.raises(ValueError, match=rf"action_space\('a'\): expected gymnasium.spaces.Discrete, got {shown}"):
        from_pettingzoo(lambda: Scripted(action_space=space), num_envs=1)


def test_other_refusals_are_clear():
    class Mixed(Scripted):
        def action_space(self, agent):
            return spaces.Discrete(2 if agent == "b" else 3)

    with pytest.raises(ValueError, match="the same Discrete"):
        from_pettingzoo(Mixed, num_envs=1)
    with pytest.raises(ValueError, match="max_agents: expected at least len"):
        from_pettingzoo(Scripted, num_envs=1, max_agents=2)
    with pytest.raises(ValueError, match="env_fn: expected a callable"):
        from_pettingzoo(Scripted(), num_envs=1)
    with pytest.raises(ValueError, match="num_envs: expected a positive int"):
        from_pettingzoo(Scripted, num_envs=0)
    with pytest.raises(NotImplementedError, match="render_mode"):
        env = from_pettingzoo(Scripted, num_envs=1)
        env.reset()
        env.render()


@pytest.mark.parametrize("name, opts, message", [
    ("pettingzoo:no_such_module_xyz", {}, "no module 'no_such_module_xyz'"),
    ("pettingzoo:json", {}, "has no parallel_env"),
    ("pettingzoo:", {}, "expected pettingzoo:MODULE"),
    ("pettingzoo:magicgnn.envs.test_double", {}, "no module"),
])
def test_make_by_module_name_errors(name, opts, message):
    with pytest.raises(ValueError, match=message):
        make(name, num_envs=1, **opts)


def test_make_rejects_an_option_the_env_does_not_take():
    pytest.importorskip("scipy")
    with pytest.raises(ValueError, match=r"option\(s\) \['no_such_option'\] rejected"):
        make("pettingzoo:pettingzoo.sisl.pursuit_v6", no_such_option=1)
