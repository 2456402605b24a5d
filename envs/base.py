"""The batched multi-agent environment contract shared by every simulator in ``magicgnn.envs``.

One implementation per environment serves both interfaces: the batched form below (B
environments stepped as numpy array operations) and the PettingZoo ``ParallelEnv`` form, which
wraps a batch of one (``magicgnn.envs.parallel``).

Contract (gymnasium 1.x vector conventions where they fit):

* attributes ``num_envs`` (B), ``num_agents`` (N, the fixed number of agent slots), ``obs_dim``
  (D), ``num_actions`` (A), ``single_observation_space`` (``Box(D)``) and
  ``single_action_space`` (``Discrete(A)``), both per agent.
* ``reset(seed=None) -> (obs [B, N, D] float32, info)``.
* ``step(actions [B, N] int) -> (obs, rewards [B, N] float32, terminated [B] bool,
  truncated [B] bool, info)``.
* Autoreset is *same-step* (gymnasium's ``AutoresetMode.SAME_STEP``): an environment that
  finishes in a step is reset inside that step, so the returned ``obs`` row is the first
  observation of its next episode; the last observation of the finished episode is in
  ``info["final_obs"]``.
* ``info`` always holds:

  - ``"alive"`` bool [B, N]: agents present in the returned observation (they act next step).
    Absent agents (for example cars outside the junction) have all-zero observations, and their
    actions are ignored.
  - ``"final_obs"`` float32 [B, N, D] and ``"final_alive"`` bool [B, N]: the observation and mask
    at the end of each finished episode (equal to ``obs``/``alive`` where not finished).
  - ``"arrived"`` bool [B, N]: slots that hold a *new* agent in the returned observation, one
    that entered during this step, either into a slot that was empty or into a slot whose
    previous agent left in this same step (a handover: ``alive`` stays true, so the mask alone
    cannot show it). Always a subset of ``"alive"``, and false in the rows that finished in the
    step (their reset starts a new episode, which ``terminated | truncated`` already marks).
    Where it is true the step's reward in that slot is the new agent's entry reward: an agent
    that leaves earns nothing in the step it leaves, so the trainer credits that reward to no
    one (an env whose leaving agents do earn a last reward must not hand their slot over in the
    same step). Envs whose agents never change (Predator-Prey, soccer) report all false. The
    trainer cuts returns, advantages and value bootstrapping at an arrival and restarts the
    slot's recurrent state from ``policy.initial_state``, so an agent is credited with its own
    rewards only (``docs/training.md``, "Credit per agent").
  - ``"episode_done"`` bool [B], and for the rows where it is true: ``"episode_success"`` bool [B],
    ``"episode_length"`` int64 [B] (steps taken), ``"episode_return"`` float32 [B] (rewards
    summed over steps and agents). Other rows hold 0.

* ``info`` may also hold (every built-in env and ``from_vmas`` do; ``from_pettingzoo`` does not;
  ``magicgnn.envs.conformance`` checks it wherever ``reset()`` reports it):

  - ``"positions"`` float32 [B, N, 2]: each agent slot's position, in the info of ``reset()``
    *and* of every ``step()``, in the env's own coordinates (its module docstring names them:
    grid cells ``(row, col)`` in Predator-Prey and Traffic Junction, metres in the highway
    junction, pitch units in soccer, world coordinates in VMAS). Defined as ``"alive"`` is: the
    positions of the returned observation, so in a row that finished in the step those of its
    next episode (the finished episode's last positions are not reported). An absent agent's
    entry is finite but means nothing (0 in the built-in envs): exclude it through ``"alive"``.
    A new array each call, never a view of the env's state; numpy also in torch-native envs.

Optional, for torch-native simulators (``magicgnn.integrations.vmas``): an env with the attribute
``torch_native = True`` also takes the actions as a torch tensor, and its ``obs``, ``rewards``,
``"alive"``, ``"final_obs"`` and ``"final_alive"`` may be torch tensors of the shapes and dtypes
above, on the env's device; ``terminated``, ``truncated``, ``"arrived"``, ``"positions"`` and the
``"episode_*"`` entries stay numpy. The trainer's collector uses such tensors as they are (no copy
through the host); ``magicgnn.envs.conformance`` checks the numpy form.

Settings are a frozen dataclass per environment; ``configure(ConfigCls, overrides)`` builds one
and rejects unknown fields with a ``ValueError`` naming them.
"""
from __future__ import annotations

import dataclasses
import functools
import numbers
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np
from gymnasium import spaces

from .._checks import positive_int

if TYPE_CHECKING:  # pragma: no cover
    from .array_pool import ArrayPool


def configure(config_cls: type, overrides: Mapping[str, Any] | None = None, base: Any = None):
    """Return ``config_cls`` (or ``base``, an instance of it) with ``overrides`` applied.

    Unknown field names raise ``ValueError`` (a misspelled key must never pass silently)."""
    overrides = dict(overrides or {})
    names = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(
            f"unknown {config_cls.__name__} field(s) {unknown}; expected some of {sorted(names)}"
        )
    if base is None:
        return config_cls(**overrides)
    return dataclasses.replace(base, **overrides)


def check_count(name: str, value: Any) -> int:
    """A count such as ``num_envs``: a positive whole number (``int`` or a numpy integer such as
    ``np.int64(4)``) as ``int``; ``True`` / ``False`` are refused (``num_envs=True`` must not
    quietly build one env). The check of every size in the package (``magicgnn._checks``)."""
    return positive_int(name, value)


def check_seed(seed: Any) -> int | None:
    """``None`` or a non-negative whole number (numpy's generators refuse negative seeds with an
    error that does not name the argument)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed: expected None or an int >= 0, got {seed!r}")
    return int(seed)


def check_actions(actions: Any, num_envs: int, num_agents: int, num_actions: int) -> np.ndarray:
    """Validate a batch of discrete actions and return it as an int64 array [B, N]."""
    arr = np.asarray(actions)
    if arr.shape != (num_envs, num_agents):
        raise ValueError(
            f"actions: expected shape (num_envs, num_agents) = ({num_envs}, {num_agents}), "
            f"got {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"actions: expected an integer dtype, got {arr.dtype}")
    if arr.size and (arr.min() < 0 or arr.max() >= num_actions):
        raise ValueError(
            f"actions: expected values in [0, {num_actions - 1}], got range "
            f"[{arr.min()}, {arr.max()}]"
        )
    return arr.astype(np.int64, copy=False)


def episode_info(final_obs: np.ndarray, final_alive: np.ndarray, done: np.ndarray,
                 success: np.ndarray, t: np.ndarray, episode_return: np.ndarray) -> dict:
    """The contract's end-of-episode ``info`` entries of one step (all but ``"alive"``).

    Args:
        final_obs (np.ndarray): float32 [B, N, D], the observation before the resets.
        final_alive (np.ndarray): bool [B, N], a copy of the mask before the resets.
        done (np.ndarray): bool [B], episodes that finished in this step (copied).
        success (np.ndarray): bool [B], false where not ``done``; a fresh array (not copied).
        t (np.ndarray): int [B], steps taken so far in each episode.
        episode_return (np.ndarray): [B], rewards summed so far over steps and agents.

    Returns ``final_obs``, ``final_alive``, ``episode_done``, ``episode_success``, and
    ``episode_length`` (int64) and ``episode_return`` (float32), both 0 where not ``done``.
    """
    return {
        "final_obs": final_obs,
        "final_alive": final_alive,
        "episode_done": done.copy(),
        "episode_success": success,
        "episode_length": np.where(done, t, 0).astype(np.int64, copy=False),
        "episode_return": np.where(done, episode_return, 0.0).astype(np.float32),
    }


class NumpyRNGState:
    """The contract's optional RNG pair for an env whose randomness is one
    ``numpy.random.Generator`` in ``self._rng`` (re-created by ``reset(seed)``, continued by
    ``reset()``): ``get_rng_state()`` returns its ``bit_generator.state`` (a dict of Python ints and
    strings), ``set_rng_state(state)`` restores it. A checkpoint then stores the stream and the
    reset after it continues the stream (``magicgnn.rl.trainer``, "Resume")."""

    _rng: np.random.Generator

    def get_rng_state(self) -> dict:
        return self._rng.bit_generator.state

    def set_rng_state(self, state: dict) -> None:
        self._rng.bit_generator.state = state

    def _restart(self, seed: int | None, start_rows: Callable[[np.ndarray], Any]) -> np.ndarray:
        """The first half of ``reset(seed)``: a new generator from ``seed`` (``None``: the stream
        goes on), every environment started by ``start_rows(rows)``, the env marked started.
        Returns ``rows`` (all of them) for the first observation."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        rows = np.arange(self.num_envs)
        start_rows(rows)
        self._started = True
        return rows


WriteObs = Callable[[np.ndarray, np.ndarray, np.ndarray], "list[np.ndarray]"]


def pooled_step_obs(pool: "ArrayPool", write_obs: WriteObs, done: np.ndarray):
    """The step's observations of sparse-observation envs with same-step autoreset, in arrays
    from ``pool`` (``envs/array_pool.py``), before the finished rows are reset.

    ``write_obs(flat, rows, slots)`` writes the observations of the environments ``rows`` into
    the zeroed ``flat`` (a [B, N, D] pool array, flattened) at positions ``slots`` and returns
    the flat indices it wrote. Every environment is written into one array, ``final_obs``.
    When no row is ``done``, ``obs`` is that same array (no copy of a multi-megabyte array on
    most steps); otherwise ``obs`` is a second array holding the rows that go on, and the
    caller resets the others and writes them with :func:`pooled_write_rows`.

    Returns ``(obs, final_obs, any_done)``.
    """
    B, N, D = pool.shape
    everyone = np.arange(B)
    obs = final_obs = pool.zeros()
    written = write_obs(obs.reshape(-1), everyone, everyone)
    for index in written:
        pool.record(obs, index)
    any_done = bool(done.any())  # (once: reductions cost ~5 us each here)
    if any_done:
        obs = pool.zeros()
        # copy the written entries of the environments that go on (the others reset next)
        src, dst = final_obs.reshape(-1), obs.reshape(-1)
        for index in written:
            index = index[~done[index // (N * D)]]
            dst[index] = src[index]
            pool.record(obs, index)
    return obs, final_obs, any_done


def pooled_write_rows(pool: "ArrayPool", write_obs: WriteObs, obs: np.ndarray, rows: np.ndarray) -> None:
    """Write the observations of the environments ``rows`` (just reset) into ``obs``, the
    first return of :func:`pooled_step_obs`, and record them in ``pool``."""
    for index in write_obs(obs.reshape(-1), rows, rows):
        pool.record(obs, index)


def _refused_after_close(method):
    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        if getattr(self, "_closed", False):
            raise RuntimeError(f"{type(self).__name__}.{method.__name__}() after close(); "
                               f"build a new environment")
        return method(self, *args, **kwargs)

    guarded._refuses_after_close = True
    return guarded


def _marks_closed(method):
    @functools.wraps(method)
    def close(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        finally:
            self._closed = True

    close._marks_closed = True
    return close


class MultiAgentVectorEnv:
    """Base class of the batched environments. See the module docstring for the contract.

    Subclasses set ``name``, ``num_envs``, ``num_agents``, ``obs_dim``, ``num_actions`` and
    implement ``reset``, ``step`` and ``render``. ``action_names`` lists the meaning of each
    discrete action; ``render_legend()`` what the colours of ``render("rgb_array")`` mean.

    After ``close()``, ``reset`` and ``step`` raise ``RuntimeError``: a closed simulator (an
    external process, a released pool) would otherwise go on stepping on stale state. Why a
    class hook (``__init_subclass__`` wraps each subclass's own ``reset`` / ``step`` /
    ``close``) rather than a check in every ``step``: it holds for every env, including user
    envs, and costs one attribute look-up per call.
    """

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name in ("reset", "step"):
            method = cls.__dict__.get(name)
            if callable(method) and not getattr(method, "_refuses_after_close", False):
                setattr(cls, name, _refused_after_close(method))
        method = cls.__dict__.get("close")
        if callable(method) and not getattr(method, "_marks_closed", False):
            setattr(cls, "close", _marks_closed(method))

    name: str = "env"
    metadata: dict = {"render_modes": ["ansi", "rgb_array"]}
    num_envs: int
    num_agents: int
    obs_dim: int
    num_actions: int
    action_names: tuple[str, ...] = ()

    @property
    def single_observation_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape=(self.obs_dim,), dtype=np.float32)

    @property
    def single_action_space(self) -> spaces.Discrete:
        return spaces.Discrete(self.num_actions)

    def reset(self, seed: int | None = None):  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, actions):  # pragma: no cover - interface
        raise NotImplementedError

    def render(self, mode: str = "rgb_array", index: int = 0):  # pragma: no cover - interface
        """``mode="ansi"`` returns a text view (str), ``"rgb_array"`` an [H, W, 3] uint8 image,
        both of environment ``index`` of the batch."""
        raise NotImplementedError

    def render_legend(self) -> tuple:
        """``(label, (r, g, b))`` pairs: what the colours of ``render("rgb_array")`` mean
        (``magicgnn eval`` draws them under the GIF). Default: none."""
        return ()

    def close(self) -> None:
        self._closed = True

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, num_envs={self.num_envs}, "
            f"num_agents={self.num_agents}, obs_dim={self.obs_dim}, num_actions={self.num_actions})"
        )
