"""The highway junction stepped with highway-env's own car objects, one by one: the reference
that the library's vectorised physics (``magicgnn.envs.highway_sim.VectorJunctionPhysics``) is
tested against (same trajectories, crashes, arrivals, observations and frames), and the
per-object rows of ``benchmarks/bench_highway_junction.py``.

:class:`HighwayJunctionReference` is :class:`~magicgnn.envs.highway_junction.HighwayJunctionEnv`
with its five physics hooks replaced (``_reset_envs``, ``_add_cars``, ``_move_cars``,
``_observe_rows``, ``car_state`` / ``_positions``, plus the scene it draws); the task around them
(slots, arrivals, rewards, timeouts, autoreset, info) is the library's. Each environment owns a
highway-env intersection (:class:`ReferenceJunctionSim`) whose cars are highway-env objects:

* ``JunctionVehicle(ControlledVehicle)``: the kinematic bicycle model, lateral lane-following
  and speed controllers;
* ``JunctionRoad(Road)``: ``Road.step``'s rectangle collision test, which sets ``crashed``.

Two speed-ups of this path change bookkeeping only, never the trajectories (a test checks that
the positions are bit-identical with and without them):

* ``fast_collision_check``: the per-pair spherical pre-check of ``handle_collisions`` is done for
  all pairs at once in numpy; the exact polygon test then runs, in the same pair order, only for
  pairs that pass it.
* ``fast_lane_lookup``: a car's current ``lane_index`` is searched among the three lanes of its
  own route instead of all 20 lanes of the network. ``ControlledVehicle`` steers by its *target*
  lane, so the lookup affects only what ``lane_index`` reports (on a crossing it cannot snap to
  another route's lane).

Import it after ``pytest.importorskip("highway_env")``: it imports highway-env at import time.
"""
from __future__ import annotations

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.controller import ControlledVehicle

from magicgnn.envs.base import configure
from magicgnn.envs.highway_junction import (
    CAR_LENGTH,
    EGO_FEATURES,
    JUNCTION_HALF_WIDTH,
    LANE_WIDTH,
    NUM_ARMS,
    POSITION_SCALE,
    ROUTE_NAMES,
    HighwayJunctionConfig,
    HighwayJunctionEnv,
)
from magicgnn.envs.highway_sim import ROUTE_COLOURS, JunctionSim


class JunctionVehicle(ControlledVehicle):
    """A ``ControlledVehicle`` whose lane lookup may be restricted to its own route lanes."""

    route_lane_indexes: list | None = None  # set at spawn: entry, connector and exit lane
    fast_lane_lookup: bool = True

    def on_state_update(self) -> None:
        if not (self.fast_lane_lookup and self.route_lane_indexes and self.road):
            return super().on_state_update()
        network = self.road.network
        distances = [
            network.get_lane(index).distance_with_heading(self.position, self.heading)
            for index in self.route_lane_indexes
        ]
        self.lane_index = self.route_lane_indexes[int(np.argmin(distances))]
        self.lane = network.get_lane(self.lane_index)


class JunctionRoad(Road):
    """``Road`` whose collision pass may pre-filter pairs in numpy (same results, same order)."""

    fast_collision_check: bool = True

    def step(self, dt: float) -> None:
        vehicles = self.vehicles
        if not self.fast_collision_check or len(vehicles) < 2 or self.objects:
            return super().step(dt)
        for vehicle in vehicles:
            vehicle.step(dt)
        pos = np.array([v.position for v in vehicles])  # [M, 2]
        diag = np.array([v.diagonal for v in vehicles])  # [M]
        speed = np.array([v.speed for v in vehicles])  # [M]
        dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)  # [M, M]
        # handle_collisions(i, j) for i < j returns early unless this holds (uses i's speed).
        bound = (diag[:, None] + diag[None, :]) / 2 + speed[:, None] * dt  # [M, M]
        close = np.triu(dist <= bound, k=1)
        for i, j in zip(*np.nonzero(close)):  # row-major, i.e. stock's pair order
            vehicles[i].handle_collisions(vehicles[j], dt)


class ReferenceJunctionSim(JunctionSim):
    """The library's intersection scene, with car objects: it spawns, removes and advances
    :class:`JunctionVehicle` cars on a :class:`JunctionRoad`."""

    def __init__(self, fast_collision_check: bool = True, fast_lane_lookup: bool = True,
                 **kwargs) -> None:
        self.fast_collision_check = fast_collision_check
        self.fast_lane_lookup = fast_lane_lookup
        super().__init__(**kwargs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        if not isinstance(self.road, JunctionRoad):
            self.road = JunctionRoad(network=self.road.network, np_random=self.np_random)
            self.road.fast_collision_check = self.fast_collision_check
        self.road.np_random = self.np_random
        return None, {}

    def spawn(self, arm: int, route: int, distance: float, speed: float) -> JunctionVehicle:
        """Place a car on arm ``arm``'s incoming lane, ``distance`` metres before the junction,
        driving at ``speed`` [m/s] and following route ``route`` (0 left, 1 straight, 2 right)."""
        lane_index = self.entry_lane_index(arm)
        lane = self.road.network.get_lane(lane_index)
        longitudinal = lane.length - distance
        vehicle = JunctionVehicle(
            self.road,
            lane.position(longitudinal, 0.0),
            heading=lane.heading_at(longitudinal),
            speed=speed,
            target_lane_index=lane_index,
            target_speed=speed,
        )
        vehicle.fast_lane_lookup = self.fast_lane_lookup
        lanes = self.route_lane_indexes(arm, route)
        vehicle.route = list(lanes)  # consumed by follow_road as the car advances
        vehicle.route_lane_indexes = lanes
        vehicle.lane_index, vehicle.lane = lane_index, lane
        vehicle.color = ROUTE_COLOURS[route]
        self.road.vehicles.append(vehicle)
        return vehicle

    def entry_is_free(self, arm: int, distance: float, clearance: float) -> bool:
        """True if no car is on arm ``arm``'s incoming lane within ``clearance`` metres
        (centre to centre, along the lane) of the spawn point ``distance`` m before the junction."""
        if not self.road.vehicles:
            return True
        lane = self.road.network.get_lane(self.entry_lane_index(arm))
        delta = np.array([v.position for v in self.road.vehicles]) - lane.start  # [M, 2]
        s = delta @ lane.direction
        lat = delta @ lane.direction_lateral
        near = (np.abs(lat) < lane.width) & (np.abs(s - (lane.length - distance)) < clearance)
        return not bool(near.any())

    def remove(self, vehicle) -> None:
        self.road.vehicles.remove(vehicle)

    def simulate(self) -> None:
        """Advance one decision interval: ``simulation_frequency / policy_frequency`` frames."""
        frames = self.config["simulation_frequency"] // self.config["policy_frequency"]
        dt = 1.0 / self.config["simulation_frequency"]
        for _ in range(frames):
            self.road.act()
            self.road.step(dt)
            self.steps += 1
        self.time += 1.0 / self.config["policy_frequency"]


class HighwayJunctionReference(HighwayJunctionEnv):
    """``highway_junction`` on highway-env's car objects, B intersections one after another
    (``self.sims[b]``, cars ``self.vehicles[b][slot]``). Same arguments as the library env, and
    the two speed-ups of the module docstring."""

    def __init__(self, config: HighwayJunctionConfig | None = None, num_envs: int = 1,
                 seed: int | None = None, fast_collision_check: bool = True,
                 fast_lane_lookup: bool = True):
        super().__init__(config, num_envs, seed)
        cfg = self.config
        self.sims = [ReferenceJunctionSim(
            fast_collision_check=fast_collision_check, fast_lane_lookup=fast_lane_lookup,
            simulation_frequency=cfg.simulation_frequency, policy_frequency=cfg.policy_frequency,
            render_size=cfg.render_size,
            render_extent=2.0 * (cfg.spawn_distance + JUNCTION_HALF_WIDTH + CAR_LENGTH),
        ) for _ in range(self.num_envs)]
        self.vehicles: list[list] = [[None] * self.num_agents for _ in range(self.num_envs)]

    # --- episodes and arrivals ---------------------------------------------------------------
    def _reset_envs(self, rows) -> None:
        for b in rows:
            self.sims[b].reset(seed=int(self._rngs[b].integers(2**31 - 1)))
            self.vehicles[b] = [None] * self.num_agents
            self._clear_episodes(b)
            self._arrivals(b, blocked=np.zeros(self.num_agents, dtype=bool))

    def _arrivals(self, b: int, blocked: np.ndarray) -> None:
        """One arrival round: each entry gets a car with probability p_arrive if a slot is free
        (and was not freed in this step) and the entry is clear."""
        cfg, sim, rng = self.config, self.sims[b], self._rngs[b]
        arrive = rng.random(NUM_ARMS) < cfg.p_arrive  # drawn every step: a fixed RNG stream
        routes = rng.integers(0, len(ROUTE_NAMES), size=NUM_ARMS)
        for arm in np.flatnonzero(arrive):
            free = np.flatnonzero(~self.alive[b] & ~blocked)
            if free.size == 0:
                return
            if sim.entry_is_free(arm, cfg.spawn_distance, cfg.spawn_clearance):
                self._add_car(b, int(free[0]), int(arm), int(routes[arm]),
                              cfg.spawn_distance, cfg.entry_speed)

    def _add_cars(self, b, slot, arm, route, distance: float, speed: float) -> None:
        for k in range(len(b)):
            self._add_car(int(b[k]), int(slot[k]), int(arm[k]), int(route[k]), distance, speed)

    def _add_car(self, b: int, slot: int, arm: int, route: int, distance: float,
                 speed: float) -> None:
        sim = self.sims[b]
        vehicle = sim.spawn(arm, route, distance, speed)
        exit_lane = sim.road.network.get_lane(vehicle.route_lane_indexes[-1])
        self.vehicles[b][slot] = vehicle
        self.alive[b, slot] = True
        self.tau[b, slot] = 0
        self.route[b, slot] = route
        self.arm[b, slot] = arm
        self.last_action[b, slot] = -1
        self._exit_start[b, slot] = exit_lane.start
        self._exit_dir[b, slot] = exit_lane.direction
        self._exit_lat[b, slot] = exit_lane.direction_lateral

    # --- stepping ----------------------------------------------------------------------------
    def _move_cars(self, actions: np.ndarray):
        cfg = self.config
        B, N = self.num_envs, self.num_agents
        rewards = np.zeros((B, N), dtype=np.float32)
        collisions = np.zeros(B, dtype=np.int64)
        exits = np.zeros(B, dtype=np.int64)
        was_alive = self.alive.copy()  # a freed slot is refilled a step later at the earliest
        for b in range(B):
            sim, cars = self.sims[b], self.vehicles[b]
            idx = np.flatnonzero(self.alive[b])
            targets = self._speeds[actions[b, idx]]
            for i, target in zip(idx, targets):  # one attribute per highway-env car object
                cars[i].target_speed = float(target)
            self.last_action[b, idx] = actions[b, idx]
            sim.simulate()
            self.tau[b, idx] += 1
            crashed = np.array([cars[i].crashed for i in idx], dtype=bool)
            exited = self._exited(b, idx) & ~crashed
            rewards[b, idx] = (-cfg.time_penalty * self.tau[b, idx]
                               - cfg.collision_penalty * crashed)
            gone = idx[crashed | exited]
            for i in gone:
                sim.remove(cars[i])
                cars[i] = None
            self.alive[b, gone] = False
            collisions[b], exits[b] = crashed.sum(), exited.sum()
            self.t[b] += 1
            if self.t[b] < cfg.max_steps:
                blocked = np.zeros(N, dtype=bool)
                blocked[gone] = True
                self._arrivals(b, blocked)
        return rewards, collisions, exits, was_alive

    def _exited(self, b: int, idx: np.ndarray) -> np.ndarray:
        """Cars ``idx`` that are at least exit_distance down their exit lane."""
        if idx.size == 0:
            return np.zeros(0, dtype=bool)
        pos = np.array([self.vehicles[b][i].position for i in idx])  # [n, 2]
        delta = pos - self._exit_start[b, idx]  # [n, 2]
        s = np.einsum("nd,nd->n", delta, self._exit_dir[b, idx])
        lat = np.einsum("nd,nd->n", delta, self._exit_lat[b, idx])
        return (s >= self.config.exit_distance) & (np.abs(lat) < LANE_WIDTH)

    # --- observations and state --------------------------------------------------------------
    def _observe_rows(self, rows) -> np.ndarray:
        return np.stack([self._observe(b) for b in rows])

    def _observe(self, b: int) -> np.ndarray:
        """Environment ``b``'s observation [N, D] from its car objects (neighbours in road
        order, then sorted stably by distance)."""
        N = self.num_agents
        out = np.zeros((N, self.obs_dim), dtype=np.float32)
        idx = np.flatnonzero(self.alive[b])
        if idx.size == 0:
            return out
        road_cars = self.sims[b].road.vehicles
        where = {id(v): k for k, v in enumerate(road_cars)}
        ego = np.array([where[id(self.vehicles[b][i])] for i in idx])  # [n] rows of road_cars
        pos = np.array([v.position for v in road_cars])  # [M, 2]
        head = np.array([v.heading for v in road_cars])  # [M]
        speed = np.array([v.speed for v in road_cars])  # [M]
        c, s = np.cos(head[ego])[:, None], np.sin(head[ego])[:, None]  # [n, 1]
        ego_feat = np.stack([speed[ego] / self._speed_scale, pos[ego, 0] / POSITION_SCALE,
                             pos[ego, 1] / POSITION_SCALE, c[:, 0], s[:, 0],
                             self.tau[b, idx] / self._trip_scale], axis=1)  # [n, 6]
        col = 0
        out[idx, col:col + EGO_FEATURES] = ego_feat
        col += EGO_FEATURES
        out[idx, col + self.route[b, idx]] = 1.0
        col += len(ROUTE_NAMES)
        acted = self.last_action[b, idx] >= 0
        out[idx[acted], col + self.last_action[b, idx[acted]]] = 1.0
        col += self.num_actions
        if self.config.vision_count == 0 or len(road_cars) < 2:
            return out
        feat = self._neighbours(b, idx, ego, pos, head, speed)  # [n, k, F]
        out[idx, col:col + feat.shape[1] * feat.shape[2]] = feat.reshape(idx.size, -1)
        return out

    def _neighbours(self, b, idx, ego, pos, head, speed) -> np.ndarray:
        """The neighbour rows [n, k, F] of cars ``idx`` (rows ``ego`` of the road's cars)."""
        cfg = self.config
        R = cfg.vision_radius
        vel = speed[:, None] * np.stack([np.cos(head), np.sin(head)], axis=1)  # [M, 2]
        c, s = np.cos(head[ego])[:, None], np.sin(head[ego])[:, None]  # [n, 1]
        d = pos[None, :, :] - pos[ego][:, None, :]  # [n, M, 2]
        dv = vel[None, :, :] - vel[ego][:, None, :]  # [n, M, 2]
        rel = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
        rel_v = np.stack([c * dv[..., 0] + s * dv[..., 1], -s * dv[..., 0] + c * dv[..., 1]], -1)
        dh = head[None, :] - head[ego][:, None]  # [n, M]
        dist = np.linalg.norm(d, axis=-1)  # [n, M]
        dist[np.arange(idx.size), ego] = np.inf  # not oneself
        dist[dist > R] = np.inf
        k = min(cfg.vision_count, len(pos) - 1)
        near = np.argsort(dist, axis=1, kind="stable")[:, :k]  # [n, k] nearest first
        rows = np.arange(idx.size)[:, None]
        present = np.isfinite(dist[rows, near])  # [n, k]
        parts = [
            present[..., None].astype(np.float64),
            rel[rows, near] / R,
            rel_v[rows, near] / self._speed_scale,
            np.cos(dh[rows, near])[..., None],
            np.sin(dh[rows, near])[..., None],
        ]
        if cfg.turn_signals:
            route_of = np.full(len(pos), -1)  # road car -> its slot's route
            route_of[ego] = self.route[b, idx]
            parts.append(np.eye(len(ROUTE_NAMES) + 1)[route_of[near], :-1])  # -1: zeros
        return np.concatenate(parts, axis=-1) * present[..., None]

    def _positions(self) -> np.ndarray:
        out = np.zeros((self.num_envs, self.num_agents, 2), dtype=np.float32)
        for b, i in zip(*np.nonzero(self.alive)):
            out[b, i] = self.vehicles[b][i].position
        return out

    def car_state(self) -> dict:
        B, N = self.num_envs, self.num_agents
        out = {"position": np.zeros((B, N, 2)), "heading": np.zeros((B, N)),
               "speed": np.zeros((B, N)), "crashed": np.zeros((B, N), dtype=bool)}
        for b, i in zip(*np.nonzero(self.alive)):
            v = self.vehicles[b][i]
            out["position"][b, i] = v.position
            out["heading"][b, i], out["speed"][b, i], out["crashed"][b, i] = v.heading, v.speed, v.crashed
        return out

    def _scene(self, index: int):
        return self.sims[index]

    def close(self) -> None:
        super().close()
        for sim in self.sims:
            sim.close()


def make_reference(num_envs: int = 1, seed: int | None = None, fast_collision_check: bool = True,
                   fast_lane_lookup: bool = True, **overrides) -> HighwayJunctionReference:
    """:class:`HighwayJunctionReference` with ``overrides`` of :class:`HighwayJunctionConfig`,
    as ``make("highway_junction", ...)`` builds the library env."""
    return HighwayJunctionReference(configure(HighwayJunctionConfig, overrides), num_envs, seed,
                                    fast_collision_check, fast_lane_lookup)
