"""Small stand-ins for the trainer's tests: a batched env with uneven episodes and agents that
come and go, and a recurrent policy whose graph is drawn from the global torch RNG."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from magicgnn.envs.base import MultiAgentVectorEnv, check_actions
from magicgnn.policies.base import CommPolicy, PolicyOutput


class FakeEnv(MultiAgentVectorEnv):
    """N=3 agents, 2 actions. Episodes last 3..7 steps (drawn per episode). Agent 2 is absent on
    odd steps (and a new agent each time it comes back: ``info["arrived"]``). Reward of an alive agent: -0.1 + 0.2 * action. Success: return > -0.3."""

    name = "fake"
    num_agents, obs_dim, num_actions = 3, 4, 2

    def __init__(self, num_envs=4, seed=None):
        self.num_envs = num_envs
        self.rng = np.random.default_rng(seed)
        self.t = np.zeros(num_envs, np.int64)
        self.limit = np.zeros(num_envs, np.int64)
        self.ret = np.zeros(num_envs, np.float32)

    def _alive(self):
        a = np.ones((self.num_envs, 3), bool)
        a[:, 2] = self.t % 2 == 0
        return a

    def _obs(self):
        alive = self._alive()
        o = np.stack([np.broadcast_to(self.t[:, None] / 7.0, (self.num_envs, 3)),
                      np.broadcast_to(self.limit[:, None] / 7.0, (self.num_envs, 3)),
                      np.broadcast_to(np.arange(3) / 3.0, (self.num_envs, 3)),
                      self.rng.standard_normal((self.num_envs, 3))], -1).astype(np.float32)
        return o * alive[..., None], alive

    def _new(self, rows):
        self.t[rows] = 0
        self.ret[rows] = 0
        self.limit[rows] = self.rng.integers(3, 8, size=int(np.sum(rows)) if rows.dtype == bool else len(rows))

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._new(np.ones(self.num_envs, bool))
        obs, alive = self._obs()
        return obs, {"alive": alive}

    def step(self, actions):
        a = check_actions(actions, self.num_envs, 3, 2)
        alive = self._alive()
        before = alive
        rew = ((-0.1 + 0.2 * a) * alive).astype(np.float32)
        self.ret += rew.sum(1)
        self.t += 1
        done = self.t >= self.limit
        info = {"episode_done": done.copy(), "episode_success": done & (self.ret > -0.3),
                "episode_length": np.where(done, self.t, 0), "episode_return": np.where(done, self.ret, 0).astype(np.float32)}
        final_obs, final_alive = self._obs()
        if done.any():
            self._new(done)
        obs, alive = self._obs()
        # agent 2 comes back on even steps as a new agent (never in a finished row)
        info.update(alive=alive, arrived=alive & ~before & ~done[:, None], final_obs=np.where(done[:, None, None], final_obs, obs),
                    final_alive=np.where(done[:, None], final_alive, alive))
        return obs, rew, done.copy(), np.zeros(self.num_envs, bool), info

    def render(self, mode="rgb_array", index=0):
        img = np.zeros((8, 8, 3), np.uint8)
        img[: int(self.t[index]) + 1] = 200
        return img


class FakeEnvWithRNG(FakeEnv):
    """The optional RNG pair of the contract."""

    def get_rng_state(self):
        return self.rng.bit_generator.state

    def set_rng_state(self, state):
        self.rng.bit_generator.state = state


class TinyPolicy(CommPolicy):
    """GRU-cell agents; one round of communication over a graph drawn with ``torch.rand`` (so
    replaying the RNG matters); messages are averaged over incoming edges."""

    def __init__(self, obs_dim, num_actions, hidden_size=16):
        super().__init__(obs_dim, num_actions)
        self.enc = nn.Linear(obs_dim, hidden_size)
        self.cell = nn.GRUCell(hidden_size, hidden_size)
        self.pi = nn.Linear(2 * hidden_size, num_actions)
        self.v = nn.Linear(2 * hidden_size, 1)
        self.hidden_size = hidden_size

    def initial_state(self, batch_size, num_agents):
        return (torch.zeros(batch_size, num_agents, self.hidden_size),)

    def forward(self, obs, state, alive=None, aux_actions=None):
        alive = self.check_inputs(obs, alive)
        B, N, _ = obs.shape
        h = self.cell(torch.relu(self.enc(obs)).reshape(B * N, -1), state[0].reshape(B * N, -1)).view(B, N, -1)
        a = alive.float()
        g = (torch.rand(B, N, N) < 0.5).float() * a.unsqueeze(-1) * a.unsqueeze(-2)
        if self.comm_blocked:
            g = torch.zeros_like(g)
        m = g @ h / g.sum(-1, keepdim=True).clamp_min(1.0)
        x = torch.cat([h, m], -1)
        return PolicyOutput(self.pi(x), self.v(x).squeeze(-1), (h,), g.unsqueeze(0))
