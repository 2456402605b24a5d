import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from magicgnn.envs import make, make_parallel
from magicgnn.envs.base import MultiAgentVectorEnv, check_actions
from magicgnn.envs.parallel import ParallelEnvAdapter


class CountdownEnv(MultiAgentVectorEnv):
    """A toy env that follows only the base contract: agent i leaves after i + 1 steps, the
    episode ends (terminated) after 3 steps; obs = [step, agent index + 1]."""

    name = "countdown"

    def __init__(self, num_envs=1):
        self.num_envs, self.num_agents, self.obs_dim, self.num_actions = num_envs, 3, 2, 2
        self.t = np.zeros(num_envs, np.int64)

    def _obs(self):
        alive = np.arange(3)[None, :] >= self.t[:, None]  # agent i alive while t <= i
        obs = np.stack(np.broadcast_arrays(self.t[:, None].astype(np.float32), np.arange(1, 4, dtype=np.float32)[None]), -1)
        return (obs * alive[..., None]).astype(np.float32), alive

    def reset(self, seed=None):
        self.t[:] = 0
        obs, alive = self._obs()
        return obs, {"alive": alive}

    def step(self, actions):
        check_actions(actions, self.num_envs, 3, 2)
        self.t += 1
        obs, alive = self._obs()
        done = self.t >= 3
        info = {"final_obs": obs.copy(), "final_alive": alive.copy(), "episode_done": done.copy(),
                "episode_success": done.copy(), "episode_length": np.where(done, self.t, 0),
                "episode_return": np.where(done, 3.0, 0.0).astype(np.float32)}
        rewards = np.ones((self.num_envs, 3), np.float32)
        if done.any():
            self.t[done] = 0
            obs, alive = self._obs()
        info["alive"] = alive
        info["arrived"] = np.zeros_like(alive)  # agents only leave
        return obs, rewards, done, np.zeros_like(done), info

    def render(self, mode="rgb_array", index=0):
        return f"t={self.t[index]}" if mode == "ansi" else np.zeros((2, 2, 3), np.uint8)


def test_generic_adapter_keeps_agents_and_reports_the_final_observation():
    env = ParallelEnvAdapter(CountdownEnv(), render_mode="ansi")
    obs, infos = env.reset(seed=0)
    assert env.agents == ["agent_0", "agent_1", "agent_2"] == env.possible_agents
    assert all(infos[a]["alive"] for a in env.agents)
    obs, rew, term, trunc, infos = env.step({a: 0 for a in env.agents})
    # agent_0 is gone in the batched env but stays listed, masked, with zero observation
    assert env.agents == env.possible_agents
    assert infos["agent_0"]["alive"] is False and not obs["agent_0"].any()
    assert infos["agent_1"]["alive"] is True and obs["agent_1"].tolist() == [1.0, 2.0]
    assert env.render() == "t=1"
    env.step({"agent_1": 1, "agent_2": 0})  # agent_0 is absent: its action may be left out
    obs, rew, term, trunc, infos = env.step({a: 0 for a in env.agents})
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    # the observation is the finished episode's last one, not the autoreset one
    assert obs["agent_2"].tolist() == [0.0, 0.0] and infos["agent_2"]["alive"] is False
    assert infos["agent_0"]["episode_length"] == 3 and infos["agent_0"]["episode_success"] is True
    with pytest.raises(RuntimeError):
        env.step({})
    env.reset()
    assert env.agents == env.possible_agents


def test_generic_adapter_passes_pettingzoo_api_test():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # pettingzoo reports soft failures as warnings
        parallel_api_test(ParallelEnvAdapter(CountdownEnv()), num_cycles=20)


@pytest.mark.parametrize("name", ["predator_prey_5", "traffic_junction_easy", "traffic_junction_hard"])
def test_grid_envs_pass_pettingzoo_api_test(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(make_parallel(name, seed=0), num_cycles=150)


def test_parallel_matches_the_batched_env():
    """One implementation behind both: same seed and actions give the same trajectory."""
    batched = make("traffic_junction_easy", num_envs=1, seed=3)
    par = make_parallel("traffic_junction_easy", seed=3)
    b_obs, b_info = batched.reset(seed=3)
    p_obs, p_info = par.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(20):  # exactly one episode
        a = rng.integers(0, 2, (1, 5))
        b_obs, b_rew, b_term, b_trunc, b_info = batched.step(a)
        p_obs, p_rew, p_term, p_trunc, p_info = par.step({f"agent_{i}": int(a[0, i]) for i in range(5)})
        shown = b_info["final_obs"] if b_info["episode_done"][0] else b_obs
        alive = b_info["final_alive"] if b_info["episode_done"][0] else b_info["alive"]
        for i in range(5):
            np.testing.assert_array_equal(p_obs[f"agent_{i}"], shown[0, i])
            assert p_rew[f"agent_{i}"] == pytest.approx(float(b_rew[0, i]))
            assert p_info[f"agent_{i}"]["alive"] == bool(alive[0, i])
    assert all(p_trunc.values()) and par.agents == []
    assert p_info["agent_0"]["episode_success"] == bool(b_info["episode_success"][0])


def test_adapter_rejects_batches_and_bad_input():
    with pytest.raises(ValueError, match="num_envs"):
        ParallelEnvAdapter(make("predator_prey_5", num_envs=2))
    with pytest.raises(ValueError, match="render_mode"):
        ParallelEnvAdapter(make("predator_prey_5"), render_mode="human")
    env = make_parallel("predator_prey_5")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_9"):
        env.step({"agent_9": 0})
    with pytest.raises(ValueError, match="actions"):
        env.step({"agent_0": 7})
    img = env.render()
    assert img.ndim == 3 and img.dtype == np.uint8


def test_adapter_reports_a_handover_as_an_arrival():
    """A car leaves and a new one takes its slot in the same step: ``alive`` stays true, and
    ``infos[agent]["arrived"]`` says the name now stands for another car."""
    env = make_parallel("traffic_junction_easy", seed=0, p_arrive=0.0)
    env.reset(seed=0)
    tj = env.env
    last = tj.route_len[0] - 1
    tj.set_state(alive=[[True, False, False, False, False]], route=[[0, 0, 0, 0, 0]],
                 route_pos=[[last, 0, 0, 0, 0]])
    tj.config = type(tj.config)(**{**tj.config.__dict__, "p_arrive": 1.0})  # cars at both entries
    obs, rew, term, trunc, infos = env.step({a: 0 for a in env.agents})  # agent_0 drives out
    assert infos["agent_0"]["alive"] and infos["agent_0"]["arrived"]  # refilled in the same step
    assert infos["agent_1"]["arrived"] and not infos["agent_2"]["arrived"]
    obs, rew, term, trunc, infos = env.step({a: 1 for a in env.agents})  # everyone brakes
    assert [infos[a]["arrived"] for a in env.agents] == [False, False, True, True, False]
