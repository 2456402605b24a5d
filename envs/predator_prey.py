"""Predator-Prey (IC3Net's grid world, the MAGIC paper's §5.1), batched over environments.

Card
----
**Agents.** ``n_predators`` predators on a ``dim x dim`` grid search for one fixed prey. All
``n_predators + 1`` start cells are drawn uniformly at random without replacement (no two entities
share a start cell). Every agent is alive for the whole episode (``info["alive"]`` is all true).

**Actions** (``Discrete(5)``): 0 up, 1 right, 2 down, 3 left, 4 stay. Moves are clamped at the
walls. A predator that has reached the prey stays on it for the rest of the episode (its
actions are ignored).

**Observation** (``Box(D)``, float32): the :math:`(2v+1) \\times (2v+1)` window around the
predator (row-major, ``v = vision``), each cell a vector of length
:math:`\\text{vocab} = \\text{dim}^2 + 4`:

* ``[0, dim^2)``: one-hot of the cell's own index ``row * dim + col`` (an absolute position),
* ``dim^2``: unused (never set, as in the original),
* ``dim^2 + 1``: 1 for a cell outside the grid (and then no location one-hot),
* ``dim^2 + 2``: number of prey in the cell, ``dim^2 + 3``: number of predators in the cell.

.. math::
    D = (2v + 1)^2 \\, (\\text{dim}^2 + 4)

giving 936 for 10x10 vision 1, 3636 for 20x20 vision 1 and 104 for 10x10 vision 0.

With ``observation="coordinates"`` (not the paper's; an option to test how much the 400 absolute
position one-hots of a 20x20 grid cost in samples), each predator instead sees its own cell as
two numbers and, per window cell (row-major, :math:`K = (2v+1)^2`), the outside flag and the prey
and predator counts:

.. math::
    o_i = \\Big[\\tfrac{r_i}{\\text{dim}-1}, \\tfrac{c_i}{\\text{dim}-1},
          \\text{outside}_{1..K}, \\text{prey}_{1..K}, \\text{predators}_{1..K}\\Big],
    \\qquad D = 2 + 3K

(29 for vision 1). It holds the same information as the one-hot form: the window's cells follow
from the predator's own.

**Reward** per predator and step, after the moves, with ``p = time_penalty`` (-0.05),
``q = prey_reward`` (0.05) and :math:`n_\\text{on}` predators on the prey:

* ``"mixed"`` (the paper's): ``p`` until the predator reaches the prey, then 0,
* ``"cooperative"``: ``p`` off the prey, :math:`q \\, n_\\text{on}` on it,
* ``"competitive"``: ``p`` off the prey, :math:`q / n_\\text{on}` on it.

**Termination.** ``terminated`` when every predator is on the prey (``episode_success``);
``truncated`` at ``max_steps`` otherwise. Same-step autoreset, see ``magicgnn.envs.base``.
``info["reached"]`` [B, N] bool: the predators on the prey after the step, in the episode the
step belonged to (taken before a finished row resets; ``get_state()`` shows the new episode).

**Positions.** ``info["positions"]`` (float32 [B, N, 2], in the info of ``reset()`` and of every
``step()``): each predator's grid cell as ``(row, col)``, row 0 the top row (action 0 "up" lowers
the row) and both in ``[0, dim)``, as ``get_state()["predator_pos"]`` and the location one-hot of
the observation's centre cell (``row * dim + col``) hold them. They belong to the returned
``obs``: in a row that finished in the step, the new episode's start cells. The prey is no agent
and has no entry (``get_state()["prey_pos"]``). Every predator is alive, so every entry is a real
cell. A new array each call (a cast of the state, no alias of it).

**Arrays returned.** When no environment of the batch finished in a step,
``info["final_obs"]`` is the ``obs`` array itself (they are equal there by the contract; this
saves a copy of a multi-megabyte array): copy before writing into either. The observation
arrays are recycled (``envs/array_pool.py``) only after the caller has dropped every reference,
and a recycled array is cleared only at the entries the env wrote (rows are ~98% zeros): an
array written into by a caller must not be dropped back to the env, so copy before writing.

**Settings** (``PredatorPreyConfig``; presets in ``magicgnn.envs``): ``predator_prey_5`` is
10x10, 5 predators, vision 1, 40 steps; ``predator_prey_10`` is 20x20, 10 predators, vision 1,
80 steps; ``predator_prey`` the config's defaults (those of ``predator_prey_5``).

**Differences from the original** (with the default ``observation="one_hot"``) (``ic3net_envs/predator_prey_env.py``):

* The original tests ``action == 5`` for "stay", which no action index ever takes; its action 4
  stays in place only because no branch matches. Here 4 is stay by definition (the paper's five
  actions); the behaviour is the same.
* The original ends an episode early only in mode ``"mixed"``; here every mode ends when all
  predators are on the prey (the episode has nothing left to decide: arrived predators are
  frozen), and success means exactly that in every mode (the original records no success in
  ``"competitive"``).
* The prey neither moves nor acts (``moving_prey`` and ``enemy_comm`` of the original raise or
  are unused there too); one prey only.
* Seeding: the original draws from the global numpy state and ignores ``seed``; here each batch
  has its own ``numpy.random.Generator``.

State for tests: ``set_state(predator_pos=..., prey_pos=..., reached=..., t=...)`` replaces any of
the arrays below and returns the matching observation; ``get_state()`` returns copies.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .array_pool import ArrayPool
from .base import (MultiAgentVectorEnv, NumpyRNGState, check_actions, check_count, configure,
                   episode_info, pooled_step_obs, pooled_write_rows)
from .grid_render import COLORS, color_array, rgb_grid, text_grid

_MODES = ("mixed", "cooperative", "competitive")
_OBSERVATIONS = ("one_hot", "coordinates")
# (drow, dcol) of actions 0 up, 1 right, 2 down, 3 left, 4 stay
_MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]], dtype=np.int64)


@dataclasses.dataclass(frozen=True)
class PredatorPreyConfig:
    """Settings of Predator-Prey.

    Args:
        dim (int): side of the square grid. (default: :obj:`10`)
        n_predators (int): number of predators (agents). (default: :obj:`5`)
        vision (int): half-width of the observed window. (default: :obj:`1`)
        max_steps (int): steps before truncation. (default: :obj:`40`)
        mode (str): ``"mixed"``, ``"cooperative"`` or ``"competitive"``. (default: :obj:`"mixed"`)
        time_penalty (float): reward per step off the prey. (default: :obj:`-0.05`)
        prey_reward (float): scale of the on-prey reward in the cooperative and competitive
            modes. (default: :obj:`0.05`)
        observation (str): ``"one_hot"`` (the paper's, absolute cell one-hots) or
            ``"coordinates"`` (the predator's cell as two numbers; see the card).
            (default: :obj:`"one_hot"`)
    """

    dim: int = 10
    n_predators: int = 5
    vision: int = 1
    max_steps: int = 40
    mode: str = "mixed"
    time_penalty: float = -0.05
    prey_reward: float = 0.05
    observation: str = "one_hot"

    def __post_init__(self):
        for name, low in (("dim", 2), ("n_predators", 1), ("vision", 0), ("max_steps", 1)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")
        if self.n_predators + 1 > self.dim * self.dim:
            raise ValueError(
                f"n_predators: expected at most dim**2 - 1 = {self.dim ** 2 - 1} (distinct start "
                f"cells), got {self.n_predators}"
            )
        if self.mode not in _MODES:
            raise ValueError(f"mode: expected one of {_MODES}, got {self.mode!r}")
        if self.observation not in _OBSERVATIONS:
            raise ValueError(f"observation: expected one of {_OBSERVATIONS}, got {self.observation!r}")


class PredatorPreyEnv(NumpyRNGState, MultiAgentVectorEnv):
    """``num_envs`` Predator-Prey games stepped together; see the module docstring (the card).

    Args:
        config (PredatorPreyConfig): the settings.
        num_envs (int): batch size B. (default: :obj:`1`)
        seed (int, optional): seed of the batch's random generator. (default: :obj:`None`)

    Shapes:
        - **obs:** [B, N, D] float32, N = ``n_predators``, D = ``(2v+1)^2 (dim^2 + 4)``
          (``2 + 3 (2v+1)^2`` with ``observation="coordinates"``)
        - **actions:** [B, N] int in ``[0, 5)``; **rewards:** [B, N] float32
    """

    name = "predator_prey"
    action_names = ("up", "right", "down", "left", "stay")

    def __init__(self, config: PredatorPreyConfig, num_envs: int = 1, seed: int | None = None):
        self.config = config
        self.num_envs = check_count("num_envs", num_envs)
        self.num_agents = config.n_predators
        self.num_actions = 5
        dim, v = config.dim, config.vision
        self.vocab = dim * dim + 4
        self.outside_index, self.prey_index, self.predator_index = dim * dim + 1, dim * dim + 2, dim * dim + 3
        self.window = 2 * v + 1
        self.coordinates = config.observation == "coordinates"
        self.obs_dim = 2 + 3 * self.window ** 2 if self.coordinates else self.window ** 2 * self.vocab
        # Padded grid (side P = dim + 2v) of each cell's one-hot index: its own location inside,
        # the outside class in the border.
        side = dim + 2 * v
        self._side = side
        cell_class = np.full((side, side), self.outside_index, dtype=np.int64)
        cell_class[v:v + dim, v:v + dim] = np.arange(dim * dim).reshape(dim, dim)
        dy, dx = np.divmod(np.arange(self.window ** 2), self.window)
        self._win_offset = dy * side + dx  # [K] offsets from the window's top-left padded cell
        # The static part of every observation (location one-hots and outside flags) depends only
        # on the agent's cell: K column indices per cell (_static_columns). step() scatters them
        # into a recycled array cleared only where it was written (see step). reset() and
        # set_state() build a fresh array: small grids by a row gather from a dense table of one
        # row per cell (use_table), large grids (table beyond ~2 MB) by the same scatter.
        K = self.window ** 2
        top_left = (np.arange(dim)[:, None] * side + np.arange(dim)[None, :]).ravel()  # [dim^2]
        classes = cell_class.ravel()[top_left[:, None] + self._win_offset]  # [dim^2, K]
        self._static_columns = np.arange(K) * self.vocab + classes  # [dim^2, K]
        self._prey_columns = np.arange(K) * self.vocab + self.prey_index  # [K]
        self._predator_columns = np.arange(K) * self.vocab + self.predator_index  # [K]
        self.use_table = not self.coordinates and dim * dim * self.obs_dim * 4 <= 2 ** 21
        self._table = None
        if self.use_table:
            table = np.zeros((dim * dim, K * self.vocab), dtype=np.float32)
            np.put_along_axis(table, self._static_columns, 1.0, axis=1)
            self._table = table
        self._rng = np.random.default_rng(seed)
        B, N = self.num_envs, self.num_agents
        self._pool = ArrayPool((B, N, self.obs_dim))  # the per-step obs and final_obs arrays
        # row offsets of all agents [B*N, 1] and the first padded cell of each agent's env [B*N]
        self._all_rows = (np.arange(B * N) * self.obs_dim)[:, None]
        self._all_env_base = np.repeat(np.arange(B) * side * side, N)
        self.predator_pos = np.zeros((B, N, 2), dtype=np.int64)
        self.prey_pos = np.zeros((B, 2), dtype=np.int64)
        self.reached = np.zeros((B, N), dtype=bool)
        self.t = np.zeros(B, dtype=np.int64)
        self.episode_return = np.zeros(B, dtype=np.float64)
        self._alive = np.ones((B, N), dtype=bool)
        self._started = False

    # ----------------------------------------------------------------- state and observation
    def _draw_starts(self, rows: np.ndarray) -> None:
        """Distinct uniform start cells for the predators and the prey of ``rows``."""
        dim, N = self.config.dim, self.num_agents
        keys = self._rng.random((rows.size, dim * dim))
        cells = np.argsort(keys, axis=1)[:, : N + 1]  # a uniform random ordered subset
        rc = np.stack(np.divmod(cells, dim), axis=-1)  # [R, N+1, 2]
        self.predator_pos[rows] = rc[:, :N]
        self.prey_pos[rows] = rc[:, N]
        self.reached[rows] = False
        self.t[rows] = 0
        self.episode_return[rows] = 0.0

    def _window_cells(self, pred: np.ndarray) -> np.ndarray:
        """Padded cells [R*N, K] of each agent's window, from the agents' cells ``pred``
        [R*N, 2]: the window's top-left padded cell has the agent's grid coordinates."""
        return (pred[:, 0] * self._side + pred[:, 1])[:, None] + self._win_offset

    def _window_prey(self, prey: np.ndarray, win_cell: np.ndarray) -> np.ndarray:
        """Whether each window cell [R*N, K] holds the prey, from the R environments' prey cells
        ``prey`` [R, 2]."""
        v, side = self.config.vision, self._side
        prey_cell = np.repeat((prey[:, 0] + v) * side + prey[:, 1] + v, self.num_agents)  # [R*N]
        return win_cell == prey_cell[:, None]

    def _window_predators(self, pred: np.ndarray, win_cell: np.ndarray,
                          env_base: np.ndarray | None = None) -> np.ndarray:
        """Predators in each window cell [R*N, K], by one bincount over the padded grids of the
        R environments; ``env_base`` [R*N]: the first padded cell of each agent's environment
        (computed when not given)."""
        v, side, N = self.config.vision, self._side, self.num_agents
        R = pred.shape[0] // N
        if env_base is None:
            env_base = np.repeat(np.arange(R) * side * side, N)
        pred_flat = env_base + (pred[:, 0] + v) * side + pred[:, 1] + v  # [R*N] padded cells
        pred_count = np.bincount(pred_flat, minlength=R * side * side)
        return pred_count.take(env_base[:, None] + win_cell)

    def _observe(self, rows: np.ndarray) -> np.ndarray:
        """Observations [R, N, D] of the environments ``rows`` (an int index array), new array."""
        R, N = rows.size, self.num_agents
        if self.coordinates:
            return self._observe_coordinates(rows)
        if not self.use_table:
            obs = np.zeros((R, N, self.obs_dim), dtype=np.float32)
            self._write_obs(obs.reshape(-1), rows, np.arange(R))
            return obs
        pred = self.predator_pos[rows].reshape(R * N, 2)
        cell = pred[:, 0] * self.config.dim + pred[:, 1]  # [R*N] grid cell of each agent
        obs = np.take(self._table, cell.reshape(R, N), axis=0)
        flat = obs.reshape(R * N, self.obs_dim)  # a view: obs is contiguous
        agent = np.arange(R * N)[:, None]  # [R*N, 1]
        win_cell = self._window_cells(pred)  # [R*N, K]
        flat[agent, self._prey_columns] = self._window_prey(self.prey_pos[rows], win_cell)
        flat[agent, self._predator_columns] = self._window_predators(pred, win_cell)
        return obs

    def _observe_coordinates(self, rows: np.ndarray) -> np.ndarray:
        """The ``observation="coordinates"`` form [R, N, 2 + 3K] of the environments ``rows``
        (dense and small, so built whole rather than scattered into a recycled array)."""
        R, N, dim, v = rows.size, self.num_agents, self.config.dim, self.config.vision
        pred = self.predator_pos[rows].reshape(R * N, 2)
        win_cell = self._window_cells(pred)  # [R*N, K]
        row, col = np.divmod(win_cell, self._side)
        outside = (row < v) | (row >= v + dim) | (col < v) | (col >= v + dim)
        obs = np.concatenate([pred / (dim - 1), outside, self._window_prey(self.prey_pos[rows], win_cell),
                              self._window_predators(pred, win_cell)], axis=-1, dtype=np.float32)
        return obs.reshape(R, N, self.obs_dim)

    def _write_obs(self, flat: np.ndarray, rows: np.ndarray, slots: np.ndarray) -> list[np.ndarray]:
        """Scatter path: write the observations of the environments ``rows`` into ``flat`` (a
        zeroed [*, N, D] array, flattened) at the environment positions ``slots``; return the
        flat indices written (for :meth:`ArrayPool.record`: a row has a few dozen nonzeros, so
        clearing only those beats zeroing the array when it comes back)."""
        R, N, D = rows.size, self.num_agents, self.obs_dim
        v = self.config.vision
        every = R == self.num_envs  # rows (sorted, distinct) is arange(B): no row gathers
        pred = (self.predator_pos if every else self.predator_pos[rows]).reshape(R * N, 2)
        prey = self.prey_pos if every else self.prey_pos[rows]  # [R, 2]
        cell = pred[:, 0] * self.config.dim + pred[:, 1]  # [R*N] grid cell of each agent
        if every:  # the step's case: precomputed
            row, env_base = self._all_rows, self._all_env_base
        else:
            row = ((slots[:, None] * N + np.arange(N)).reshape(-1) * D)[:, None]  # [R*N, 1] row offsets
            env_base = None  # computed by _window_predators
        static = (row + np.take(self._static_columns, cell, axis=0)).reshape(-1)
        flat[static] = 1.0
        win_cell = self._window_cells(pred)  # [R*N, K]
        # the prey is in at most one window cell: its offset from the window's top-left cell
        dr = (np.repeat(prey[:, 0], N) + v - pred[:, 0])  # [R*N]
        dc = (np.repeat(prey[:, 1], N) + v - pred[:, 1])
        seen = (dr >= 0) & (dr < self.window) & (dc >= 0) & (dc < self.window)
        prey_index = row[seen, 0] + self._prey_columns[dr[seen] * self.window + dc[seen]]
        flat[prey_index] = 1.0
        # most window cells hold no predator: write (and later clear) only the nonzero counts
        near = self._window_predators(pred, win_cell, env_base).reshape(-1)  # [R*N*K]
        hit = (near > 0).nonzero()[0]  # (on a bool mask: 3x faster than on the ints)
        K = self.window ** 2
        pred_index = row[hit // K, 0] + self._predator_columns[hit % K]
        flat[pred_index] = near[hit]
        return [static, prey_index, pred_index]

    def get_state(self) -> dict:
        """Copies of the state arrays (``predator_pos`` [B, N, 2], ``prey_pos`` [B, 2],
        ``reached`` [B, N], ``t`` [B])."""
        return dict(
            predator_pos=self.predator_pos.copy(),
            prey_pos=self.prey_pos.copy(),
            reached=self.reached.copy(),
            t=self.t.copy(),
        )

    def set_state(self, predator_pos=None, prey_pos=None, reached=None, t=None) -> np.ndarray:
        """Replace parts of the state (for tests and demos) and return the observation [B, N, D].

        Positions are ``(row, col)`` in ``[0, dim)``; shapes as in ``get_state``."""
        B, N, dim = self.num_envs, self.num_agents, self.config.dim
        for name, value, shape in (
            ("predator_pos", predator_pos, (B, N, 2)),
            ("prey_pos", prey_pos, (B, 2)),
        ):
            if value is None:
                continue
            arr = np.asarray(value, dtype=np.int64)
            if arr.shape != shape or arr.min() < 0 or arr.max() >= dim:
                raise ValueError(f"{name}: expected shape {shape} with values in [0, {dim}), got {arr.shape}")
            getattr(self, name)[...] = arr
        if reached is not None:
            self.reached[...] = np.broadcast_to(np.asarray(reached, dtype=bool), (B, N))
        if t is not None:
            self.t[...] = np.broadcast_to(np.asarray(t, dtype=np.int64), (B,))
        self._started = True
        return self._observe(np.arange(B))

    # ----------------------------------------------------------------------- the API
    def _positions(self) -> np.ndarray:
        """``info["positions"]``: the predators' cells (row, col) [B, N, 2] as a new float32
        array (the cast copies: callers never alias ``predator_pos``)."""
        return self.predator_pos.astype(np.float32)

    def reset(self, seed: int | None = None):
        rows = self._restart(seed, self._draw_starts)
        return self._observe(rows), {"alive": self._alive.copy(), "positions": self._positions()}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        cfg, B = self.config, self.num_envs
        act = check_actions(actions, B, self.num_agents, self.num_actions)
        move = np.take(_MOVES, act, axis=0)  # [B, N, 2] (take: much faster than fancy indexing)
        move[self.reached] = 0  # arrived predators stay on the prey
        pos = self.predator_pos
        pos += move
        np.maximum(pos, 0, out=pos)  # clip in place (np.clip's overhead is larger here)
        np.minimum(pos, cfg.dim - 1, out=pos)

        # (comparing both coordinates apart beats np.all over an axis of length 2)
        on_prey = (pos[..., 0] == self.prey_pos[:, None, 0]) & (pos[..., 1] == self.prey_pos[:, None, 1])
        if cfg.mode == "mixed":
            on_value = 0.0
        elif cfg.mode == "cooperative":
            on_value = cfg.prey_reward * on_prey.sum(axis=1, keepdims=True)
        else:
            on_value = cfg.prey_reward / np.maximum(on_prey.sum(axis=1, keepdims=True), 1)
        rewards = np.where(on_prey, on_value, cfg.time_penalty).astype(np.float32)  # [B, N]
        self.reached |= on_prey
        self.t += 1
        self.episode_return += rewards.sum(axis=1, dtype=np.float64)

        terminated = self.reached.all(axis=1)
        truncated = ~terminated & (self.t >= cfg.max_steps)
        done = terminated | truncated
        # obs and final_obs differ only in the rows that reset below; when none does, they are
        # one array (no copy of a multi-megabyte array on most steps)
        # Steps always scatter into a recycled array that is cleared only where the previous use
        # wrote (ArrayPool.zeros): ~20 nonzeros per row of 936 or more, measured 0.34 ms per step
        # against 0.46 ms with the table gather (predator_prey_5, B = 256).
        if self.coordinates:
            obs = final_obs = self._observe_coordinates(np.arange(B))
            any_done = bool(done.any())
        else:
            obs, final_obs, any_done = pooled_step_obs(self._pool, self._write_obs, done)
        info = {"alive": self._alive.copy(), "arrived": np.zeros_like(self._alive),  # fixed agents
                "reached": self.reached.copy(),
                **episode_info(final_obs, self._alive.copy(), done, terminated.copy(), self.t,
                               self.episode_return)}
        if any_done:
            rows = np.flatnonzero(done)
            self._draw_starts(rows)
            if self.coordinates:
                obs = final_obs.copy()
                obs[rows] = self._observe_coordinates(rows)
            else:
                pooled_write_rows(self._pool, self._write_obs, obs, rows)
        info["positions"] = self._positions()  # after the resets: the cells of the returned obs
        return obs, rewards, terminated, truncated, info

    # ----------------------------------------------------------------------- rendering
    def render(self, mode: str = "rgb_array", index: int = 0):
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected an int in [0, {self.num_envs}), got {index}")
        dim = self.config.dim
        count = np.zeros((dim, dim), dtype=np.int64)
        np.add.at(count, (self.predator_pos[index, :, 0], self.predator_pos[index, :, 1]), 1)
        pr, pc = self.prey_pos[index]
        if mode == "ansi":
            labels = np.full((dim, dim), ".", dtype=object)
            labels[count > 0] = "X"
            labels[count > 1] = [f"{c}X" for c in count[count > 1]]
            n_on = count[pr, pc]
            labels[pr, pc] = "P" if n_on == 0 else ("XP" if n_on == 1 else f"{n_on}XP")
            return text_grid(labels) + f"\nt={self.t[index]} reached={int(self.reached[index].sum())}/{self.num_agents}"
        if mode == "rgb_array":
            colors = color_array((dim, dim))
            colors[count > 0] = COLORS["predator"]
            colors[pr, pc] = COLORS["predator_on_prey"] if count[pr, pc] else COLORS["prey"]
            return rgb_grid(colors)
        raise ValueError(f"mode: expected 'ansi' or 'rgb_array', got {mode!r}")


    def render_legend(self) -> tuple:
        """What the colours of ``render("rgb_array")`` mean."""
        return tuple((label, COLORS[key]) for label, key in (
            ("predator", "predator"), ("prey", "prey"), ("predator on the prey", "predator_on_prey")))

def make_predator_prey(num_envs: int = 1, seed: int | None = None, **overrides) -> PredatorPreyEnv:
    """Build a batch of Predator-Prey games; ``overrides`` are ``PredatorPreyConfig`` fields."""
    return PredatorPreyEnv(configure(PredatorPreyConfig, overrides), num_envs=num_envs, seed=seed)
