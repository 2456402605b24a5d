"""VMAS scenarios with discrete actions as batched envs of ``magicgnn`` (torch tensors).

``from_vmas("balance", num_envs=64, seed=0, device="cpu")`` builds one VMAS ``Environment`` of
``num_envs`` worlds (VMAS simulates them as one batch of tensors) with
``continuous_actions=False`` and maps it onto the batched contract (``magicgnn.envs.base``):

* ``num_agents`` = the scenario's policy agents (fixed: ``alive`` is all true, ``arrived`` all
  false), ``num_actions`` = the size of their ``Discrete`` action space (VMAS enumerates the
  product of each agent's discrete action choices, 9 for ``balance``), ``obs_dim`` = the largest
  flattened observation (shorter ones are zero-padded at the end; a dict observation is its
  values flattened and joined in key order).
* ``step(actions [B, N])`` takes a torch tensor (on any device) or a numpy array of ints and
  returns observations ``[B, N, D]`` float32 and rewards ``[B, N]`` float32 (each agent's own
  VMAS reward) as **torch tensors on the VMAS device**, ``alive`` / ``final_obs`` /
  ``final_alive`` likewise. The per-env flags stay numpy on the host: ``terminated``,
  ``truncated`` ``[B]`` and ``arrived`` ``[B, N]``, and the ``episode_*`` entries. Why this
  split: the autoreset has to know on the host which worlds finished (one device-to-host copy
  of ``B`` bools per step), while the ``[B, N, D]`` observations, the large part, never leave
  the device: ``magicgnn.rl.rollout.Collector`` takes a tensor as it is (``torch_native``), so a
  policy on the same device trains with no copy at all. ``output="numpy"`` converts everything
  to numpy instead (for numpy-only tools and ``magicgnn.envs.conformance``).
* ``info["positions"]`` (in the info of ``reset()`` and of every ``step()``): the policy agents'
  ``state.pos`` (its first two dimensions, VMAS's world coordinates), a float32 numpy array
  ``[B, N, 2]`` on the host whatever ``output`` is (a small array, for graph building and
  plots), that of the returned observation (in a world reset in the step, its new episode's
  start). On the step path it shares the one device-to-host copy of the done flags (one sync per
  step, as before); a step in which some world finished copies the reset worlds' positions again.
* Episodes end when the scenario's ``done()`` is true (``terminated``) or after ``max_steps``
  steps (``truncated``; VMAS scenarios have no horizon of their own, so the default is 100, as
  in VMAS's benchmarks). Finished worlds are reset inside the step (same-step autoreset,
  ``Environment.reset_at``), ``final_obs`` holds their last observation.
* ``episode_success``: VMAS reports no success. With ``success="terminated"`` an episode that
  the scenario ended before ``max_steps`` counts as a success (right for ``navigation``, where
  ``done()`` means every agent is on its goal, wrong for ``balance``, whose ``done()`` is also
  true when the package falls); by default (``None``) it is always false: read
  ``episode_return``.
* Seeds: ``seed`` seeds the adapter's random state at construction, ``reset(seed=s)`` re-seeds
  it. VMAS keeps one random state (torch CPU, numpy, ``random``) for all its environments of a
  process, swapped with the global generators around each of its calls; the adapter swaps its
  own state into that slot around each call, so two adapters (a training and a test env) draw
  independent, reproducible streams and the caller's generators are not consumed. On a CUDA
  device VMAS draws from (and its seeding resets) the global CUDA generator, which no swap
  covers.

Scenario options (``n_agents=4``, ...) are passed to the scenario; a name the scenario does not
read is refused (the names are taken from its ``make_world``, where VMAS scenarios read them
with ``kwargs.pop`` / ``kwargs.get``; VMAS itself ignores unknown names silently).
"""
from __future__ import annotations

import ast
import contextlib
import importlib
import inspect
import textwrap
import warnings
from typing import Any, Optional

import numpy as np
import torch

from magicgnn.envs.base import MultiAgentVectorEnv, check_actions, check_count, check_seed, episode_info

_OUTPUTS = ("torch", "numpy")
_SUCCESS = (None, "terminated")
# options of the adapter itself (the rest go to the scenario)
ADAPTER_OPTIONS = ("device", "max_steps", "output", "success")


def _import_vmas():
    try:
        import vmas
    except ModuleNotFoundError as err:
        raise ValueError("vmas: the VMAS simulator is not installed (pip install 'magicgnn[vmas]')") from err
    return vmas


def scenario_names() -> list[str]:
    """Names ``from_vmas`` accepts as strings (VMAS's scenarios, its MPE ports and debug ones)."""
    vmas = _import_vmas()
    return sorted({*getattr(vmas, "scenarios", ()), *getattr(vmas, "mpe_scenarios", ()),
                   *getattr(vmas, "debug_scenarios", ())})


def _load_scenario(scenario):
    """A ``BaseScenario`` instance from a name, a ``BaseScenario`` subclass or an instance."""
    _import_vmas()
    from vmas.simulator.scenario import BaseScenario

    if isinstance(scenario, BaseScenario):
        return scenario
    if isinstance(scenario, type) and issubclass(scenario, BaseScenario):
        return scenario()
    if not isinstance(scenario, str) or not scenario:
        raise ValueError(f"scenario: expected a VMAS scenario name or BaseScenario, got {scenario!r}")
    name = scenario[:-3] if scenario.endswith(".py") else scenario
    names = scenario_names()
    if name not in names:
        raise ValueError(f"vmas:{name}: unknown scenario; expected one of {names}")
    # (vmas.scenarios is a list of names; the package of that name holds load())
    return importlib.import_module("vmas.scenarios").load(name + ".py").Scenario()


def scenario_options(scenario) -> Optional[set]:
    """The option names a scenario's ``make_world(batch_dim, device, **kwargs)`` reads, from its
    source (``kwargs.pop("name", ...)``, ``kwargs.get("name")``, ``kwargs["name"]``), or
    ``None`` where that cannot be told (no source, ``**kwargs`` passed on, a computed name)."""
    try:
        source = textwrap.dedent(inspect.getsource(type(scenario).make_world))
    except (OSError, TypeError):
        return None
    fn = ast.parse(source).body[0]
    if not isinstance(fn, ast.FunctionDef) or fn.args.kwarg is None:
        return None
    kw = fn.args.kwarg.arg
    names: set = set()

    def literal(node):
        return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None

    for node in ast.walk(fn):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == kw
                    and f.attr in ("pop", "get", "setdefault")):
                key = literal(node.args[0]) if node.args else None
                if key is None:
                    return None
                names.add(key)
            if any(k.arg is None and isinstance(k.value, ast.Name) and k.value.id == kw
                   for k in node.keywords):
                return None  # **kwargs handed on: read elsewhere
        elif isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == kw:
            key = literal(node.slice)
            if key is None:
                return None
            names.add(key)
    return names


def _flat_obs(obs) -> torch.Tensor:
    """One agent's VMAS observation ([B, ...] tensor, or a dict of them) as [B, d] float32."""
    if isinstance(obs, torch.Tensor):
        return obs.reshape(obs.shape[0], -1).to(torch.float32)
    if isinstance(obs, dict):
        return torch.cat([_flat_obs(v) for v in obs.values()], dim=-1)
    raise ValueError(f"vmas: expected an agent observation tensor or dict of tensors, got {type(obs).__name__}")


def _check_adapter_options(output: str, success: Optional[str], scenario_kwargs: dict) -> None:
    """The adapter's own options, and no VMAS option that the adapter sets itself (a given
    ``continuous_actions=False`` is dropped from ``scenario_kwargs``)."""
    if output not in _OUTPUTS:
        raise ValueError(f"output: expected one of {_OUTPUTS}, got {output!r}")
    if success not in _SUCCESS:
        raise ValueError(f"success: expected one of {_SUCCESS}, got {success!r}")
    if scenario_kwargs.pop("continuous_actions", False):
        raise ValueError("continuous_actions: expected False; magicgnn's policies pick one of A "
                         "discrete actions, so from_vmas builds VMAS with continuous_actions=False")
    for flag in ("multidiscrete_actions", "dict_spaces", "terminated_truncated", "wrapper"):
        if flag in scenario_kwargs:
            raise ValueError(f"{flag}: set by from_vmas itself (Discrete actions, tuple spaces, "
                             f"terminated and truncated flags); leave it out")


class VmasVectorEnv(MultiAgentVectorEnv):
    """A VMAS ``Environment`` under the batched contract; see the module docstring.

    Args:
        scenario: a scenario name (``scenario_names()``), a ``BaseScenario`` subclass or instance.
        num_envs (int): worlds simulated together (B).
        seed (int, optional): seed of VMAS's random state. (default: :obj:`None`)
        device: torch device of the simulation and of the returned tensors. (default: ``"cpu"``)
        max_steps (int, optional): episode horizon (``truncated``); ``None``: only the
            scenario's ``done()`` ends an episode. (default: :obj:`100`)
        output (str): ``"torch"`` (tensors on ``device``) or ``"numpy"``. (default: ``"torch"``)
        success (str, optional): ``None`` or ``"terminated"`` (see the module docstring).
        **scenario_kwargs: the scenario's options.
    """

    def __init__(self, scenario, num_envs: int, seed: Optional[int] = None, device="cpu",
                 max_steps: Optional[int] = 100, output: str = "torch",
                 success: Optional[str] = None, **scenario_kwargs):
        self.num_envs = check_count("num_envs", num_envs)
        seed = check_seed(seed)
        if max_steps is not None:
            max_steps = check_count("max_steps", max_steps)
        _check_adapter_options(output, success, scenario_kwargs)
        vmas = _import_vmas()
        scen = _load_scenario(scenario)
        label = scenario if isinstance(scenario, str) else type(scen).__name__
        known = scenario_options(scen)
        if known is not None:
            unknown = sorted(set(scenario_kwargs) - known)
            if unknown:
                raise ValueError(f"vmas:{label}: unknown option(s) {unknown}; the scenario reads "
                                 f"{sorted(known)}, the adapter {list(ADAPTER_OPTIONS)}")
        self.device = torch.device(device)
        from vmas.simulator.environment import Environment

        self._shared_rng = getattr(Environment, "vmas_random_state", None)
        self._rng = list(self._shared_rng) if self._shared_rng is not None else None
        if seed is None and self._rng is not None:  # own state: unseeded adapters must differ
            seed = int(np.random.SeedSequence().generate_state(1)[0] >> 1)
        with warnings.catch_warnings(record=True) as caught, self._own_rng():
            warnings.simplefilter("always")
            self._env = vmas.make_env(scen, num_envs=self.num_envs, device=self.device,
                                      continuous_actions=False, max_steps=max_steps, seed=seed,
                                      terminated_truncated=True, **scenario_kwargs)
        for w in caught:
            if "not used by the scenario" in str(w.message):
                raise ValueError(f"vmas:{label}: {w.message}")
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        self.name = f"vmas:{label}"
        self.max_steps, self.output, self.success = max_steps, output, success
        self.torch_native = output == "torch"
        agents = self._env.agents
        self.num_actions = self._discrete_actions()
        self.agent_names = tuple(a.name for a in agents)
        self.num_agents = len(agents)
        first = self._observe()
        self.obs_dim = int(first.shape[-1])
        self.metadata = {"render_modes": ["rgb_array"], "name": self.name}
        B, N = self.num_envs, self.num_agents
        self._t = np.zeros(B, dtype=np.int64)
        self._return = torch.zeros(B, dtype=torch.float32, device=self.device)
        self._no_arrivals = np.zeros((B, N), dtype=bool)

    # ------------------------------------------------------------------ helpers
    def _discrete_actions(self) -> int:
        """The ``n`` of the agents' ``Discrete(n)`` action spaces (the same for all, from 0)."""
        agents = self._env.agents
        acts = list(self._env.action_space.spaces)
        for agent, space in zip(agents, acts):
            # VMAS builds its spaces with gym, not gymnasium: check the kind by name
            if type(space).__name__ != "Discrete" or getattr(space, "start", 0) != 0:
                raise ValueError(f"action_space({agent.name!r}): expected a Discrete space, got {space!r}")
        sizes = {int(s.n) for s in acts}
        if len(sizes) != 1:
            raise ValueError("action_space: expected the same Discrete(n) for every agent, got "
                             + ", ".join(f"{a.name}: {s!r}" for a, s in zip(agents, acts)))
        return sizes.pop()

    @contextlib.contextmanager
    def _own_rng(self):
        """This adapter's random state in VMAS's process-wide slot for the duration of a call
        (VMAS's own ``local_seed`` then swaps it with the global generators)."""
        shared = self._shared_rng
        if shared is None:  # a VMAS without the slot: its shared stream, as it is
            yield
            return
        saved = list(shared)
        shared[:] = self._rng
        try:
            yield
        finally:
            self._rng = list(shared)
            shared[:] = saved

    def _stack(self, per_agent) -> torch.Tensor:
        """Agent observations (a list) as [B, N, D] float32, shorter ones zero-padded."""
        rows = [_flat_obs(o) for o in per_agent]
        widths = {r.shape[-1] for r in rows}
        if len(widths) == 1:
            return torch.stack(rows, dim=1)
        D = getattr(self, "obs_dim", max(widths))
        out = torch.zeros(self.num_envs, len(rows), D, dtype=torch.float32, device=self.device)
        for i, r in enumerate(rows):
            out[:, i, : r.shape[-1]] = r
        return out

    def _observe(self) -> torch.Tensor:
        with self._own_rng():
            obs = self._env.get_from_scenario(get_observations=True, get_rewards=False,
                                              get_infos=False, get_dones=False)
        return self._stack(obs[0])  # ([per-agent observations],)

    def _positions(self) -> torch.Tensor:
        """The policy agents' ``state.pos[:, :2]`` as [B, N, 2] float32 on the VMAS device (a new
        tensor: ``torch.stack`` copies, so no caller aliases VMAS's state)."""
        return torch.stack([a.state.pos[:, :2] for a in self._env.agents], dim=1).to(torch.float32)

    def _out(self, x: torch.Tensor):
        return x.cpu().numpy() if self.output == "numpy" else x

    def _actions(self, actions) -> torch.Tensor:
        B, N, A = self.num_envs, self.num_agents, self.num_actions
        if not isinstance(actions, torch.Tensor):
            return torch.as_tensor(check_actions(actions, B, N, A), device=self.device)
        if tuple(actions.shape) != (B, N):
            raise ValueError(f"actions: expected shape (num_envs, num_agents) = ({B}, {N}), got "
                             f"{tuple(actions.shape)}")
        if actions.dtype.is_floating_point or actions.dtype.is_complex or actions.dtype == torch.bool:
            raise ValueError(f"actions: expected an integer dtype, got {actions.dtype}")
        low, high = (int(v) for v in torch.aminmax(actions))  # (one device sync)
        if low < 0 or high >= A:
            raise ValueError(f"actions: expected values in [0, {A - 1}], got range [{low}, {high}]")
        return actions.to(device=self.device, dtype=torch.long)

    # ------------------------------------------------------------------ contract
    def reset(self, seed: Optional[int] = None):
        seed = check_seed(seed)
        with self._own_rng():
            self._env.reset(seed=seed, return_observations=False)
        obs = self._observe()
        self._t[:] = 0
        self._return.zero_()
        alive = torch.ones(self.num_envs, self.num_agents, dtype=torch.bool, device=self.device)
        return self._out(obs), {"alive": self._out(alive), "positions": self._positions().cpu().numpy()}

    def step(self, actions):
        act = self._actions(actions)
        with self._own_rng():
            obs_l, rew_l, term, trunc, _ = self._env.step([act[:, i:i + 1] for i in range(self.num_agents)])
        obs = self._stack(obs_l)
        rewards = torch.stack(rew_l, dim=1).to(torch.float32)
        # the done flags and the positions [B, 2 + 2N] in one copy to the host (one sync)
        B, N = self.num_envs, self.num_agents
        host = torch.cat([torch.stack([term, trunc], dim=1).to(torch.float32),
                          self._positions().reshape(B, 2 * N)], dim=1).cpu().numpy()
        term_np, trunc_np = host[:, 0] > 0.5, host[:, 1] > 0.5
        positions = np.ascontiguousarray(host[:, 2:]).reshape(B, N, 2)
        trunc_np = trunc_np & ~term_np  # a world that ends at the horizon by done() terminated
        done = term_np | trunc_np
        self._t += 1
        self._return += rewards.sum(dim=1)
        alive = torch.ones(self.num_envs, self.num_agents, dtype=torch.bool, device=self.device)
        lengths = np.where(done, self._t, 0).astype(np.int64)
        returns = np.zeros(self.num_envs, dtype=np.float32)
        final_obs = obs
        if done.any():
            rows = np.flatnonzero(done)
            returns[rows] = self._return[torch.as_tensor(rows, device=self.device)].cpu().numpy()
            final_obs = obs.clone()
            with self._own_rng():
                for b in rows.tolist():
                    self._env.reset_at(b, return_observations=False)
            obs = self._observe()  # the reset worlds' first observation, the others unchanged
            positions[rows] = self._positions()[torch.as_tensor(rows, device=self.device)].cpu().numpy()
            self._t[rows] = 0
            self._return[torch.as_tensor(rows, device=self.device)] = 0.0
        success = done & term_np if self.success == "terminated" else np.zeros(self.num_envs, dtype=bool)
        info = {"alive": self._out(alive), "arrived": self._no_arrivals.copy(), "positions": positions,
                **episode_info(self._out(final_obs), self._out(alive), done, success, lengths, returns)}
        return self._out(obs), self._out(rewards), term_np, trunc_np, info

    def render(self, mode: str = "rgb_array", index: int = 0):
        if mode != "rgb_array":
            raise NotImplementedError(f"render: VMAS renders 'rgb_array' only, got {mode!r}")
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected 0 <= index < {self.num_envs}, got {index}")
        try:
            with self._own_rng():
                frame = self._env.render(mode="rgb_array", env_index=index)
        except Exception as err:  # pyglet needs OpenGL (a display or EGL): absent on servers
            raise NotImplementedError(f"render: VMAS could not render here ({type(err).__name__}: "
                                      f"{err}); it needs OpenGL, e.g. under Xvfb") from err
        return np.asarray(frame, dtype=np.uint8)

    def close(self) -> None:
        env = getattr(self, "_env", None)
        viewer = getattr(env, "viewer", None)
        if viewer is not None:
            viewer.close()
        self._env = None


def from_vmas(scenario, num_envs: int, seed: Optional[int] = None, device="cpu",
              **scenario_kwargs) -> VmasVectorEnv:
    """A VMAS scenario as a batched env (see :class:`VmasVectorEnv`): ``scenario_kwargs`` are the
    scenario's options and the adapter's ``max_steps`` (default 100), ``output`` (``"torch"``)
    and ``success`` (``None``)."""
    return VmasVectorEnv(scenario, num_envs, seed=seed, device=device, **scenario_kwargs)


def make_vmas(scenario: str, num_envs: int = 1, seed: Optional[int] = None, **options) -> VmasVectorEnv:
    """``magicgnn.envs.make("vmas:SCENARIO", ...)`` (``options`` as in :func:`from_vmas`)."""
    if not scenario:
        raise ValueError("vmas: expected vmas:SCENARIO, e.g. vmas:balance")
    return from_vmas(scenario, num_envs, seed=seed, **options)
