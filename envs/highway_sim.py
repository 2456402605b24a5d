"""highway-env pieces behind ``highway_junction``: one simulated four-way intersection.

This module imports ``highway_env`` (and through it ``pygame``) at import time, so it is only
imported lazily by :mod:`magicgnn.envs.highway_junction` when that environment is built.

What is reused from highway-env 1.12.1 (subclassed or called, never copied):

* the road network of ``IntersectionEnv._make_road`` (four two-lane arms, 100 m access roads,
  right/straight/left connector lanes through the junction);
* ``RoadGraphics`` / ``WorldSurface``: offscreen pygame drawing for RGB frames.

:class:`VectorJunctionPhysics` steps highway-env's car physics for all cars of all junctions at
once in numpy: ``ControlledVehicle``'s kinematic bicycle model, lateral lane-following
controller (steering is never exposed to the agent) and proportional speed controller
:math:`a = (v^* - v) / \\tau_{acc}`, :math:`\\tau_{acc} = 0.6` s, which tracks the target speed
chosen by the agent, and ``Road.step`` / ``RoadObject.handle_collisions``' rectangle-overlap
collision test, with the lane geometry read from the road network's lane objects
(:class:`LaneTable`) and the constants read from highway-env's classes. The tests check it
against highway-env's own car objects stepped one by one (``tests/envs/highway_reference.py``).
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


class JunctionSim(IntersectionEnv):
    """One intersection with externally controlled cars only (no background traffic).

    The road is a plain ``Road``, not highway-env's ``RegulatedRoad``: its right-of-way rules
    set ``target_speed = 0`` on any ``ControlledVehicle`` that is not an ``MDPVehicle``, which
    would override the agents' actions (stock agents are exempt too).

    The agent-facing logic (slots, arrivals, rewards, observations) and the physics live in
    :class:`magicgnn.envs.highway_junction.HighwayJunctionEnv`; this class gives the road network
    and draws frames of the cars put on its road.

    Args:
        simulation_frequency (int): physics steps per second [Hz].
        policy_frequency (int): decisions per second [Hz]; must divide ``simulation_frequency``.
        render_size (int): side of the square RGB frame [px].
        render_extent (float): side of the square area drawn, centred on the junction [m].
    """

    def __init__(
        self,
        simulation_frequency: int = 10,
        policy_frequency: int = 2,
        render_size: int = 600,
        render_extent: float = 100.0,
    ) -> None:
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
            self.road = Road(network=self.road.network, np_random=self.np_random)
        self.road.vehicles = []
        self.road.np_random = self.np_random
        self.controlled_vehicles = []
        self.time = self.steps = 0
        self.done = False
        return None, {}

    def step(self, action=None):  # pragma: no cover - the cars move in VectorJunctionPhysics
        raise NotImplementedError("JunctionSim does not step; use HighwayJunctionEnv.step")

    # --- lanes -------------------------------------------------------------------------------
    def entry_lane_index(self, arm: int) -> tuple:
        return (f"o{arm}", f"ir{arm}", 0)

    def route_lane_indexes(self, arm: int, route: int) -> list:
        out = (arm + ROUTE_EXIT_OFFSET[route]) % NUM_ARMS
        return [self.entry_lane_index(arm), (f"ir{arm}", f"il{out}", 0), (f"il{out}", f"o{out}", 0)]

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


# --- vectorised physics ------------------------------------------------------------------------
# highway-env 1.12's constants (ControlledVehicle, Vehicle, AbstractLane), read from its classes.
TAU_PURSUIT = ControlledVehicle.TAU_PURSUIT  # [s] look-ahead of the lane heading
KP_A = ControlledVehicle.KP_A  # [1/s] speed controller gain
KP_HEADING = ControlledVehicle.KP_HEADING  # [1/s]
KP_LATERAL = ControlledVehicle.KP_LATERAL  # [1/s]
MAX_STEERING_ANGLE = ControlledVehicle.MAX_STEERING_ANGLE  # [rad]
LENGTH = ControlledVehicle.LENGTH  # [m]
WIDTH = ControlledVehicle.WIDTH  # [m]
MAX_SPEED, MIN_SPEED = ControlledVehicle.MAX_SPEED, ControlledVehicle.MIN_SPEED  # [m/s]
DIAGONAL = float(np.sqrt(LENGTH**2 + WIDTH**2))  # [m] RoadObject.diagonal
# Corners of a car in its own frame, in RoadObject.polygon's order (the polygon is closed).
_CORNERS = np.array([[-LENGTH / 2, -WIDTH / 2], [-LENGTH / 2, WIDTH / 2],
                     [LENGTH / 2, WIDTH / 2], [LENGTH / 2, -WIDTH / 2]])


def _not_zero(x: np.ndarray, eps: float = 1e-2) -> np.ndarray:
    """highway_env.utils.not_zero, elementwise: x if |x| > eps, else eps with x's sign (+ at 0)."""
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


def _wrap_to_pi(x: np.ndarray) -> np.ndarray:
    """highway_env.utils.wrap_to_pi: ((x + pi) mod 2 pi) - pi."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi


class LaneTable:
    """The lanes of a highway-env ``RoadNetwork`` as arrays, with their closed forms.

    Read from the lane objects (``StraightLane``, ``CircularLane``; other kinds are refused).
    For lane ``l`` and a world position ``p``:

    * straight (start ``s``, unit direction ``u``, lateral ``n = (-u_y, u_x)``, heading ``h``):
      :math:`\\text{long} = (p - s) \\cdot u`, :math:`\\text{lat} = (p - s) \\cdot n`,
      heading at any ``long`` = ``h``;
    * circular (centre ``c``, radius ``R``, start phase :math:`\\phi_0`, sense ``d`` = +1
      clockwise in highway-env's sense, -1 otherwise): :math:`\\phi = \\phi_0 +
      \\text{wrap}(\\text{atan2}(p - c) - \\phi_0)`, :math:`\\text{long} = d (\\phi - \\phi_0) R`,
      :math:`\\text{lat} = d (R - |p - c|)`, heading :math:`d\\,\\text{long}/R + \\phi_0 + d \\pi/2`;
    * length: straight ``|end - start|``, circular :math:`R (\\phi_1 - \\phi_0) d`.

    Attributes: ``index`` (lane index tuple -> row), and arrays [L] ``circular`` (bool),
    ``length``, ``start``/``direction``/``lateral`` [L, 2], ``heading``, ``center`` [L, 2],
    ``radius``, ``start_phase``, ``sense``.
    """

    def __init__(self, network) -> None:
        from highway_env.road.lane import CircularLane, StraightLane

        rows = [(f, t, i, lane) for f, tos in network.graph.items() for t, lanes in tos.items()
                for i, lane in enumerate(lanes)]
        L = len(rows)
        self.index = {(f, t, i): k for k, (f, t, i, _) in enumerate(rows)}
        self.circular = np.zeros(L, dtype=bool)
        self.length = np.zeros(L)
        self.start, self.direction, self.lateral = np.zeros((L, 2)), np.zeros((L, 2)), np.zeros((L, 2))
        self.heading = np.zeros(L)
        self.center, self.radius = np.zeros((L, 2)), np.ones(L)
        self.start_phase, self.sense = np.zeros(L), np.ones(L)
        for k, (_, _, _, lane) in enumerate(rows):
            self.length[k] = lane.length
            if type(lane) is StraightLane:
                self.start[k], self.direction[k] = lane.start, lane.direction
                self.lateral[k], self.heading[k] = lane.direction_lateral, lane.heading
            elif type(lane) is CircularLane:
                self.circular[k] = True
                self.center[k], self.radius[k] = lane.center, lane.radius
                self.start_phase[k], self.sense[k] = lane.start_phase, lane.direction
            else:
                raise ValueError(f"lane {rows[k][:3]}: expected a StraightLane or CircularLane, "
                                 f"got {type(lane).__name__}")

    def local_coordinates(self, lane: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(longitudinal, lateral) [m] of positions ``pos`` [..., 2] on lanes ``lane`` [...]."""
        delta = pos - self.start[lane]
        u, n = self.direction[lane], self.lateral[lane]
        s_long = delta[..., 0] * u[..., 0] + delta[..., 1] * u[..., 1]
        s_lat = delta[..., 0] * n[..., 0] + delta[..., 1] * n[..., 1]
        dc = pos - self.center[lane]
        phi0, d, R = self.start_phase[lane], self.sense[lane], self.radius[lane]
        phi = phi0 + _wrap_to_pi(np.arctan2(dc[..., 1], dc[..., 0]) - phi0)
        c_long = d * (phi - phi0) * R
        c_lat = d * (R - np.sqrt(dc[..., 0] ** 2 + dc[..., 1] ** 2))
        circ = self.circular[lane]
        return np.where(circ, c_long, s_long), np.where(circ, c_lat, s_lat)

    def heading_at(self, lane: np.ndarray, longitudinal: np.ndarray) -> np.ndarray:
        """Lane heading [rad] at ``longitudinal`` [m] on lanes ``lane``."""
        d = self.sense[lane]
        psi = (d * longitudinal / self.radius[lane] + self.start_phase[lane]) + np.pi / 2 * d
        return np.where(self.circular[lane], psi, self.heading[lane])


class VectorJunctionPhysics:
    """highway-env's car physics for all cars of B junctions at once, in numpy (float64).

    Per frame of ``dt`` seconds, in highway-env's order (``Road.act`` then ``Road.step``):

    1. ``ControlledVehicle.follow_road``: the target lane advances along the route (entry,
       connector, exit) when :math:`\\text{long} > \\text{length} - L/2` on it (``after_end``).
    2. Lateral control (``steering_control``), with :math:`\\nu(v)` = ``not_zero(v)``:
       :math:`h_{ref} = h_{lane}(\\text{long} + v\\,\\tau_p) + \\text{clip}(\\arcsin
       \\text{clip}(-K_{lat}\\,\\text{lat} / \\nu(v), \\pm 1), \\pm\\pi/4)`,
       :math:`\\dot h^* = K_h\\,\\text{wrap}(h_{ref} - h)`,
       :math:`\\delta = \\text{clip}(\\arctan(2 \\tan \\arcsin \\text{clip}(\\tfrac{L}{2\\nu(v)}
       \\dot h^*, \\pm 1)), \\pm\\pi/3)`; speed control :math:`a = K_a (v^* - v)`.
       A crashed car gets :math:`\\delta = 0`, :math:`a = -v` (``clip_actions``).
    3. Kinematic bicycle (``Vehicle.step``): :math:`\\beta = \\arctan(\\tfrac12 \\tan\\delta)`,
       :math:`p \\mathrel{+}= v (\\cos(h+\\beta), \\sin(h+\\beta))\\,dt` (+ a pending impact, which
       marks the car crashed), :math:`h \\mathrel{+}= v \\sin\\beta / (L/2)\\,dt`,
       :math:`v \\mathrel{+}= a\\,dt`.
    4. Collisions (``Road.step`` / ``RoadObject.handle_collisions``), for each pair of cars in
       road order (``rank``, the order cars were spawned in): the spherical pre-check
       :math:`|p_j - p_i| \\le \\text{diag} + v_i\\,dt`, then the separating-axis test of
       ``utils.are_polygons_intersecting`` over the 8 edge normals of both rectangles
       (``intersecting``: both crash; ``will_intersect`` within :math:`dt` at constant velocity:
       each car gets half of the minimum translation as an impact applied next frame, the last
       pair in road order winning).

    State arrays [B, N] (slot-indexed): ``present``, ``pos`` [B, N, 2], ``heading``, ``speed``,
    ``target_speed``, ``crashed``, ``impact`` [B, N, 2] with ``has_impact``, ``route_lanes``
    [B, N, 3] (rows of :class:`LaneTable`), ``stage`` (index into ``route_lanes`` of the target
    lane), ``rank``.
    """

    def __init__(self, lanes: LaneTable, num_envs: int, num_slots: int) -> None:
        B, N = num_envs, num_slots
        self.lanes = lanes
        self.present = np.zeros((B, N), dtype=bool)
        self.pos = np.zeros((B, N, 2))
        self.heading = np.zeros((B, N))
        self.speed = np.zeros((B, N))
        self.target_speed = np.zeros((B, N))
        self.crashed = np.zeros((B, N), dtype=bool)
        self.impact = np.zeros((B, N, 2))
        self.has_impact = np.zeros((B, N), dtype=bool)
        self.route_lanes = np.zeros((B, N, 3), dtype=np.int64)
        self.stage = np.zeros((B, N), dtype=np.int64)
        self.rank = np.zeros((B, N), dtype=np.int64)
        self._next_rank = 0
        self._rows = np.arange(B)[:, None]
        self._cols = np.arange(N)[None, :]

    def clear(self, b) -> None:
        """Remove every car of environments ``b`` (an int, slice or index array)."""
        self.present[b] = False

    def spawn(self, b: int, slot: int, route_lanes, longitudinal: float, speed: float) -> None:
        """A car at ``longitudinal`` [m] on the first lane of ``route_lanes`` (3 lane rows),
        lateral 0, lane heading, speed = target speed = ``speed`` (``ControlledVehicle``)."""
        lanes, l0 = self.lanes, route_lanes[0]
        if lanes.circular[l0]:
            raise ValueError("spawn: the entry lane must be straight")
        self.present[b, slot] = True
        self.pos[b, slot] = lanes.start[l0] + longitudinal * lanes.direction[l0] + 0.0 * lanes.lateral[l0]
        self.heading[b, slot] = lanes.heading[l0]
        self.speed[b, slot] = self.target_speed[b, slot] = speed
        self.crashed[b, slot] = self.has_impact[b, slot] = False
        self.impact[b, slot] = 0.0
        self.route_lanes[b, slot] = route_lanes
        self.stage[b, slot] = 0
        self.rank[b, slot] = self._next_rank
        self._next_rank += 1

    def simulate(self, frames: int, dt: float) -> None:
        for _ in range(frames):
            self.frame(dt)

    def frame(self, dt: float) -> None:
        """One physics frame of ``dt`` seconds for every car (see the class docstring)."""
        lanes, present = self.lanes, self.present
        pos, v, h = self.pos, self.speed, self.heading
        # 1. follow_road
        lane = np.take_along_axis(self.route_lanes, self.stage[..., None], axis=2)[..., 0]
        s, _ = lanes.local_coordinates(lane, pos)
        advance = present & (s > lanes.length[lane] - LENGTH / 2) & (self.stage < 2)
        if advance.any():
            self.stage += advance
            lane = np.take_along_axis(self.route_lanes, self.stage[..., None], axis=2)[..., 0]
        # 2. steering_control and speed_control
        s, lat = lanes.local_coordinates(lane, pos)
        nz = _not_zero(v)
        future_heading = lanes.heading_at(lane, s + v * TAU_PURSUIT)
        heading_command = np.arcsin(np.clip(-KP_LATERAL * lat / nz, -1, 1))
        heading_ref = future_heading + np.clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate = KP_HEADING * _wrap_to_pi(heading_ref - h)
        slip = np.arcsin(np.clip(LENGTH / 2 / nz * heading_rate, -1, 1))
        steering = np.clip(np.arctan(2 * np.tan(slip)), -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
        accel = KP_A * (self.target_speed - v)
        # 3. clip_actions and the bicycle model
        crashed = self.crashed
        steering = np.where(crashed, 0.0, steering)
        accel = np.where(crashed, -1.0 * v, accel)
        accel = np.where(v > MAX_SPEED, np.minimum(accel, 1.0 * (MAX_SPEED - v)),
                         np.where(v < MIN_SPEED, np.maximum(accel, 1.0 * (MIN_SPEED - v)), accel))
        beta = np.arctan(1 / 2 * np.tan(steering))
        hb = h + beta
        step = np.stack([v * np.cos(hb), v * np.sin(hb)], axis=-1) * dt
        new_pos = pos + step
        hit = self.has_impact & present
        if hit.any():
            new_pos[hit] += self.impact[hit]
            self.crashed |= hit
            self.has_impact &= ~hit
        new_h = h + v * np.sin(beta) / (LENGTH / 2) * dt
        new_v = v + accel * dt
        self.pos = np.where(present[..., None], new_pos, pos)
        self.heading = np.where(present, new_h, h)
        self.speed = np.where(present, new_v, v)
        # 4. collisions
        self._collide(dt)

    def _collide(self, dt: float) -> None:
        present, pos, rank = self.present, self.pos, self.rank
        d = pos[:, None, :, :] - pos[:, :, None, :]  # [B, i, j, 2] = p_j - p_i
        dist = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
        bound = DIAGONAL + self.speed[:, :, None] * dt  # (diag_i + diag_j) / 2 + v_i dt
        close = (present[:, :, None] & present[:, None, :] & (rank[:, :, None] < rank[:, None, :])
                 & (dist <= bound))
        if not close.any():
            return
        b, i, j = np.nonzero(close)
        intersecting, will, translation = self._polygons_intersecting(b, i, j, dt)
        hit = intersecting
        self.crashed[b[hit], i[hit]] = True
        self.crashed[b[hit], j[hit]] = True
        if will.any():
            b, i, j, t = b[will], i[will], j[will], translation[will]
            order = np.lexsort((rank[b, j], rank[b, i], b))  # road order within each env
            for k in order:  # few pairs, and the last one in road order sets a car's impact
                self.impact[b[k], i[k]] = t[k] / 2
                self.impact[b[k], j[k]] = -t[k] / 2
                self.has_impact[b[k], i[k]] = self.has_impact[b[k], j[k]] = True

    def polygons(self, b, i) -> np.ndarray:
        """Closed rectangles [K, 5, 2] of cars (b, i), as ``RoadObject.polygon``."""
        c, s = np.cos(self.heading[b, i]), np.sin(self.heading[b, i])
        x, y = _CORNERS[:, 0], _CORNERS[:, 1]  # [4]
        px = c[:, None] * x - s[:, None] * y + self.pos[b, i, 0][:, None]
        py = s[:, None] * x + c[:, None] * y + self.pos[b, i, 1][:, None]
        poly = np.stack([px, py], axis=-1)  # [K, 4, 2]
        return np.concatenate([poly, poly[:, :1]], axis=1)

    def _polygons_intersecting(self, b, i, j, dt):
        """``utils.are_polygons_intersecting(a, b, v_a dt, v_b dt)`` for the pairs (a=i, b=j)."""
        a, o = self.polygons(b, i), self.polygons(b, j)  # [K, 5, 2]
        edges = np.concatenate([a, o], axis=1)  # normals from both polygons' edges
        p1 = np.concatenate([a[:, :-1], o[:, :-1]], axis=1)  # [K, 8, 2]
        p2 = np.concatenate([a[:, 1:], o[:, 1:]], axis=1)
        del edges
        normal = np.stack([-p2[..., 1] + p1[..., 1], p2[..., 0] - p1[..., 0]], axis=-1)
        normal = normal / np.sqrt(normal[..., 0] ** 2 + normal[..., 1] ** 2)[..., None]
        proj_a = np.einsum("kpd,kad->kap", a, normal)  # [K, 8, 5]
        proj_o = np.einsum("kpd,kad->kap", o, normal)
        min_a, max_a = proj_a.min(-1), proj_a.max(-1)
        min_b, max_b = proj_o.min(-1), proj_o.max(-1)

        def interval_distance(lo_a, hi_a, lo_b, hi_b):
            return np.where(lo_a < lo_b, lo_b - hi_a, lo_a - hi_b)

        intersecting = ~(interval_distance(min_a, max_a, min_b, max_b) > 0).any(-1)
        ca, sa = np.cos(self.heading[b, i]), np.sin(self.heading[b, i])
        cb, sb = np.cos(self.heading[b, j]), np.sin(self.heading[b, j])
        disp = (np.stack([self.speed[b, i] * ca, self.speed[b, i] * sa], -1) * dt
                - np.stack([self.speed[b, j] * cb, self.speed[b, j] * sb], -1) * dt)  # [K, 2]
        vp = normal[..., 0] * disp[:, None, 0] + normal[..., 1] * disp[:, None, 1]  # [K, 8]
        min_a = np.where(vp < 0, min_a + vp, min_a)
        max_a = np.where(vp < 0, max_a, max_a + vp)
        distance = interval_distance(min_a, max_a, min_b, max_b)
        will = ~(distance > 0).any(-1)
        k = np.argmin(np.abs(distance), axis=-1)  # first minimum, as the strict '<' of the loop
        axis = normal[np.arange(len(k)), k]  # [K, 2]
        centre = a[:, :-1].mean(axis=1) - o[:, :-1].mean(axis=1)
        sign = np.where(centre[:, 0] * axis[:, 0] + centre[:, 1] * axis[:, 1] > 0, 1.0, -1.0)
        translation = np.abs(distance[np.arange(len(k)), k])[:, None] * sign[:, None] * axis
        return intersecting, will, translation
