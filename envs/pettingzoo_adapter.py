"""Any PettingZoo ``ParallelEnv`` as a batched environment of ``magicgnn.envs`` (numpy only).

``from_pettingzoo(env_fn, num_envs)`` builds ``num_envs`` copies with ``env_fn()`` and steps them
one after another, so the trainer, ``magicgnn eval`` and the heatmaps run on MPE2, SISL pursuit
or an environment of your own. The mapping onto the batched contract (``magicgnn.envs.base``):

* **Slots.** Agent ``possible_agents[i]`` always sits in slot ``i``; ``max_agents`` adds empty
  slots after them (``N = max_agents or len(possible_agents)``). Every copy must list the same
  ``possible_agents``.
* **Observations** are flattened to float32 and written into ``[B, N, D]`` with
  ``D = max_i flatdim(observation_space(agent_i))``: a ``Box`` is reshaped to one row, other
  spaces go through ``gymnasium.spaces.flatten`` (``Discrete`` becomes one-hot). An agent whose
  observation is shorter than ``D`` (agents of different kinds, e.g. MPE's adversaries) fills the
  first ``flatdim`` entries and zeros after them; nothing marks the agent's kind, so add it to
  the observation if the shared policy must tell kinds apart.
* **Actions** must be ``Discrete`` with the same ``n`` for every agent (``num_actions = n``; a
  ``Discrete(n, start=s)`` gets ``s + a``). Anything else (``Box``, ``MultiDiscrete``, ...) is
  refused with a ``ValueError`` naming the agent and the space: the policies pick one of ``A``
  actions (for MPE2 build the env with ``continuous_actions=False``).
* **Alive and arrivals.** A slot is alive when its agent is in ``env.agents`` after the step;
  an agent that terminated, was truncated or has not appeared yet is absent: all-zero
  observation, its action ignored. An env may also mark an agent as present but inactive with
  ``infos[agent]["alive"] = False`` (``magicgnn.envs.make_parallel`` does that for cars outside
  the junction). ``info["arrived"]`` is true where a slot turns alive (a new agent appeared, or
  a name came back) and where the env reports ``infos[agent]["arrived"] = True`` (a new agent
  behind the same name); it is false in the copies whose episode finished in the step.
* **Rewards** ``[B, N]`` float32 from the ``rewards`` dict (missing agents: 0). The agent that
  leaves keeps its last reward in its slot, and since names never hand a slot over in the step
  they leave, the contract's "a leaving agent earns nothing in a handover step" holds.
* **Episodes.** A copy's episode ends when ``env.agents`` is empty after a step (PettingZoo's
  rule). ``terminated`` is true if any agent of the last step was terminated, ``truncated``
  otherwise (a time limit). The copy is reset inside the step (same-step autoreset) without a
  seed, so it continues its own random stream; ``final_obs`` / ``final_alive`` hold the
  observations of the last step.
* **Success.** ``episode_success`` is true where an agent's info of the last step holds a true
  ``"success"`` (or ``"episode_success"``, as ``make_parallel`` writes it). Envs that report no
  such flag (SISL pursuit, MPE2) always give false: read ``episode_return`` instead.
* **Seeds.** ``reset(seed=s)`` resets copy ``i`` with ``seed=s + i``; the first ``reset()``
  without a seed uses the ``seed`` given to ``from_pettingzoo`` the same way.
* **Rendering.** ``render("rgb_array", index=0)`` returns copy 0's frame when that copy renders
  ``rgb_array``: pass ``render_mode="rgb_array"`` (copy 0 is then built as
  ``env_fn(render_mode="rgb_array")``, the PettingZoo constructor argument), otherwise it raises
  ``NotImplementedError`` (``magicgnn eval`` then skips the GIF).

Why a Python loop over copies rather than PettingZoo's vector wrappers: a ``ParallelEnv`` is one
Python object per episode, so one step costs ``B`` calls whatever wraps them; the adapter adds
the dict-to-array packing (``benchmarks/bench_adapters.py`` measures it against the raw env).
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from gymnasium import spaces

from .._optional import MissingExtra, message
from .base import MultiAgentVectorEnv, check_actions, check_count, check_seed, episode_info

# top-level packages of PettingZoo environments whose install step the error can name
_KNOWN_PACKAGES = {"mpe2": "mpe2", "pygame": "pettingzoo-sisl", "scipy": "pettingzoo-sisl"}

_FLATTENABLE = (spaces.Box, spaces.Discrete, spaces.MultiBinary, spaces.MultiDiscrete,
                spaces.Tuple, spaces.Dict)


def _flattener(agent: str, space) -> tuple[int, Callable[[Any], np.ndarray]]:
    """``(flatdim, fn)``: ``fn(obs)`` is the agent's observation as a float32 row."""
    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape, dtype=np.int64)), (
            lambda o: np.asarray(o, dtype=np.float32).reshape(-1))
    if isinstance(space, _FLATTENABLE):
        return int(spaces.flatdim(space)), (
            lambda o: np.asarray(spaces.flatten(space, o), dtype=np.float32).reshape(-1))
    raise ValueError(f"observation_space({agent!r}): expected a Box, Discrete, MultiBinary, "
                     f"MultiDiscrete, Tuple or Dict space (flattened to float32), got {space!r}")


def _discrete(agent: str, space) -> spaces.Discrete:
    if not isinstance(space, spaces.Discrete):
        raise ValueError(f"action_space({agent!r}): expected gymnasium.spaces.Discrete, got "
                         f"{space!r}; magicgnn's policies pick one of A discrete actions "
                         f"(build the env with discrete actions, e.g. MPE2's "
                         f"continuous_actions=False)")
    return space


class PettingZooVectorEnv(MultiAgentVectorEnv):
    """``num_envs`` copies of a PettingZoo ``ParallelEnv`` under the batched contract (see the
    module docstring for the mapping).

    Args:
        env_fn (callable): ``env_fn()`` returns a new ``ParallelEnv``.
        num_envs (int): copies stepped together (B).
        seed (int, optional): copy ``i`` is reset with ``seed + i`` at the first ``reset()``.
            (default: :obj:`None`: unseeded)
        max_agents (int, optional): agent slots N, at least ``len(possible_agents)``; the extra
            slots stay empty. (default: :obj:`None`: ``len(possible_agents)``)
        render_mode (str, optional): ``"rgb_array"`` builds copy 0 as
            ``env_fn(render_mode="rgb_array")`` so that ``render()`` works. (default: :obj:`None`)
        name (str, optional): the env's name in logs (default: its ``metadata["name"]``).
    """

    def __init__(self, env_fn: Callable[..., Any], num_envs: int, seed: int | None = None,
                 max_agents: int | None = None, render_mode: str | None = None,
                 name: str | None = None):
        if not callable(env_fn):
            raise ValueError(f"env_fn: expected a callable returning a PettingZoo ParallelEnv, "
                             f"got {env_fn!r}")
        self.num_envs = check_count("num_envs", num_envs)
        self._pending_seed = check_seed(seed)
        if render_mode not in (None, "rgb_array", "ansi"):
            raise ValueError(f"render_mode: expected None, 'rgb_array' or 'ansi', got {render_mode!r}")
        self.envs: list = []
        try:
            for i in range(self.num_envs):
                self.envs.append(env_fn(render_mode=render_mode) if i == 0 and render_mode else env_fn())
            self._describe(max_agents)
        except BaseException:
            self.close()
            raise
        meta = getattr(self.envs[0], "metadata", None) or {}
        self.name = name or str(meta.get("name", type(self.envs[0]).__name__))
        self.metadata = {"render_modes": [render_mode] if render_mode else [], "name": self.name}
        B, N = self.num_envs, self.num_agents
        self._alive = np.zeros((B, N), dtype=bool)  # of the last returned observation
        self._t = np.zeros(B, dtype=np.int64)
        self._return = np.zeros(B, dtype=np.float64)
        self._started = False

    # ------------------------------------------------------------------ set-up
    def _describe(self, max_agents: int | None) -> None:
        first = self.envs[0]
        for attr in ("possible_agents", "reset", "step", "observation_space", "action_space"):
            if not hasattr(first, attr):
                raise ValueError(f"env_fn: expected a PettingZoo ParallelEnv (with {attr}), got "
                                 f"{type(first).__name__}")
        agents = list(first.possible_agents)
        if not agents:
            raise ValueError("env_fn: the env lists no possible_agents")
        for i, env in enumerate(self.envs[1:], start=1):
            if list(env.possible_agents) != agents:
                raise ValueError(f"env_fn: copy {i} lists possible_agents {list(env.possible_agents)}, "
                                 f"copy 0 {agents}; every copy must have the same agents")
        if max_agents is not None:
            max_agents = check_count("max_agents", max_agents)
            if max_agents < len(agents):
                raise ValueError(f"max_agents: expected at least len(possible_agents) = "
                                 f"{len(agents)}, got {max_agents}")
        acts = {a: _discrete(a, first.action_space(a)) for a in agents}
        sizes = {int(s.n) for s in acts.values()}
        if len(sizes) != 1:
            raise ValueError("action_space: expected the same Discrete(n) for every agent, got "
                             + ", ".join(f"{a}: {s!r}" for a, s in acts.items()))
        flat = {a: _flattener(a, first.observation_space(a)) for a in agents}
        self.agent_names: tuple[str, ...] = tuple(agents)
        self._slot = {a: i for i, a in enumerate(agents)}
        self._start = {a: int(s.start) for a, s in acts.items()}
        self._flatdim = {a: d for a, (d, _) in flat.items()}
        self._flatten = {a: f for a, (_, f) in flat.items()}
        self.num_agents = max_agents or len(agents)
        self.obs_dim = max(self._flatdim.values())
        self.num_actions = sizes.pop()
        if self.obs_dim < 1:
            raise ValueError("observation_space: every agent's observation is empty (flatdim 0)")

    # ------------------------------------------------------------------ packing
    def _write(self, b: int, observations: dict, infos: dict, obs: np.ndarray, alive: np.ndarray,
               present: Sequence[str]) -> None:
        """Observation rows and alive flags of copy ``b`` for the agents ``present``."""
        for agent in present:
            slot = self._slot.get(agent)
            if slot is None:
                raise ValueError(f"{self.name}: agent {agent!r} is not in possible_agents "
                                 f"{list(self.agent_names)}")
            if agent not in observations:
                raise ValueError(f"{self.name}: copy {b} lists agent {agent!r} in env.agents but "
                                 f"returned no observation for it")
            if infos.get(agent, {}).get("alive", True) is False:
                continue  # present but inactive: absent for the policy
            obs[b, slot, : self._flatdim[agent]] = self._flatten[agent](observations[agent])
            alive[b, slot] = True

    def _acting(self, b: int, agents, row: np.ndarray) -> dict:
        """The action dict of copy ``b``: one entry per agent in ``env.agents``."""
        try:
            return {a: self._start[a] + int(row[self._slot[a]]) for a in agents}
        except KeyError as err:
            raise ValueError(f"{self.name}: copy {b} lists agent {err.args[0]!r}, which is not in "
                             f"possible_agents {list(self.agent_names)}") from None

    def _reset_copy(self, b: int, seed: int | None, obs: np.ndarray, alive: np.ndarray) -> None:
        env = self.envs[b]
        observations, infos = env.reset(seed=seed)
        if not env.agents:
            raise ValueError(f"{self.name}: copy {b} has no agents after reset()")
        self._write(b, observations, infos or {}, obs, alive, list(env.agents))
        self._t[b], self._return[b] = 0, 0.0

    # ------------------------------------------------------------------ contract
    def reset(self, seed: int | None = None):
        seed = check_seed(seed)
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        B, N, D = self.num_envs, self.num_agents, self.obs_dim
        obs = np.zeros((B, N, D), dtype=np.float32)
        alive = np.zeros((B, N), dtype=bool)
        for b in range(B):
            self._reset_copy(b, None if seed is None else seed + b, obs, alive)
        self._alive = alive.copy()
        self._started = True
        return obs, {"alive": alive}

    def step(self, actions):
        actions = check_actions(actions, self.num_envs, self.num_agents, self.num_actions)
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.step() before reset()")
        B, N, D = self.num_envs, self.num_agents, self.obs_dim
        obs = np.zeros((B, N, D), dtype=np.float32)
        alive = np.zeros((B, N), dtype=bool)
        rewards = np.zeros((B, N), dtype=np.float32)
        arrived = np.zeros((B, N), dtype=bool)
        terminated = np.zeros(B, dtype=bool)
        truncated = np.zeros(B, dtype=bool)
        success = np.zeros(B, dtype=bool)
        finished = []  # (copy, its last observations and infos)
        for b, env in enumerate(self.envs):
            observations, rew, term, trunc, infos = env.step(self._acting(b, env.agents, actions[b]))
            infos = infos or {}
            for agent, r in rew.items():
                if agent in self._slot:
                    rewards[b, self._slot[agent]] = r
            self._t[b] += 1
            self._return[b] += float(rewards[b].sum(dtype=np.float64))
            if env.agents:
                self._write(b, observations, infos, obs, alive, list(env.agents))
                new = alive[b] & ~self._alive[b]
                for agent, info in infos.items():
                    slot = self._slot.get(agent)
                    if slot is not None and alive[b, slot] and info.get("arrived", False):
                        new[slot] = True
                arrived[b] = new
                continue
            # copy b's episode ended (no agent left): any termination makes it "terminated"
            finished.append((b, observations, infos))
            terminated[b] = any(bool(v) for v in term.values())
            truncated[b] = not terminated[b]
            success[b] = any(bool(info.get("success", info.get("episode_success", False)))
                             for info in infos.values())
        done = terminated | truncated
        if finished:
            # final_* = obs / alive where not done; the last observations where done
            final_obs, final_alive = obs.copy(), alive.copy()
            for b, observations, infos in finished:
                self._write(b, observations, infos, final_obs, final_alive,
                            [a for a in observations if a in self._slot])
            lengths, returns = self._t.copy(), self._return.copy()
            for b, _, _ in finished:  # same-step autoreset, continuing each copy's RNG
                self._reset_copy(b, None, obs, alive)
        else:
            final_obs, final_alive = obs, alive
            lengths, returns = self._t, self._return
        self._alive = alive.copy()  # (the caller may write into the returned mask)
        info = {"alive": alive, "arrived": arrived,
                **episode_info(final_obs, final_alive, done, success, lengths, returns)}
        return obs, rewards, terminated, truncated, info

    def render(self, mode: str = "rgb_array", index: int = 0):
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected 0 <= index < {self.num_envs}, got {index}")
        env = self.envs[index]
        if getattr(env, "render_mode", None) != mode:
            raise NotImplementedError(
                f"render: copy {index} of {self.name} renders {getattr(env, 'render_mode', None)!r}, "
                f"not {mode!r}; build the adapter with render_mode={mode!r} (copy 0 only)")
        frame = env.render()
        return np.asarray(frame, dtype=np.uint8) if mode == "rgb_array" else frame

    def close(self) -> None:
        for env in getattr(self, "envs", []):
            try:
                env.close()
            except Exception:  # a copy half-built by a failing env_fn must not hide its error
                pass
        self.envs = []


def from_pettingzoo(env_fn: Callable[..., Any], num_envs: int, seed: int | None = None,
                    max_agents: int | None = None, render_mode: str | None = None,
                    name: str | None = None) -> PettingZooVectorEnv:
    """``num_envs`` copies of the PettingZoo ``ParallelEnv`` ``env_fn()`` as a batched env
    (see :class:`PettingZooVectorEnv` and the module docstring), e.g.
    ``from_pettingzoo(pursuit_v6.parallel_env, num_envs=16, seed=0)``."""
    return PettingZooVectorEnv(env_fn, num_envs, seed=seed, max_agents=max_agents,
                               render_mode=render_mode, name=name)


def make_pettingzoo(module: str, num_envs: int = 1, seed: int | None = None,
                    max_agents: int | None = None, **options) -> PettingZooVectorEnv:
    """``magicgnn.envs.make("pettingzoo:MODULE", ...)``: the copies are
    ``MODULE.parallel_env(**options)``, e.g. ``module="pettingzoo.sisl.pursuit_v6"`` with
    ``options={"max_cycles": 100}``; ``max_agents`` is the adapter's own option.

    Copy 0 renders ``rgb_array`` when the env offers that mode (its ``metadata["render_modes"]``)
    and ``options`` set no ``render_mode``, so that ``magicgnn eval`` writes a GIF. An unknown
    module, a module without ``parallel_env`` and an option the env rejects raise a one-line
    ``ValueError`` (the command line prints it).
    """
    import importlib

    where = f"pettingzoo:{module}"
    if not module:
        raise ValueError("pettingzoo: expected pettingzoo:MODULE, e.g. pettingzoo:pettingzoo.sisl.pursuit_v6")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        top = (err.name or "").split(".")[0]
        if top in _KNOWN_PACKAGES:  # a package we know the install step of: name it
            raise MissingExtra(message(where, top, _KNOWN_PACKAGES[top])) from err
        if err.name and (module == err.name or module.startswith(err.name + ".")):
            raise ValueError(f"{where}: no module {module!r}") from err
        raise ValueError(f"{where}: importing {module!r} needs {err.name!r}, which is not "
                         f"installed (SISL pursuit: pip install 'magicgnn[pettingzoo-sisl]')") from err
    parallel_env = getattr(mod, "parallel_env", None)
    if not callable(parallel_env):
        raise ValueError(f"{where}: module {module!r} has no parallel_env(**options) function "
                         f"(expected a PettingZoo environment module)")
    try:
        probe = parallel_env(**options)
    except TypeError as err:
        if "argument" not in str(err):
            raise
        raise ValueError(f"{where}: option(s) {sorted(options)} rejected by "
                         f"{module}.parallel_env: {err}") from err
    modes = list((getattr(probe, "metadata", None) or {}).get("render_modes", []))
    probe.close()
    render = "rgb_array" if "rgb_array" in modes and "render_mode" not in options else None

    def env_fn(**extra):
        return parallel_env(**options, **extra)

    return PettingZooVectorEnv(env_fn, num_envs, seed=seed, max_agents=max_agents,
                               render_mode=render, name=module.rsplit(".", 1)[-1])
