"""highway-env pieces behind ``highway_junction``: one simulated four-way intersection.

This module imports ``highway_env`` (and through it ``pygame``) at import time, so it is only
imported lazily by :mod:`magicgnn.envs.highway_junction` when that environment is built.

What is reused from highway-env 1.12.1 (subclassed or called, never copied):

* the road network of ``IntersectionEnv._make_road`` (four two-lane arms, 100 m access roads,
  right/straight/left connector lanes through the junction);
* ``ControlledVehicle``: kinematic bicycle model, its lateral lane-following controller
  (steering is never exposed to the agent) and its proportional speed controller
  :math:`a = (v^* - v) / \\tau_{acc}`, :math:`\\tau_{acc} = 0.6` s, which tracks the target
  speed chosen by the agent;
* ``Road.step`` / ``RoadObject.handle_collisions``: rectangle-overlap collision detection, which
  sets ``vehicle.crashed``;
* ``RoadGraphics`` / ``WorldSurface``: offscreen pygame drawing for RGB frames.

Two optional speed-ups change bookkeeping only, never the trajectories (a test checks that the
positions are bit-identical with and without them):

* ``fast_collision_check``: the per-pair spherical pre-check of ``handle_collisions`` is done for
  all pairs at once in numpy; the exact polygon test then runs, in the same pair order, only for
  pairs that pass it.
* ``fast_lane_lookup``: a car's current ``lane_index`` is searched among the three lanes of its
  own route instead of all 20 lanes of the network. ``ControlledVehicle`` steers by its *target*
  lane, so the lookup affects only what ``lane_index`` reports (on a crossing it can no longer
  snap to another route's lane).
"""
from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # never open a window
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym
import numpy as np
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.road.road import Road
from highway_env.vehicle.controller import ControlledVehicle

# Route ids and the arm they lead to, from arm ``a`` (highway-env's node numbering:
# ``ir{a}`` -> ``il{(a-1)%4}`` is the right turn, ``il{(a+1)%4}`` the left, ``il{(a+2)%4}`` straight).
ROUTE_NAMES = ("left", "straight", "right")
ROUTE_EXIT_OFFSET = np.array([1, 2, -1])
NUM_ARMS = 4

# Colours per route in renders (left, straight, right).
ROUTE_COLOURS = ((50, 200, 0), (100, 200, 255), (200, 200, 0))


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


class JunctionSim(IntersectionEnv):
    """One intersection with externally controlled cars only (no background traffic).

    The road is a plain ``Road`` (``JunctionRoad``), not highway-env's ``RegulatedRoad``: its
    right-of-way rules set ``target_speed = 0`` on any ``ControlledVehicle`` that is not an
    ``MDPVehicle``, which would override the agents' actions (stock agents are exempt too).

    The agent-facing logic (slots, arrivals, rewards, observations) lives in
    :class:`magicgnn.envs.highway_junction.HighwayJunctionEnv`; this class spawns, removes and
    advances cars and draws frames.

    Args:
        simulation_frequency (int): physics steps per second [Hz].
        policy_frequency (int): decisions per second [Hz]; must divide ``simulation_frequency``.
        fast_collision_check (bool): numpy pre-filter of collision pairs.
        fast_lane_lookup (bool): lane lookup among the car's own route lanes.
        render_size (int): side of the square RGB frame [px].
        render_extent (float): side of the square area drawn, centred on the junction [m].
    """

    def __init__(
        self,
        simulation_frequency: int = 10,
        policy_frequency: int = 2,
        fast_collision_check: bool = True,
        fast_lane_lookup: bool = True,
        render_size: int = 600,
        render_extent: float = 100.0,
    ) -> None:
        self.fast_collision_check = fast_collision_check
        self.fast_lane_lookup = fast_lane_lookup
        super().__init__(
            config={
                "simulation_frequency": simulation_frequency,
                "policy_frequency": policy_frequency,
                "screen_width": render_size,
                "screen_height": render_size,
                "offscreen_rendering": True,
                "scaling": render_size / render_extent,  # [px/m]
            }
        )
        self._surface = None

    # --- highway-env hooks -------------------------------------------------------------------
    def define_spaces(self) -> None:
        """Spaces are defined by the magicgnn wrapper, not by highway-env's observation types."""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Empty the junction (the road network is built once) and reseed its generator."""
        gym.Env.reset(self, seed=seed)  # seeds self.np_random; skips AbstractEnv's own scene
        if self.road is None:
            self._make_road()  # highway-env's RegulatedRoad; keep only its network
            self.road = JunctionRoad(network=self.road.network, np_random=self.np_random)
            self.road.fast_collision_check = self.fast_collision_check
        self.road.vehicles = []
        self.road.np_random = self.np_random
        self.controlled_vehicles = []
        self.time = self.steps = 0
        self.done = False
        return None, {}

    def step(self, action=None):  # pragma: no cover - the wrapper calls simulate()
        raise NotImplementedError("JunctionSim is advanced with simulate(); use HighwayJunctionEnv.step")

    # --- scene edits -------------------------------------------------------------------------
    def entry_lane_index(self, arm: int) -> tuple:
        return (f"o{arm}", f"ir{arm}", 0)

    def route_lane_indexes(self, arm: int, route: int) -> list:
        out = (arm + ROUTE_EXIT_OFFSET[route]) % NUM_ARMS
        return [self.entry_lane_index(arm), (f"ir{arm}", f"il{out}", 0), (f"il{out}", f"o{out}", 0)]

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

    # --- rendering ---------------------------------------------------------------------------
    def render_rgb(self) -> np.ndarray:
        """An offscreen top view of the junction, [H, W, 3] uint8 (no window is opened)."""
        import pygame
        from highway_env.road.graphics import RoadGraphics, WorldSurface

        size = (self.config["screen_width"], self.config["screen_height"])
        if self._surface is None:
            self._surface = WorldSurface(size, 0, pygame.Surface(size))
            self._surface.scaling = self.config["scaling"]
            self._surface.centering_position = [0.5, 0.5]
        surface = self._surface
        surface.move_display_window_to(np.zeros(2))
        RoadGraphics.display(self.road, surface)
        RoadGraphics.display_traffic(self.road, surface, offscreen=True)
        return np.moveaxis(pygame.surfarray.array3d(surface), 0, 1).copy()
