"""PettingZoo ``ParallelEnv`` view of any batched environment of ``magicgnn.envs`` (batch of one).

The adapter relies only on the contract of ``magicgnn.envs.base``:

* agents are ``"agent_0" .. "agent_{N-1}"``; all of them are listed (``env.agents``) for the
  whole episode, so the agent set is fixed. An agent that is absent in the batched env (for
  example a car outside the junction) gets its all-zero observation, reward 0, and
  ``infos[agent]["alive"] = False``; its action is ignored. ``infos[agent]["arrived"]`` is true
  in the step a new agent entered the slot (the batched env's ``info["arrived"]``): from then on
  the name stands for another car, so per-agent bookkeeping (returns, memory) restarts there.
* when the batched env reports the episode done, every agent gets ``terminations`` or
  ``truncations`` true (whichever the env reported), the returned observations are the episode's
  last (``info["final_obs"]``), ``infos[agent]`` carries ``episode_success``, ``episode_length``
  and ``episode_return``, and ``env.agents`` becomes empty. The batched env has already reset
  itself (same-step autoreset); ``reset()`` resets it again with the given seed.
* every agent that is alive in the last observation needs an action: one left out of the dict
  raises ``ValueError`` naming it (a default action would be a silent "up" or "gas"). An
  absent agent's action may be left out (it is ignored).
* ``render()`` returns ``env.render(render_mode)`` (``"ansi"`` or ``"rgb_array"``).
"""
from __future__ import annotations

import functools

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from .base import MultiAgentVectorEnv


class ParallelEnvAdapter(ParallelEnv):
    """A PettingZoo ``ParallelEnv`` over a batched environment with ``num_envs == 1``.

    Args:
        env (MultiAgentVectorEnv): the batched environment (one copy).
        render_mode (str, optional): ``"ansi"`` or ``"rgb_array"``. (default: :obj:`"rgb_array"`)
    """

    def __init__(self, env: MultiAgentVectorEnv, render_mode: str | None = "rgb_array"):
        if getattr(env, "num_envs", None) != 1:
            raise ValueError(f"env: expected a batched env with num_envs == 1, got {getattr(env, 'num_envs', None)!r}")
        modes = list(getattr(env, "metadata", {}).get("render_modes", ["ansi", "rgb_array"]))
        if render_mode is not None and render_mode not in modes:
            raise ValueError(f"render_mode: expected one of {modes} or None, got {render_mode!r}")
        self.env = env
        self.render_mode = render_mode
        self.metadata = {"name": getattr(env, "name", "env"), "render_modes": modes, "is_parallelizable": True}
        self.possible_agents = [f"agent_{i}" for i in range(env.num_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._alive = np.zeros(env.num_agents, dtype=bool)  # of the last observation
        self._obs_space = env.single_observation_space
        self._act_space = env.single_action_space

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    def _split(self, obs: np.ndarray, alive: np.ndarray, arrived: np.ndarray | None = None):
        observations = {a: obs[0, i] for a, i in self._index.items()}
        new = np.zeros_like(alive) if arrived is None else arrived
        infos = {a: {"alive": bool(alive[0, i]), "arrived": bool(new[0, i])} for a, i in self._index.items()}
        return observations, infos

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._alive = np.asarray(info["alive"][0], dtype=bool).copy()
        return self._split(obs, info["alive"])

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(f"actions: unknown agent(s) {sorted(unknown)}; expected keys among {self.possible_agents}")
        missing = [a for a, i in self._index.items() if self._alive[i] and a not in actions]
        if missing:
            raise ValueError(f"actions: no action for alive agent(s) {missing}; expected one per "
                             f"agent in env.agents (absent agents may be left out)")
        batch = np.zeros((1, self.env.num_agents), dtype=np.int64)
        for agent, action in actions.items():
            batch[0, self._index[agent]] = int(action)
        obs, rewards, terminated, truncated, info = self.env.step(batch)
        self._alive = np.asarray(info["alive"][0], dtype=bool).copy()
        done = bool(info["episode_done"][0])
        if done:
            observations, infos = self._split(info["final_obs"], info["final_alive"])
            extra = {k: info[k][0].item() for k in ("episode_success", "episode_length", "episode_return")}
            for agent_info in infos.values():
                agent_info.update(extra)
        else:
            observations, infos = self._split(obs, info["alive"], info["arrived"])
        rew = {a: float(rewards[0, i]) for a, i in self._index.items()}
        term = {a: bool(terminated[0]) for a in self.possible_agents}
        trunc = {a: bool(truncated[0]) or (done and not bool(terminated[0])) for a in self.possible_agents}
        if done:
            self.agents = []
        return observations, rew, term, trunc, infos

    def render(self):
        if self.render_mode is None:
            return None
        return self.env.render(self.render_mode, index=0)

    def close(self):
        self.env.close()

    def state(self):
        raise NotImplementedError("no global state is defined for these environments")
