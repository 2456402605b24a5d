"""Scripted policies for the highway junction (``highway_junction``), with privileged state.

* :func:`always` sends one action for every car (``GAS`` or ``BRAKE``): always-gas fails by
  crashing, always-brake by timing out.
* :func:`yield_rule`: a hand-written rule that reads every car's position
  (``env.car_state()``): a car brakes when the car ahead on its lane is closer than ``follow`` m
  (centre to centre), or when it is within ``margin`` m of the junction box while another car is
  inside the box or nearer to the centre. It shows what coordination buys at a traffic level; it
  is not an upper bound. It is also the highway junction's teacher
  (``TrainConfig(teacher="highway_yield")``, :mod:`magicgnn.rl.teachers`).

Each returns a function ``act(env, alive) -> actions [B, N]`` (int64) for the env's current
state; ``experiments/highway_baselines.py`` runs them. :func:`yield_teacher` is the yield rule
with the default distances in the teacher form, ``teacher(env, obs, alive)``.
"""
from __future__ import annotations

import numpy as np

from .highway_junction import JUNCTION_HALF_WIDTH, LANE_WIDTH

GAS, BRAKE = 0, 1


def always(action: int):
    """``act(env, alive)`` sending ``action`` for every slot."""
    def act(env, alive):
        return np.full(np.shape(alive), action, dtype=np.int64)
    return act


def yield_rule(margin: float = 10.0, follow: float = 15.0):
    """``act(env, alive)``: the rule of the module docstring, on ``env.car_state()`` [B, N]."""
    def act(env, alive):
        alive = np.asarray(alive, dtype=bool)
        state = env.car_state()
        pos, heading = state["position"], state["heading"]  # [B, N, 2], [B, N]
        ahead_dir = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        centre_dist = np.abs(pos).max(axis=-1)  # [B, N] distance to the box, L-inf
        inside = alive & (centre_dist < JUNCTION_HALF_WIDTH)
        approaching = alive & ~inside & ((pos * ahead_dir).sum(-1) < 0)  # heading to the centre
        rel = pos[:, None, :, :] - pos[:, :, None, :]  # [B, i, j, 2]: j seen from i
        along = (rel * ahead_dir[:, :, None, :]).sum(-1)
        across = rel[..., 1] * ahead_dir[:, :, None, 0] - rel[..., 0] * ahead_dir[:, :, None, 1]
        pair = alive[:, :, None] & alive[:, None, :]
        car_ahead = (pair & (along > 0) & (along < follow) & (np.abs(across) < LANE_WIDTH / 2 + 0.5)).any(-1)
        near = approaching & (centre_dist < JUNCTION_HALF_WIDTH + margin)
        nearer = (near[:, None, :] & (centre_dist[:, None, :] < centre_dist[:, :, None])).any(-1)
        wait = near & (inside.any(axis=1, keepdims=True) | nearer)
        return np.where(car_ahead | wait, BRAKE, GAS).astype(np.int64)
    return act


_YIELD = yield_rule()


def yield_teacher(env, obs, alive):
    """The yield rule (default distances) as a teacher: ``teacher(env, obs, alive)``."""
    return _YIELD(env, alive)
