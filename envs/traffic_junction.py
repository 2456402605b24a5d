"""Traffic Junction (IC3Net's, the MAGIC paper's §5.2), batched over environments.

Card
----
**Agents.** ``max_cars`` car slots (:math:`N_{max}`). Each step every arrival point adds a car
with probability ``p_arrive`` while fewer than ``max_cars`` cars are in the system; the new car
takes the lowest free slot and a uniformly random route of its arrival point, and starts on the
route's first cell. A car that drives past the last cell of its route leaves; its slot can be
used again, in the same step (a handover: the slot stays alive). ``info["arrived"]`` ([B, N]
bool) marks the slots that received a new car in the step, handovers included, so that a
trainer never credits one car with the next car's rewards. Cars not in the system have
``info["alive"] = False``, an all-zero observation and zero reward, and their actions are
ignored. Traffic keeps to the right.

**Actions** (``Discrete(2)``): 0 gas (advance one cell along the route), 1 brake (stay).

**Observation** (``Box(D)``, float32) of a car in the system:
``[last action / 1, route id / (routes - 1), window]``, the window being the
:math:`(2v+1) \\times (2v+1)` cells around the car (row-major), each a vector of length
``vocab = n_loc + 2``: a one-hot of the cell's location index (road cells are numbered
row-major; ``n_loc`` slots, the last ones unused), then 1 if the cell is not road (off the roads
or outside the grid), then the number of cars in the cell.

.. math::
    D = 2 + (2v + 1)^2 \\, (n_{loc} + 2), \\qquad
    n_{loc} = 2\\,\\text{dim} - 1 \\;(\\text{easy}),\\; 4\\,\\text{dim} + 1 \\;(\\text{medium}),\\;
    8\\,\\text{dim} + 1 \\;(\\text{hard})

which is 137, 533 and 1325 at the three levels (vision 1), the sizes of the original.

**Reward** of car :math:`i` in the system, with :math:`\\tau_i` the steps since it entered (0 on
the step it enters) and :math:`c_i = 1` when it shares its cell with another car after the step:

.. math::
    r_i = \\text{time\\_penalty} \\cdot \\tau_i + \\text{collision\\_penalty} \\cdot c_i
    \\qquad (-0.01 \\, \\tau_i - 10 \\, c_i)

so a collision of two cars costs each of them -10.

**Termination.** None: episodes are truncated at ``max_steps``. ``episode_success`` is true when
no collision happened in the whole episode. Besides the contract's keys, ``info["collisions"]``
([B, N] bool) marks the cars that collided in the step.

**Positions.** ``info["positions"]`` (float32 [B, N, 2], in the info of ``reset()`` and of every
``step()``): each car's grid cell as ``(row, col)`` (row 0 the top row; the order of
``routes[k]``'s cells and of ``road[row, col]``), the cell of the returned observation: after
the step's moves and arrivals, and in a row that finished in the step, that of the new episode
(which starts with no car). Slots without a car (``info["alive"]`` false) hold ``(0, 0)``, a
corner that is never road at any level; mask them out with ``alive``. A new array each call.

**Arrays returned.** When no environment of the batch finished in a step,
``info["final_obs"]`` is the ``obs`` array itself (equal there by the contract; no copy): copy
before writing into either. Observation arrays are recycled (``envs/array_pool.py``) only after
the caller has dropped every reference, and a recycled array is cleared only at the entries the
env wrote (a car row is ~99% zeros): an array written into by a caller must not be dropped back
to the env, so copy before writing.

**Levels** (``difficulty`` picks the defaults of the other fields; any can be overridden):

==========  =====  =======================  ===========================  ========  ========  =====
level       dim    roads                    arrival points x routes      max_cars  p_arrive  steps
==========  =====  =======================  ===========================  ========  ========  =====
easy        7      two one-way              2 x 1 (straight)             5         0.3       20
medium      14     two two-way              4 x 3 (straight/right/left)  10        0.2       40
hard        18     four two-way             8 x 7 (two junctions)        20        0.05      80
==========  =====  =======================  ===========================  ========  ========  =====

A right turn leaves the junction from its first cell; a left turn crosses one junction cell
straight, turns, crosses one more and leaves; in hard, each route meets a second junction unless
its first turn leads straight out of the grid (7 routes: SS, SR, SL, one exiting turn, and three
after the other turn).

**Differences from the original** (``ic3net_envs/traffic_junction_env.py``):

* Location indices: the original numbers cells road by road, so junction cells keep only the
  second road's number, and in easy its 14 numbers overflow its 12 slots (one road cell shares its
  index with the outside class, another takes the unused slot). Here each road cell gets its own
  index, in as many slots as the original's vector has (the order of the per-cell features differs:
  location one-hots, outside, car count).
* A car re-entering the system starts with last action "gas" (the original keeps the value from
  its previous trip). Cars not in the system are not counted in any cell (the original counts them
  all at cell (0, 0), which no road window reaches at the published sizes).
* Slot choice: a new car takes the lowest free slot; the original draws one of the free slots
  at random (``_choose_dead``: ``np.random.choice`` over the dead slots). Which slot a car gets
  does not change the traffic, and the policies here share their parameters across slots and
  are equivariant to the slot order (GA-Comm's hard-attention BiLSTM, which reads the other
  agents in slot order, is the exception), so only the slot labels differ.
* Kept from the original: a new car enters even if its arrival cell holds a car (one that braked
  there), which is a collision, and the reward of a slot in the step it is handed over is the
  new car's (0, or -10 for a collision on entry): a car that leaves earns nothing in that step.
  The original's trainer cuts each car's return where the env reports it completed
  (``is_completed``, its ``episode_mini_mask``), but counts the new car's entry reward in the
  leaving car's last return; here the trainer cuts at ``info["arrived"]`` and credits the entry
  reward to no one (``docs/training.md``, "Credit per agent").
* No curriculum on ``p_arrive`` (the MAGIC runs used none); route shapes are generated by our own
  code from the same geometry, arrival and exit points.
* Seeding: one ``numpy.random.Generator`` per batch; the original uses the global numpy state.

State for tests: ``set_state(alive=..., route=..., route_pos=..., wait=..., last_act=..., t=...,
failed=...)`` replaces any of those arrays and returns the observation; ``get_state()`` copies.
``routes[k]`` lists the (row, col) cells of route ``k``; ``arrival_routes[p]`` the route ids of
arrival point ``p``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .array_pool import ArrayPool
from .base import (MultiAgentVectorEnv, NumpyRNGState, check_actions, check_count, configure,
                   episode_info, pooled_step_obs, pooled_write_rows)
from .grid_render import COLORS, color_array, rgb_grid, text_grid

# Per level: the defaults of the other fields (the paper's settings).
LEVELS = {
    "easy": dict(dim=7, max_cars=5, p_arrive=0.3, max_steps=20),
    "medium": dict(dim=14, max_cars=10, p_arrive=0.2, max_steps=40),
    "hard": dict(dim=18, max_cars=20, p_arrive=0.05, max_steps=80),
}
_S, _N, _E, _W = (1, 0), (-1, 0), (0, 1), (0, -1)  # headings (drow, dcol): south, north, east, west
_STRAIGHT, _RIGHT, _LEFT = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class TrafficJunctionConfig:
    """Settings of Traffic Junction. The factory fills the fields not given from ``LEVELS``.

    Args:
        difficulty (str): layout, ``"easy"``, ``"medium"`` or ``"hard"``. (default: :obj:`"easy"`)
        dim (int): side of the square grid. (default: :obj:`7`)
        vision (int): half-width of the observed window. (default: :obj:`1`)
        max_cars (int): car slots :math:`N_{max}`, the number of agents. (default: :obj:`5`)
        p_arrive (float): probability that an arrival point adds a car in a step.
            (default: :obj:`0.3`)
        max_steps (int): episode length. (default: :obj:`20`)
        time_penalty (float): reward per step in the system, times the steps since entry.
            (default: :obj:`-0.01`)
        collision_penalty (float): reward of a car that shares its cell. (default: :obj:`-10.0`)
    """

    difficulty: str = "easy"
    dim: int = 7
    vision: int = 1
    max_cars: int = 5
    p_arrive: float = 0.3
    max_steps: int = 20
    time_penalty: float = -0.01
    collision_penalty: float = -10.0

    def __post_init__(self):
        if self.difficulty not in LEVELS:
            raise ValueError(f"difficulty: expected one of {sorted(LEVELS)}, got {self.difficulty!r}")
        for name, low in (("dim", 3), ("vision", 0), ("max_cars", 1), ("max_steps", 1)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")
        if self.difficulty == "medium" and (self.dim % 2 or self.dim < 6):
            raise ValueError(f"dim: medium expects an even int >= 6, got {self.dim}")
        if self.difficulty == "hard" and (self.dim % 3 or self.dim < 9):
            raise ValueError(f"dim: hard expects a multiple of 3 >= 9, got {self.dim}")
        if not 0.0 <= float(self.p_arrive) <= 1.0:
            raise ValueError(f"p_arrive: expected a float in [0, 1], got {self.p_arrive!r}")


# ------------------------------------------------------------------------------- layouts
def _layout(difficulty: str, dim: int):
    """Road mask [dim, dim], junction mask, and the arrival points as ((row, col), heading)."""
    h = w = dim
    road = np.zeros((h, w), dtype=bool)
    if difficulty == "easy":
        rows, cols = [h // 2], [w // 2]
        arrivals = [((0, w // 2), _S), ((h // 2, 0), _E)]  # top, left (one-way roads)
    elif difficulty == "medium":
        rows, cols = [h // 2 - 1, h // 2], [w // 2 - 1, w // 2]
        arrivals = [((0, w // 2 - 1), _S), ((h - 1, w // 2), _N), ((h // 2, 0), _E), ((h // 2 - 1, w - 1), _W)]
    else:
        a, b = h // 3, 2 * h // 3
        rows, cols = [a - 2, a - 1, b, b + 1], [a - 2, a - 1, b, b + 1]
        arrivals = [
            ((0, a - 2), _S), ((0, b), _S),  # top-left, top-right
            ((a - 1, 0), _E), ((b + 1, 0), _E),  # left-top, left-bottom
            ((h - 1, a - 1), _N), ((h - 1, b + 1), _N),  # bottom-left, bottom-right
            ((a - 2, w - 1), _W), ((b, w - 1), _W),  # right-top, right-bottom
        ]
    row_road = np.zeros((h, w), dtype=bool)
    col_road = np.zeros((h, w), dtype=bool)
    row_road[rows, :] = True
    col_road[:, cols] = True
    road = row_road | col_road
    return road, row_road & col_road, arrivals


def _turn(heading, turn):
    dr, dc = heading
    if turn == _RIGHT:  # clockwise on screen (row axis points down)
        return (dc, -dr)
    if turn == _LEFT:
        return (-dc, dr)
    return heading


def _trace(road, junction, start, heading, turns):
    """Cells of the route from ``start`` taking ``turns`` at successive junctions (then straight),
    and the number of junctions it met."""
    h, w = road.shape
    path, pos, turns, met = [start], start, list(turns), 0

    def advance(p, d):
        return (p[0] + d[0], p[1] + d[1])

    while True:
        nxt = advance(pos, heading)
        if not (0 <= nxt[0] < h and 0 <= nxt[1] < w):
            return path, met
        if not road[nxt]:
            raise RuntimeError(f"route left the road at {nxt}")  # a layout bug, never user input
        if junction[nxt] and not junction[pos]:
            met += 1
            turn = turns.pop(0) if turns else _STRAIGHT
            path.append(nxt)
            pos = nxt
            if turn == _RIGHT:
                heading = _turn(heading, _RIGHT)
            elif turn == _LEFT:  # one more cell straight, turn, one cell across
                pos = advance(pos, heading)
                path.append(pos)
                heading = _turn(heading, _LEFT)
                pos = advance(pos, heading)
                path.append(pos)
            continue
        path.append(nxt)
        pos = nxt


def build_routes(difficulty: str, dim: int):
    """All routes of a layout: list of [L, 2] int arrays, and the route ids per arrival point."""
    road, junction, arrivals = _layout(difficulty, dim)
    routes, per_arrival = [], []
    for start, heading in arrivals:
        ids = []
        if difficulty == "easy":
            choices = [(_STRAIGHT,)]
        else:
            second = (_STRAIGHT, _RIGHT, _LEFT) if difficulty == "hard" else (_STRAIGHT,)
            choices = [(t1, t2) for t1 in (_STRAIGHT, _RIGHT, _LEFT) for t2 in second]
        seen_single = set()
        for turns in choices:
            if turns[0] in seen_single:
                continue  # the first turn leaves the grid: its second turn is never taken
            path, met = _trace(road, junction, start, heading, turns)
            if met <= 1 and len(turns) > 1:
                seen_single.add(turns[0])
            ids.append(len(routes))
            routes.append(np.array(path, dtype=np.int64))
        per_arrival.append(ids)
    return routes, per_arrival, road


class TrafficJunctionEnv(NumpyRNGState, MultiAgentVectorEnv):
    """``num_envs`` Traffic Junction games stepped together; see the module docstring (the card).

    Args:
        config (TrafficJunctionConfig): the settings.
        num_envs (int): batch size B. (default: :obj:`1`)
        seed (int, optional): seed of the batch's random generator. (default: :obj:`None`)

    Shapes:
        - **obs:** [B, N, D] float32 with N = ``max_cars``
        - **actions:** [B, N] int in ``[0, 2)``; **rewards:** [B, N] float32
    """

    name = "traffic_junction"
    action_names = ("gas", "brake")

    def __init__(self, config: TrafficJunctionConfig, num_envs: int = 1, seed: int | None = None):
        self.config = config
        self.num_envs = check_count("num_envs", num_envs)
        self.num_agents = config.max_cars
        self.num_actions = 2
        dim, v = config.dim, config.vision
        self._build_routes()
        n_loc = {"easy": 2 * dim - 1, "medium": 4 * dim + 1, "hard": 8 * dim + 1}[config.difficulty]
        self.n_loc = n_loc
        self.vocab = n_loc + 2
        self.outside_index, self.car_index = n_loc, n_loc + 1
        self.window = 2 * v + 1
        self.obs_dim = 2 + self.window ** 2 * self.vocab
        self._build_cell_tables()
        self._rng = np.random.default_rng(seed)
        self._init_state()

    def _build_routes(self) -> None:
        """The routes of the difficulty, and the ones starting at each arrival point."""
        config = self.config
        routes, per_arrival, road = build_routes(config.difficulty, config.dim)
        self.routes, self.arrival_routes, self.road = routes, per_arrival, road
        self.num_routes = len(routes)
        counts = {len(ids) for ids in per_arrival}
        if len(counts) != 1:  # the vectorised route draw needs equal counts
            raise RuntimeError(f"arrival points have different route counts {counts}")
        self._routes_per_arrival = counts.pop()
        self._arrival_first = np.array([ids[0] for ids in per_arrival], dtype=np.int64)  # [P]
        self.num_arrivals = len(per_arrival)

    def _build_cell_tables(self) -> None:
        """Lookup tables on the grid padded by ``vision`` cells: route cells, cell classes,
        window offsets, static observation columns and cell positions."""
        routes, road, v = self.routes, self.road, self.config.vision
        side = self.config.dim + 2 * v
        self._side = side
        # route cells as flat indices into the padded grid, [R, Lmax]
        self.route_len = np.array([len(r) for r in routes], dtype=np.int64)
        lmax = int(self.route_len.max())
        self._route_cell = np.zeros((self.num_routes, lmax), dtype=np.int64)
        for k, r in enumerate(routes):
            self._route_cell[k, : len(r)] = (r[:, 0] + v) * side + r[:, 1] + v
        cell_class = np.full((side, side), self.outside_index, dtype=np.int64)
        rr, cc = np.nonzero(road)  # row-major numbering of the road cells
        cell_class[rr + v, cc + v] = np.arange(rr.size)
        self._cell_class = cell_class.ravel()
        dy, dx = np.divmod(np.arange(self.window ** 2), self.window)
        # offset from a car's padded cell to each window cell
        self._win_offset = (dy - v) * side + (dx - v)
        # The static part of an observation (a location one-hot or off-road flag per window cell)
        # depends only on the car's cell: its K columns per road cell, so observing a car is
        # K + K + 2 scattered writes into a zeroed row.
        K = self.window ** 2
        road_padded = (rr + v) * side + cc + v  # [n_road] padded cell of each road cell
        classes = self._cell_class[road_padded[:, None] + self._win_offset]  # [n_road, K]
        self._static_columns = 2 + np.arange(K) * self.vocab + classes  # [n_road, K]
        self._car_columns = 2 + np.arange(K) * self.vocab + self.car_index  # car count of each window cell
        # (row, col) of every padded cell as float32 pairs, for info["positions"]: viewed as one
        # int64 per cell, so that a step's positions are one 1-D take (~3 us at B=64, N=10)
        pr, pc = np.divmod(np.arange(side * side), side)
        self._cell_rc = np.stack([pr - v, pc - v], axis=-1).astype(np.float32).view(np.int64).ravel()
        self._origin_cell = v * side + v  # the padded cell of grid cell (0, 0): empty slots
        road_number = np.full(side * side, -1, dtype=np.int64)
        road_number[road_padded] = np.arange(rr.size)
        self._route_road = road_number[self._route_cell]  # [R, Lmax] road-cell number

    def _init_state(self) -> None:
        """Per-slot and per-episode state arrays, empty, and the observation pool."""
        B, N = self.num_envs, self.num_agents
        self._pool = ArrayPool((B, N, self.obs_dim))  # the per-step obs and final_obs arrays
        self.alive = np.zeros((B, N), dtype=bool)
        self.route = np.zeros((B, N), dtype=np.int64)
        self.route_pos = np.zeros((B, N), dtype=np.int64)
        self.wait = np.zeros((B, N), dtype=np.int64)
        self.last_act = np.zeros((B, N), dtype=np.int64)
        self.t = np.zeros(B, dtype=np.int64)
        self.failed = np.zeros(B, dtype=bool)
        self.episode_return = np.zeros(B, dtype=np.float64)
        self._started = False

    # ----------------------------------------------------------------- state and observation
    def _clear(self, rows: np.ndarray) -> None:
        for arr in (self.alive, self.route, self.route_pos, self.wait, self.last_act):
            arr[rows] = 0
        self.t[rows] = 0
        self.failed[rows] = False
        self.episode_return[rows] = 0.0

    def _car_cells(self) -> np.ndarray:
        """Padded-grid cell of every slot [B, N] (meaningful where alive)."""
        pos = np.minimum(self.route_pos, self.route_len.take(self.route) - 1)
        return self._route_cell.take(self.route * self._route_cell.shape[1] + pos)  # flat take: fast

    def _positions(self, cells: np.ndarray | None = None) -> np.ndarray:
        """``info["positions"]``: the (row, col) of each car [B, N, 2] float32, 0 where no car is
        (a new array). ``cells``: ``_car_cells()`` where the caller has it, else computed; its
        values in slots that are not alive do not matter."""
        if cells is None:
            cells = self._car_cells()
        B, N = self.num_envs, self.num_agents
        pairs = self._cell_rc.take(np.where(self.alive, cells, self._origin_cell))  # [B, N], new
        return pairs.view(np.float32).reshape(B, N, 2)

    def _observe(self, rows: np.ndarray) -> np.ndarray:
        """Observations [R, N, D] of the environments ``rows`` (an int index array), new array."""
        obs = np.zeros((rows.size, self.num_agents, self.obs_dim), dtype=np.float32)
        self._write_obs(obs.reshape(-1), rows, np.arange(rows.size))
        return obs

    def _write_obs(self, flat: np.ndarray, rows: np.ndarray, slots: np.ndarray) -> list[np.ndarray]:
        """Write the observations of the environments ``rows`` (sorted, distinct) into ``flat``
        (a zeroed [*, N, D] array, flattened) at the environment positions ``slots``; return the
        flat indices written (for :meth:`ArrayPool.record`: cars outside the system stay zero,
        so only these entries need clearing when the array comes back)."""
        N, D, K = self.num_agents, self.obs_dim, self.window ** 2
        cells = self._side * self._side
        every = rows.size == self.num_envs  # rows is arange(B): no row gathers needed

        def of(state):  # [R * N] the state of the cars of rows
            return state.reshape(-1) if every else state[rows].reshape(-1)

        car_id = np.flatnonzero(of(self.alive))  # [M] local b * N + n of the cars in the system
        if not car_id.size:
            return []
        b = car_id // N
        # one flat index per written value (1-D take / fancy indexing is the fast path)
        row = (slots[b] * N + car_id % N) * D  # [M] offset of each car's row
        route = of(self.route).take(car_id)  # [M]
        # [M] flat index of (route, route_pos) into the [routes, Lmax] tables
        at = route * self._route_cell.shape[1] + of(self.route_pos).take(car_id)
        head = np.concatenate((row, row + 1))  # last action, route id
        flat[head] = np.concatenate((of(self.last_act).take(car_id) / (self.num_actions - 1),
                                     route / max(self.num_routes - 1, 1)))
        static = (row[:, None] + self._static_columns.take(self._route_road.take(at), axis=0)).reshape(-1)
        flat[static] = 1.0
        car_flat = b * cells + self._route_cell.take(at)  # [M] padded cell of each car
        count = np.bincount(car_flat, minlength=rows.size * cells)  # cars per padded cell
        # most window cells hold no car: write (and later clear) only the nonzero counts
        near = count.take((car_flat[:, None] + self._win_offset).reshape(-1))  # [M * K]
        hit = (near > 0).nonzero()[0]  # (on a bool mask: 3x faster than on the ints)
        car = row[hit // K] + self._car_columns[hit % K]
        flat[car] = near[hit]
        return [head, static, car]

    def get_state(self) -> dict:
        """Copies of the state arrays: ``alive``, ``route``, ``route_pos``, ``wait``, ``last_act``
        (each [B, N]), ``t`` and ``failed`` ([B])."""
        names = ("alive", "route", "route_pos", "wait", "last_act", "t", "failed")
        return {k: getattr(self, k).copy() for k in names}

    def set_state(self, alive=None, route=None, route_pos=None, wait=None, last_act=None, t=None,
                  failed=None) -> np.ndarray:
        """Replace parts of the state (for tests and demos) and return the observation [B, N, D].

        ``route`` holds route ids in ``[0, num_routes)``, ``route_pos`` the index of the car's
        cell along its route (``< route_len[route]``)."""
        B, N = self.num_envs, self.num_agents
        for name, value, shape, dtype in (
            ("alive", alive, (B, N), bool), ("route", route, (B, N), np.int64),
            ("route_pos", route_pos, (B, N), np.int64), ("wait", wait, (B, N), np.int64),
            ("last_act", last_act, (B, N), np.int64), ("t", t, (B,), np.int64),
            ("failed", failed, (B,), bool),
        ):
            if value is not None:
                arr = np.asarray(value)
                if arr.shape != shape:
                    raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
                getattr(self, name)[...] = arr.astype(dtype)
        if self.route.min() < 0 or self.route.max() >= self.num_routes:
            raise ValueError(f"route: expected ids in [0, {self.num_routes})")
        if np.any(self.route_pos < 0) or np.any(self.route_pos >= self.route_len[self.route]):
            raise ValueError("route_pos: expected 0 <= route_pos < route_len[route]")
        self._started = True
        return self._observe(np.arange(B))

    # ----------------------------------------------------------------------- the API
    def reset(self, seed: int | None = None):
        rows = self._restart(seed, self._clear)
        return self._observe(rows), {"alive": self.alive.copy(), "positions": self._positions()}

    def _add_cars(self) -> np.ndarray | None:
        """Arrivals: each arrival point adds a car with probability p_arrive, in arrival-point
        order while slots are free; the k-th new car takes the k-th free slot (lowest first).
        Returns the [B, N] mask of the slots that received a car (``None``: no arrival)."""
        B, N, P = self.num_envs, self.num_agents, self.num_arrivals
        u_arrive = self._rng.random((B, P))
        u_route = self._rng.random((B, P))
        want = u_arrive < self.config.p_arrive
        free = N - self.alive.sum(axis=1)  # [B]
        accepted = want & (np.cumsum(want, axis=1) <= free[:, None])  # [B, P]
        n_new = accepted.sum(axis=1)  # [B]
        # Env-major flat positions of the accepted arrivals and of the slots that receive a car
        # pair up one to one: env b has n_new[b] of each, both in ascending order (arrival-point
        # order, lowest free slot first). No sort or take_along_axis needed.
        arrivals = np.flatnonzero(accepted)  # [A] b * P + p
        if not arrivals.size:
            return None
        dead = ~self.alive
        gets = dead & (np.cumsum(dead, axis=1) <= n_new[:, None])  # [B, N]
        slots = np.flatnonzero(gets)  # [A] b * N + n
        choice = np.minimum((u_route.reshape(-1).take(arrivals) * self._routes_per_arrival).astype(np.int64),
                            self._routes_per_arrival - 1)
        self.alive |= gets
        self.route.reshape(-1)[slots] = self._arrival_first.take(arrivals % P) + choice  # views: contiguous
        for state in (self.route_pos, self.wait, self.last_act):
            state.reshape(-1)[slots] = 0
        return gets

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        cfg, B = self.config, self.num_envs
        act = check_actions(actions, B, self.num_agents, self.num_actions)
        alive = self.alive
        self.wait += alive
        np.copyto(self.last_act, act, where=alive)  # in place: no temporaries
        gas = alive & (act == 0)
        # drove past the route's last cell
        leaving = self.route_pos + gas >= self.route_len.take(self.route)
        staying = ~leaving
        self.route_pos += gas & staying
        self.alive = alive & staying
        self.wait *= staying
        arrived = self._add_cars()

        # collisions: cars sharing a cell after the moves and arrivals, counted for each car
        cells = self._side * self._side
        car_cells = self._car_cells()  # [B, N] (also the positions of info, below)
        car_flat = np.arange(B)[:, None] * cells + car_cells  # [B, N]
        count = np.bincount(car_flat[self.alive], minlength=B * cells)
        collided = self.alive & (count.take(car_flat) > 1)
        rewards = np.where(
            self.alive, cfg.time_penalty * self.wait + cfg.collision_penalty * collided, 0.0
        ).astype(np.float32)
        self.failed |= collided.any(axis=1)
        self.t += 1
        self.episode_return += rewards.sum(axis=1, dtype=np.float64)

        truncated = done = self.t >= cfg.max_steps
        terminated = np.zeros(B, dtype=bool)
        # obs and final_obs differ only in the rows that reset below; when none does, they are
        # one array (no copy of a multi-megabyte array on most steps)
        obs, final_obs, any_done = pooled_step_obs(self._pool, self._write_obs, truncated)
        info = episode_info(final_obs, self.alive.copy(), truncated, truncated & ~self.failed, self.t,
                            self.episode_return)
        info["collisions"] = collided
        if any_done:
            rows = np.flatnonzero(truncated)
            self._clear(rows)
            pooled_write_rows(self._pool, self._write_obs, obs, rows)
            if arrived is not None:
                arrived[rows] = False  # a finished row starts a new episode (with no car)
        info["alive"] = self.alive.copy()
        info["arrived"] = arrived if arrived is not None else np.zeros_like(self.alive)
        # the cells of the returned obs: the resets above emptied their rows (alive false: 0)
        info["positions"] = self._positions(car_cells)
        return obs, rewards, terminated, truncated, info

    # ----------------------------------------------------------------------- rendering
    def render(self, mode: str = "rgb_array", index: int = 0):
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected an int in [0, {self.num_envs}), got {index}")
        dim, v, side = self.config.dim, self.config.vision, self._side
        alive = self.alive[index]
        flat = self._car_cells()[index][alive]
        rows, cols = flat // side - v, flat % side - v
        count = np.zeros((dim, dim), dtype=np.int64)
        np.add.at(count, (rows, cols), 1)
        brake = np.zeros((dim, dim), dtype=bool)
        brake[rows, cols] = self.last_act[index][alive] == 1
        if mode == "ansi":
            labels = np.where(self.road, "_", " ").astype(object)
            labels[count == 1] = "<>"
            labels[(count == 1) & brake] = "<b>"
            labels[count > 1] = "*"
            return text_grid(labels) + f"\nt={self.t[index]} cars={int(alive.sum())} failed={bool(self.failed[index])}"
        if mode == "rgb_array":
            colors = color_array((dim, dim), "outside")
            colors[self.road] = COLORS["road"]
            colors[count == 1] = COLORS["car"]
            colors[(count == 1) & brake] = COLORS["car_brake"]
            colors[count > 1] = COLORS["collision"]
            return rgb_grid(colors)
        raise ValueError(f"mode: expected 'ansi' or 'rgb_array', got {mode!r}")


    def render_legend(self) -> tuple:
        """What the colours of ``render("rgb_array")`` mean."""
        return tuple((label, COLORS[key]) for label, key in (
            ("road", "road"), ("car (gas)", "car"), ("car (braked)", "car_brake"),
            ("collision", "collision")))

def make_traffic_junction(num_envs: int = 1, seed: int | None = None, **overrides) -> TrafficJunctionEnv:
    """Build a batch of Traffic Junction games. ``difficulty`` (default ``"easy"``) picks the
    defaults of ``dim``, ``max_cars``, ``p_arrive`` and ``max_steps`` from ``LEVELS``; other
    ``overrides`` are ``TrafficJunctionConfig`` fields."""
    difficulty = overrides.get("difficulty", "easy")
    if difficulty not in LEVELS:
        raise ValueError(f"difficulty: expected one of {sorted(LEVELS)}, got {difficulty!r}")
    config = configure(TrafficJunctionConfig, {**LEVELS[difficulty], **overrides})
    return TrafficJunctionEnv(config, num_envs=num_envs, seed=seed)
