"""Highway Junction: the Traffic Junction task on highway-env's continuous intersection.

Environment card
----------------
**Scene.** highway-env 1.12.1's four-way intersection (``intersection-v0`` road network: four
arms, each with one incoming and one outgoing lane, 100 m access roads, connector lanes for
left, straight and right). There is no background traffic: every car is an agent.

**Agents.** ``n_max`` car slots (default 10). Each step, each of the 4 arrival points (the
incoming lanes, ``spawn_distance`` m before the junction) receives a new car with probability
``p_arrive``, if a slot is free and the entry is clear: no car within ``spawn_clearance`` m of the
spawn point along that lane (stock highway-env instead puts controlled car ``i`` on lane
``i % 4``, so with more than four cars some start overlapping and crash at once). A new car enters
at ``entry_speed`` with a uniformly drawn route (0 left, 1 straight, 2 right). A car leaves when it
is ``exit_distance`` m down its exit lane, or when it crashes; its slot is then masked
(``info["alive"]`` false, zero observation, zero reward) and can take a new car from the next
step on (never in the step it was freed, so a slot's mask always drops between two cars).
``info["arrived"]`` marks the slots that received a car in the step (cars put in by hand with
``place_car`` between steps are not reported).

**Actions** (``Discrete(len(action_speeds))``, longitudinal only). Action ``k`` sets the car's
target speed to ``action_speeds[k]``; the default ``(9.0, 0.0)`` m/s gives 0 = gas, 1 = brake,
the grid task's order. highway-env's speed controller tracks it,
:math:`a = (v^* - v)/\\tau`, :math:`\\tau = 0.6` s (brake: 9 m/s to 0.5 m/s in 1.7 s, about
5.4 m), and its lateral controller steers along the route: the agent never steers.

**Observation** (``Box(D)``, float32, per car, ego frame for neighbours):

.. math::
    o_i = [\\underbrace{v_i / v_{max},\\ x_i / 100,\\ y_i / 100,\\ \\cos h_i,\\ \\sin h_i,\\ \\tau_i / T}_{\\text{ego (6)}},
    \\ \\text{onehot}(\\text{route}_i)\\ (3),\\ \\text{onehot}(a_i^{t-1})\\ (A),
    \\ \\{p,\\ \\Delta x / R,\\ \\Delta y / R,\\ \\Delta v_x / v_{max},\\ \\Delta v_y / v_{max},
    \\ \\cos \\Delta h,\\ \\sin \\Delta h\\}_{k=1..K}]

with the ``K = vision_count`` nearest cars within ``R = vision_radius`` m, nearest first, their
offsets rotated into car ``i``'s heading frame (``p`` = 1 for a present neighbour, rows of
zeros pad; :math:`\\tau_i` steps on the road, :math:`T` = ``max_trip_steps``, or ``max_steps``
if 0). :math:`D = 9 + A + 7K` (53 by default). The last action is zero before a car's first
step. With ``turn_signals=True`` (v2) each neighbour row also ends with
:math:`\\text{onehot}(\\text{route}_j)` (3), the route that car :math:`j` will take, as a
driver reads a turn signal: :math:`D = 9 + A + 10K` (71 by default).

**Rewards** (per car present during the step, as in the grid Traffic Junction):

.. math::
    r_i^t = -\\text{time\\_penalty} \\cdot \\tau_i^t - \\text{collision\\_penalty} \\cdot
    \\mathbb{1}[\\text{car } i \\text{ crashed in step } t]
    - \\text{timeout\\_penalty} \\cdot \\mathbb{1}[\\tau_i^t = \\text{max\\_trip\\_steps}]

where :math:`\\tau_i^t \\geq 1` counts the steps since the car entered. Cars not present get 0.
A car still on the road ``max_trip_steps`` decisions after it entered (default 30 = 15 s; a car
that never brakes leaves after 15, 16 or 17: right, left, straight) has *timed out*: it loses
``timeout_penalty`` once and drives on.

**Termination.** None early: an episode lasts ``max_steps`` decisions (``truncated`` at the
limit; ``terminated`` is always false). Success = no collision and no timeout in the whole
episode, so a policy that keeps every car waiting fails as surely as one that crashes
(``max_trip_steps=0`` gives v0's success, no collision only). Per step and environment,
``info["collisions"]`` [B] counts the cars that crashed, ``info["timeouts"]`` [B] the cars that
timed out, ``info["exits"]`` [B] the cars that left through their exit (the throughput).

**Positions.** ``info["positions"]`` (float32 [B, N, 2], in the info of ``reset()`` and of every
``step()``): each car's ``(x, y)`` in metres in highway-env's world frame (the
junction's centre at the origin; ``car_state()["position"]``, the ego ``x / 100, y / 100`` of the
observation), where the cars are in the returned observation: after the step's moves, exits,
crashes and arrivals, and in a row that finished in the step, the new episode's first cars.
Empty slots (``info["alive"]`` false) hold ``(0, 0)``, the junction's centre: mask them out with
``alive``. A new array each call.

**Differences from the grid task (IC3Net/MAGIC).** Continuous kinematics instead of cells;
colliding cars are removed from the road at the end of the step of the crash (penalised once;
in the grid they drive on and are penalised every step they overlap); arrivals need a clear
entry; a freed slot waits one step.

**Physics.** highway-env's kinematic bicycle model, lane-following and speed controllers and
rectangle collision test, stepped for all cars of all B junctions at once in numpy
(``magicgnn.envs.highway_sim.VectorJunctionPhysics``, lane geometry read from
highway-env's road network). The tests check it against highway-env's own car objects stepped
one by one (``tests/envs/highway_reference.py``): the same trajectories, crashes, arrivals and
observations over 1,000 random steps. Rendering uses highway-env's graphics (the arrays are
copied into car objects for a frame only). Cars must leave before the end of their exit lane
(``exit_distance`` at most 100 m - 2.5 m - one decision's travel): the physics follows a car's
route lanes only.

**Speed settings** (see docs/envs/highway_junction.md for measurements). Defaults differ from
highway-env's ``intersection-v0`` (15 Hz physics, 1 Hz decisions): 10 Hz physics and 2 Hz
decisions.

Version history: v2 (``turn_signals=True``; off by default, so v1 is unchanged): neighbours'
routes in the observation. v1: cars time out (``max_trip_steps``, ``timeout_penalty``) and
success needs no timeout; ``info["timeouts"]``, ``info["exits"]``. v0: success = no collision,
which a policy that never moves meets (docs/results.md, "Highway junction").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._optional import require
from .base import MultiAgentVectorEnv, check_actions, check_count, configure, episode_info

ROUTE_NAMES = ("left", "straight", "right")
NUM_ARMS = 4  # arrival points
CAR_LENGTH = 5.0  # [m] highway-env's Vehicle.LENGTH
LANE_WIDTH = 4.0  # [m] highway-env's AbstractLane.DEFAULT_WIDTH
JUNCTION_HALF_WIDTH = 11.0  # [m] centre to the end of an incoming lane in highway-env
ACCESS_LENGTH = 100.0  # [m] length of highway-env's incoming and exit lanes
POSITION_SCALE = 100.0  # [m] divides absolute ego positions in the observation
EGO_FEATURES = 6
NEIGHBOUR_FEATURES = 7
PHYSICS = ("vectorized",)


@dataclass(frozen=True)
class HighwayJunctionConfig:
    """Settings of :class:`HighwayJunctionEnv`; build with ``configure`` (unknown keys raise)."""

    n_max: int = 10  # car slots, the number of agents N
    p_arrive: float = 0.1  # probability that a car arrives at each of the 4 entries per step
    max_steps: int = 40  # [steps] episode length (20 s at 2 Hz)
    simulation_frequency: int = 10  # [Hz] physics frames per second (highway-env default 15)
    policy_frequency: int = 2  # [Hz] decisions per second (highway-env default 1)
    action_speeds: tuple[float, ...] = (9.0, 0.0)  # [m/s] target speed of each action
    entry_speed: float = 9.0  # [m/s] speed of a newly arrived car
    spawn_distance: float = 30.0  # [m] distance of the spawn point before the junction
    spawn_clearance: float = 15.0  # [m] free distance (centre to centre) needed to spawn
    exit_distance: float = 20.0  # [m] a car leaves this far down its exit lane
    time_penalty: float = 0.01  # reward per step and per step since entry (negated)
    collision_penalty: float = 10.0  # reward lost by each car in a crash
    max_trip_steps: int = 30  # [steps] a car still on the road this long has timed out (0: never)
    timeout_penalty: float = 10.0  # reward lost once by a car when it times out
    vision_count: int = 6  # K: nearest cars in the observation
    vision_radius: float = 40.0  # [m] R: farther cars are not observed
    turn_signals: bool = False  # v2: each neighbour row also shows onehot(its route) (3)
    render_size: int = 600  # [px] side of RGB frames
    physics: str = "vectorized"  # the one physics (numpy, all cars at once); see __post_init__

    def __post_init__(self):
        def need(ok: bool, name: str, expected: str):
            if not ok:
                raise ValueError(f"{name}: expected {expected}, got {getattr(self, name)!r}")

        def is_int(x):
            return isinstance(x, (int, np.integer)) and not isinstance(x, bool)

        need(is_int(self.n_max) and self.n_max >= 1, "n_max", "an int >= 1")
        need(0.0 <= self.p_arrive <= 1.0, "p_arrive", "a probability in [0, 1]")
        need(is_int(self.max_steps) and self.max_steps >= 1, "max_steps", "an int >= 1")
        need(is_int(self.simulation_frequency) and self.simulation_frequency >= 1,
             "simulation_frequency", "an int >= 1 [Hz]")
        need(is_int(self.policy_frequency) and self.policy_frequency >= 1
             and self.simulation_frequency % self.policy_frequency == 0,
             "policy_frequency", "an int >= 1 [Hz] dividing simulation_frequency")
        speeds = tuple(float(v) for v in self.action_speeds)
        object.__setattr__(self, "action_speeds", speeds)
        need(len(speeds) >= 2 and all(0.0 <= v <= 40.0 for v in speeds), "action_speeds",
             "at least two target speeds in [0, 40] m/s")
        need(0.0 <= self.entry_speed <= 40.0, "entry_speed", "a speed in [0, 40] m/s")
        need(CAR_LENGTH / 2 <= self.spawn_distance <= ACCESS_LENGTH - CAR_LENGTH / 2,
             "spawn_distance", f"a distance in [{CAR_LENGTH / 2}, {ACCESS_LENGTH - CAR_LENGTH / 2}] m")
        need(self.spawn_clearance >= CAR_LENGTH, "spawn_clearance",
             f"at least one car length ({CAR_LENGTH} m)")
        need(0.0 <= self.exit_distance <= ACCESS_LENGTH, "exit_distance",
             f"a distance in [0, {ACCESS_LENGTH}] m")
        need(self.time_penalty >= 0.0, "time_penalty", "a value >= 0")
        need(self.collision_penalty >= 0.0, "collision_penalty", "a value >= 0")
        need(is_int(self.max_trip_steps) and self.max_trip_steps >= 0, "max_trip_steps",
             "an int >= 0 [steps] (0: cars never time out)")
        need(self.timeout_penalty >= 0.0, "timeout_penalty", "a value >= 0")
        need(is_int(self.vision_count) and self.vision_count >= 0, "vision_count", "an int >= 0")
        need(self.vision_radius > 0.0, "vision_radius", "a distance > 0 m")
        need(isinstance(self.turn_signals, (bool, np.bool_)), "turn_signals", "a bool")
        need(is_int(self.render_size) and self.render_size >= 64, "render_size", "an int >= 64 px")
        # "physics" names the back end so that a run.json may state it; highway-env's per-object
        # stepping is the tests' reference (tests/envs/highway_reference.py), not a back end.
        need(self.physics in PHYSICS, "physics",
             "'vectorized' (highway-env's car objects, stepped one by one, are the test reference "
             "tests/envs/highway_reference.py, which the vectorised physics matches)")
        # The physics follows a car's route (entry, connector, exit lane) only: a car must leave
        # before the end of its exit lane, where highway-env would pick a next road.
        reach = max(speeds + (self.entry_speed,)) / self.policy_frequency  # [m] per decision
        limit = ACCESS_LENGTH - CAR_LENGTH / 2 - reach
        need(self.exit_distance <= limit, "exit_distance",
             f"at most {limit:g} m (the end of the exit lane minus one decision's travel)")


class HighwayJunctionEnv(MultiAgentVectorEnv):
    """B highway-env intersections, all cars stepped at once in numpy.

    See the module docstring for the task. Per-car state (slot mask, time since entry, route,
    last action, exit-lane geometry) is kept in numpy arrays [B, N]; so are the cars' physical
    states (``magicgnn.envs.highway_sim.VectorJunctionPhysics``, read by ``car_state()``).

    Args:
        config (HighwayJunctionConfig): settings (default: :obj:`HighwayJunctionConfig()`).
        num_envs (int): number of intersections B (default: :obj:`1`).
        seed (int, optional): seed of the first ``reset`` without a seed (default: :obj:`None`).

    Shapes:
        - reset: obs [B, N, D] float32.
        - step: actions [B, N] int -> obs [B, N, D], rewards [B, N] float32,
          terminated [B], truncated [B] bool.
    """

    name = "highway_junction"

    def __init__(self, config: HighwayJunctionConfig | None = None, num_envs: int = 1,
                 seed: int | None = None):
        num_envs = check_count("num_envs", num_envs)
        # lazy: highway-env and pygame only when this env is built; one line if it is missing
        require("highway_env", "highway", "highway_junction (highway-env's road network)")
        self.config = cfg = config if config is not None else HighwayJunctionConfig()
        self.num_envs = int(num_envs)
        self.num_agents = cfg.n_max
        self.num_actions = A = len(cfg.action_speeds)
        # a neighbour's row: 7 kinematic features, then its route onehot with turn signals (v2)
        self._neighbour_features = NEIGHBOUR_FEATURES + len(ROUTE_NAMES) * bool(cfg.turn_signals)
        self.obs_dim = EGO_FEATURES + len(ROUTE_NAMES) + A + self._neighbour_features * cfg.vision_count
        if A == 2 and cfg.action_speeds[1] == 0.0:
            self.action_names = ("gas", "brake")
        else:
            self.action_names = tuple(f"target_{v:g}_mps" for v in cfg.action_speeds)
        self._speeds = np.asarray(cfg.action_speeds)
        self._speed_scale = max(cfg.action_speeds + (cfg.entry_speed,)) or 1.0
        self._trip_scale = float(cfg.max_trip_steps or cfg.max_steps)  # divides tau in obs
        self._build_scene()
        self._seed = seed
        self._rngs: list[np.random.Generator] | None = None
        self._init_state()

    def _build_scene(self) -> None:
        """One highway-env intersection: its road network gives the physics' lane table and the
        entries' geometry, and it draws the frames."""
        from . import highway_sim

        cfg = self.config
        self._render_sim = sim = highway_sim.JunctionSim(
            simulation_frequency=cfg.simulation_frequency,
            policy_frequency=cfg.policy_frequency,
            render_size=cfg.render_size,
            render_extent=2.0 * (cfg.spawn_distance + JUNCTION_HALF_WIDTH + CAR_LENGTH),
        )
        sim.reset(seed=0)
        lanes = highway_sim.LaneTable(sim.road.network)
        self._phys = highway_sim.VectorJunctionPhysics(lanes, self.num_envs, self.num_agents)
        # rows of the lane table: [arm, route, (entry, connector, exit)]
        self._route_rows = np.array([[[lanes.index[k] for k in sim.route_lane_indexes(a, r)]
                                      for r in range(len(ROUTE_NAMES))]
                                     for a in range(NUM_ARMS)])
        entry = self._route_rows[:, 0, 0]  # [4]
        self._entry_start, self._entry_dir = lanes.start[entry], lanes.direction[entry]
        self._entry_lat, self._entry_length = lanes.lateral[entry], lanes.length[entry]
        self._entry_width = np.array([sim.road.network.get_lane(sim.entry_lane_index(a)).width
                                      for a in range(NUM_ARMS)])

    def _init_state(self) -> None:
        """Per-slot and per-episode state arrays, empty."""
        B, N = self.num_envs, self.num_agents
        self.alive = np.zeros((B, N), dtype=bool)
        self.tau = np.zeros((B, N), dtype=np.int64)  # steps since entry
        self.route = np.zeros((B, N), dtype=np.int64)
        self.arm = np.zeros((B, N), dtype=np.int64)
        self.last_action = np.full((B, N), -1, dtype=np.int64)  # -1: no action yet
        self._exit_start = np.zeros((B, N, 2))
        self._exit_dir = np.zeros((B, N, 2))
        self._exit_lat = np.zeros((B, N, 2))
        self.t = np.zeros(B, dtype=np.int64)
        self._ep_return = np.zeros(B, dtype=np.float64)
        self._ep_collided = np.zeros(B, dtype=bool)
        self._ep_timed_out = np.zeros(B, dtype=bool)

    # --- episode management ------------------------------------------------------------------
    def _seed_all(self, seed: int | None) -> None:
        children = np.random.SeedSequence(seed).spawn(self.num_envs)
        self._rngs = [np.random.default_rng(c) for c in children]

    def reset(self, seed: int | None = None):
        if seed is not None or self._rngs is None:
            self._seed_all(seed if seed is not None else self._seed)
        self._reset_envs(np.arange(self.num_envs))
        obs = self._observe_all()
        B = self.num_envs
        info = {
            "alive": self.alive.copy(),
            "positions": self._positions(),
            "final_obs": obs.copy(),
            "final_alive": self.alive.copy(),
            "episode_done": np.zeros(B, dtype=bool),
            "episode_success": np.zeros(B, dtype=bool),
            "episode_length": np.zeros(B, dtype=np.int64),
            "episode_return": np.zeros(B, dtype=np.float32),
            "collisions": np.zeros(B, dtype=np.int64),
            "timeouts": np.zeros(B, dtype=np.int64),
            "exits": np.zeros(B, dtype=np.int64),
        }
        return obs, info

    def _clear_episodes(self, rows) -> None:
        """Empty slots and zeroed episode counters for environments ``rows``."""
        self.alive[rows] = False
        self.tau[rows] = 0
        self.last_action[rows] = -1
        self.t[rows] = 0
        self._ep_return[rows] = 0.0
        self._ep_collided[rows] = False
        self._ep_timed_out[rows] = False

    def place_car(self, index: int, arm: int, route: int, distance: float | None = None,
                  speed: float | None = None, slot: int | None = None) -> int:
        """Put a car into environment ``index`` by hand (scripted scenarios, tests), bypassing
        ``p_arrive`` and the clearance check. Returns its slot; it acts from the next ``step``
        (``observe()`` gives the updated observation).

        Args:
            arm (int): entry 0..3. route (int): 0 left, 1 straight, 2 right.
            distance (float): [m] before the junction (default: ``spawn_distance``).
            speed (float): [m/s] initial and target speed (default: ``entry_speed``).
            slot (int): slot to use (default: the first free one).
        """
        cfg = self.config
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected 0 <= index < {self.num_envs}, got {index}")
        if arm not in range(NUM_ARMS):
            raise ValueError(f"arm: expected one of 0..{NUM_ARMS - 1}, got {arm}")
        if route not in range(len(ROUTE_NAMES)):
            raise ValueError(f"route: expected 0 (left), 1 (straight) or 2 (right), got {route}")
        free = np.flatnonzero(~self.alive[index])
        if slot is None:
            if free.size == 0:
                raise ValueError(f"place_car: environment {index} has no free slot")
            slot = int(free[0])
        elif slot not in free:
            raise ValueError(f"slot: expected a free slot of {free.tolist()}, got {slot}")
        distance = cfg.spawn_distance if distance is None else float(distance)
        speed = cfg.entry_speed if speed is None else float(speed)
        self._add_cars(np.array([index]), np.array([slot]), np.array([arm]), np.array([route]),
                       distance, speed)
        return slot

    # --- stepping ----------------------------------------------------------------------------
    def step(self, actions):
        actions = check_actions(actions, self.num_envs, self.num_agents, self.num_actions)
        if self._rngs is None:
            raise RuntimeError("step: call reset() before the first step")
        return self._end_step(*self._move_cars(actions))

    # --- observations ------------------------------------------------------------------------
    def observe(self):
        """The current observation [B, N, D] and alive mask [B, N] (after ``place_car``)."""
        return self._observe_all(), self.alive.copy()

    def _observe_all(self) -> np.ndarray:
        return self._observe_rows(np.arange(self.num_envs))

    # --- episodes, arrivals and moves: every env and car at once -----------------------------
    def _reset_envs(self, rows: np.ndarray) -> None:
        """Empty environments ``rows`` and run their first arrival round."""
        # one draw per reset: the seed of highway-env's scene in the tests' per-object reference
        # (tests/envs/highway_reference.py), so that both give the same episodes from a seed
        for b in rows:
            self._rngs[b].integers(2**31 - 1)
        self._phys.clear(rows)
        self._clear_episodes(rows)
        self._arrivals_rows(rows, np.zeros((len(rows), self.num_agents), dtype=bool))

    def _arrivals_rows(self, rows: np.ndarray, blocked: np.ndarray) -> None:
        """One arrival round in environments ``rows`` (``blocked`` [len(rows), N]: slots freed
        in this step): each entry gets a car with probability p_arrive, in arm order, each taking
        the first free slot, if no car is within the clearance of its spawn point."""
        if len(rows) == 0:
            return
        cfg, phys = self.config, self._phys
        arrive = np.empty((len(rows), NUM_ARMS), dtype=bool)
        routes = np.empty((len(rows), NUM_ARMS), dtype=np.int64)
        for k, b in enumerate(rows):  # each env's own stream, drawn every step: a fixed stream
            rng = self._rngs[b]
            arrive[k] = rng.random(NUM_ARMS) < cfg.p_arrive
            routes[k] = rng.integers(0, len(ROUTE_NAMES), size=NUM_ARMS)
        if not arrive.any():
            return
        # entry clear: no car on the entry lane within spawn_clearance of the spawn point
        delta = phys.pos[rows][:, None, :, :] - self._entry_start[None, :, None, :]  # [E, 4, N, 2]
        s = np.einsum("eand,ad->ean", delta, self._entry_dir)
        lat = np.einsum("eand,ad->ean", delta, self._entry_lat)
        spawn_s = self._entry_length - cfg.spawn_distance  # [4]
        near = (phys.present[rows][:, None, :] & (np.abs(lat) < self._entry_width[None, :, None])
                & (np.abs(s - spawn_s[None, :, None]) < cfg.spawn_clearance))
        candidate = arrive & ~near.any(-1)  # [E, 4]
        free = ~self.alive[rows] & ~blocked  # [E, N]
        order = np.cumsum(candidate, axis=1)  # 1-based rank of each candidate entry
        take = candidate & (order <= free.sum(axis=1)[:, None])
        if not take.any():
            return
        free_slots = np.argsort(~free, axis=1, kind="stable")  # free slots first, in order
        e, arm = np.nonzero(take)  # row-major: arm order within each env
        slot = free_slots[e, order[e, arm] - 1]
        self._add_cars(rows[e], slot, arm, routes[e, arm], cfg.spawn_distance, cfg.entry_speed)

    def _add_cars(self, b, slot, arm, route, distance: float, speed: float) -> None:
        """Cars into slots (b, slot) on entries ``arm`` with routes ``route``, in this order."""
        lanes, phys = self._phys.lanes, self._phys
        rows = self._route_rows[arm, route]  # [K, 3]
        for k in range(len(b)):  # spawn order is road order (collision pairs, ties in views)
            phys.spawn(b[k], slot[k], rows[k], lanes.length[rows[k, 0]] - distance, speed)
        self.alive[b, slot] = True
        self.tau[b, slot] = 0
        self.route[b, slot] = route
        self.arm[b, slot] = arm
        self.last_action[b, slot] = -1
        exit_rows = rows[:, 2]
        self._exit_start[b, slot] = lanes.start[exit_rows]
        self._exit_dir[b, slot] = lanes.direction[exit_rows]
        self._exit_lat[b, slot] = lanes.lateral[exit_rows]

    def _move_cars(self, actions: np.ndarray):
        """Actions in, physics, exits and crashes out, arrivals: ``(rewards [B, N], collisions
        [B], exits [B], was_alive [B, N])`` for :meth:`_end_step`."""
        cfg, phys = self.config, self._phys
        B, N = self.num_envs, self.num_agents
        alive = self.alive
        was_alive = alive.copy()
        phys.target_speed = np.where(alive, self._speeds[actions], phys.target_speed)
        self.last_action = np.where(alive, actions, self.last_action)
        frames = cfg.simulation_frequency // cfg.policy_frequency
        phys.simulate(frames, 1.0 / cfg.simulation_frequency)
        self.tau += alive
        crashed = phys.crashed & alive
        rewards = np.where(alive, -cfg.time_penalty * self.tau - cfg.collision_penalty * crashed,
                           0.0).astype(np.float32)
        delta = phys.pos - self._exit_start
        s = np.einsum("bnd,bnd->bn", delta, self._exit_dir)
        lat = np.einsum("bnd,bnd->bn", delta, self._exit_lat)
        exited = alive & ~crashed & (s >= cfg.exit_distance) & (np.abs(lat) < LANE_WIDTH)
        gone = crashed | exited
        phys.present &= ~gone
        self.alive = alive & ~gone
        self.t += 1
        rows = np.flatnonzero(self.t < cfg.max_steps)
        self._arrivals_rows(rows, gone[rows])
        return (rewards, crashed.sum(axis=1).astype(np.int64),
                exited.sum(axis=1).astype(np.int64), was_alive)

    def _end_step(self, rewards, collisions, exits, was_alive):
        """What follows the cars' moves, exits and arrivals: timeouts, episode bookkeeping, the
        info dict and the same-step autoreset of finished environments.

        A car times out in the step in which it has been on the road ``max_trip_steps`` steps
        (it stays on the road); it loses ``timeout_penalty`` once. Success = no crash and no
        timeout in the episode."""
        cfg = self.config
        timed_out = np.zeros_like(self.alive)
        if cfg.max_trip_steps:  # new arrivals have tau 0, so only cars that were on the road
            timed_out = self.alive & (self.tau == cfg.max_trip_steps)
            rewards -= np.float32(cfg.timeout_penalty) * timed_out
        self._ep_collided |= collisions > 0
        self._ep_timed_out |= timed_out.any(axis=1)
        self._ep_return += rewards.sum(axis=1)
        obs = self._observe_all()
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = self.t >= cfg.max_steps
        done = terminated | truncated
        info = episode_info(obs.copy(), self.alive.copy(), done,
                            done & ~self._ep_collided & ~self._ep_timed_out, self.t,
                            self._ep_return)
        info["collisions"] = collisions
        info["timeouts"] = timed_out.sum(axis=1).astype(np.int64)
        info["exits"] = exits
        info["arrived"] = self.alive & ~was_alive & ~done[:, None]  # (before the resets below)
        finished = np.flatnonzero(done)
        if finished.size:  # same-step autoreset
            self._reset_envs(finished)
            obs[finished] = self._observe_rows(finished)
        info["alive"] = self.alive.copy()
        info["positions"] = self._positions()  # after the resets: those of the returned obs
        return obs, rewards, terminated, truncated, info

    def _positions(self) -> np.ndarray:
        """``info["positions"]``: the cars' ``(x, y)`` [B, N, 2] [m] as a new float32 array, 0 in
        empty slots (the physics' array, cast)."""
        out = np.zeros((self.num_envs, self.num_agents, 2), dtype=np.float32)
        np.copyto(out, self._phys.pos, where=self.alive[..., None])  # (float64 cast to float32)
        return out

    def _observe_rows(self, rows: np.ndarray) -> np.ndarray:
        """Observations [len(rows), N, D] of environments ``rows`` (formula: module docstring);
        neighbours are ordered by distance, ties by road (spawn) order."""
        cfg, phys = self.config, self._phys
        E, N, A, K, R = len(rows), self.num_agents, self.num_actions, cfg.vision_count, cfg.vision_radius
        out = np.zeros((E, N, self.obs_dim), dtype=np.float32)
        alive = self.alive[rows]
        if E == 0 or not alive.any():
            return out
        pos, head, speed = phys.pos[rows], phys.heading[rows], phys.speed[rows]
        c, s = np.cos(head), np.sin(head)  # [E, N]
        ego = np.stack([speed / self._speed_scale, pos[..., 0] / POSITION_SCALE,
                        pos[..., 1] / POSITION_SCALE, c, s,
                        self.tau[rows] / self._trip_scale], axis=-1)  # [E, N, 6]
        col = 0
        out[..., col:col + EGO_FEATURES] = ego * alive[..., None]
        col += EGO_FEATURES
        e, n = np.nonzero(alive)
        out[e, n, col + self.route[rows][e, n]] = 1.0
        col += len(ROUTE_NAMES)
        last = self.last_action[rows]
        e, n = np.nonzero(alive & (last >= 0))
        out[e, n, col + last[e, n]] = 1.0
        col += A
        k = min(K, N - 1)
        if k <= 0:
            return out
        # order the other cars of each env by road order, then sort stably by distance
        perm = np.argsort(phys.rank[rows] + np.where(alive, 0, 2**62), axis=1, kind="stable")
        take = lambda x: np.take_along_axis(x, perm if x.ndim == 2 else perm[..., None], axis=1)  # noqa: E731
        p_pos, p_head, p_speed, p_alive = take(pos), take(head), take(speed), take(alive)
        vel = speed[..., None] * np.stack([c, s], axis=-1)  # [E, N, 2]
        p_vel = p_speed[..., None] * np.stack([np.cos(p_head), np.sin(p_head)], axis=-1)
        d = p_pos[:, None, :, :] - pos[:, :, None, :]  # [E, ego, other, 2]
        dv = p_vel[:, None, :, :] - vel[:, :, None, :]
        ci, si = c[..., None], s[..., None]  # [E, N, 1]
        rel = np.stack([ci * d[..., 0] + si * d[..., 1], -si * d[..., 0] + ci * d[..., 1]], -1)
        rel_v = np.stack([ci * dv[..., 0] + si * dv[..., 1], -si * dv[..., 0] + ci * dv[..., 1]], -1)
        dh = p_head[:, None, :] - head[:, :, None]  # [E, N, N]
        dist = np.linalg.norm(d, axis=-1)
        self_col = perm[:, None, :] == np.arange(N)[None, :, None]
        dist[self_col | ~p_alive[:, None, :] | (dist > R)] = np.inf
        near = np.argsort(dist, axis=2, kind="stable")[..., :k]  # [E, N, k]
        g = lambda x: np.take_along_axis(x, near if x.ndim == 3 else near[..., None], axis=2)  # noqa: E731
        present = np.isfinite(g(dist))
        parts = [present[..., None].astype(np.float64), g(rel) / R,
                 g(rel_v) / self._speed_scale, np.cos(g(dh))[..., None], np.sin(g(dh))[..., None]]
        if cfg.turn_signals:
            p_route = np.broadcast_to(take(self.route[rows])[:, None, :], (E, N, N))
            parts.append(np.eye(len(ROUTE_NAMES))[g(p_route)])
        feat = np.concatenate(parts, axis=-1) * present[..., None]
        out[..., col:col + self._neighbour_features * k] = (feat * alive[..., None, None]).reshape(E, N, -1)
        return out

    def car_state(self) -> dict:
        """Where the cars are: ``position`` [B, N, 2] [m], ``heading`` [B, N] [rad], ``speed``
        [B, N] [m/s] (float64, zeros in empty slots), ``crashed`` [B, N]."""
        m = self.alive
        return {"position": np.where(m[..., None], self._phys.pos, 0.0),
                "heading": np.where(m, self._phys.heading, 0.0),
                "speed": np.where(m, self._phys.speed, 0.0),
                "crashed": self._phys.crashed & m}

    def _scene(self, index: int):
        """The highway-env scene of environment ``index``, rebuilt from the arrays (rendering
        only: the physics keeps no car objects)."""
        from highway_env.vehicle.kinematics import Vehicle

        from .highway_sim import ROUTE_COLOURS

        sim, phys = self._render_sim, self._phys
        cars = []
        for i in np.flatnonzero(self.alive[index])[np.argsort(phys.rank[index, self.alive[index]])]:
            v = Vehicle(sim.road, phys.pos[index, i], heading=float(phys.heading[index, i]),
                        speed=float(phys.speed[index, i]))
            v.color = ROUTE_COLOURS[self.route[index, i]]
            v.crashed = bool(phys.crashed[index, i])
            cars.append(v)
        sim.road.vehicles = cars
        return sim

    # --- rendering ---------------------------------------------------------------------------
    def render(self, mode: str = "rgb_array", index: int = 0):
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected 0 <= index < {self.num_envs}, got {index}")
        if mode == "rgb_array":
            return self._scene(index).render_rgb()
        if mode == "ansi":
            lines = [f"highway_junction env {index}: step {self.t[index]}/{self.config.max_steps}"]
            state = self.car_state()
            for i in np.flatnonzero(self.alive[index]):
                x, y = state["position"][index, i]
                lines.append(
                    f"  car {i}: arm {self.arm[index, i]} {ROUTE_NAMES[self.route[index, i]]:>8}"
                    f"  x={x:7.2f} y={y:7.2f} m  v={state['speed'][index, i]:5.2f} m/s"
                    f"  tau={self.tau[index, i]}"
                )
            return "\n".join(lines)
        raise ValueError(f"mode: expected 'rgb_array' or 'ansi', got {mode!r}")

    def render_pixels(self, index: int = 0) -> np.ndarray:
        """Pixel coordinates (column, row) [N, 2] of each slot's car centre in
        ``render("rgb_array", index)`` (zeros in empty slots): highway-env's view is centred on
        the junction at ``render_size / (2 (spawn_distance + 16 m))`` px per metre."""
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected 0 <= index < {self.num_envs}, got {index}")
        cfg = self.config
        scale = cfg.render_size / (2.0 * (cfg.spawn_distance + JUNCTION_HALF_WIDTH + CAR_LENGTH))
        pos = self.car_state()["position"][index]
        return np.where(self.alive[index][:, None], pos * scale + cfg.render_size / 2, 0.0)

    def render_legend(self) -> tuple:
        """What the colours of ``render("rgb_array")`` mean: each car is drawn in the colour of
        its route."""
        from .highway_sim import ROUTE_COLOURS

        return tuple((f"car turning {name}" if name != "straight" else "car going straight", colour)
                     for name, colour in zip(ROUTE_NAMES, ROUTE_COLOURS))

    def close(self) -> None:
        self._render_sim.close()


def make_highway_junction(num_envs: int = 1, seed: int | None = None, **overrides):
    """Build :class:`HighwayJunctionEnv`; ``overrides`` are fields of
    :class:`HighwayJunctionConfig` (unknown ones raise ``ValueError``)."""
    return HighwayJunctionEnv(configure(HighwayJunctionConfig, overrides), num_envs, seed)


__all__ = ["HighwayJunctionConfig", "HighwayJunctionEnv", "make_highway_junction"]
