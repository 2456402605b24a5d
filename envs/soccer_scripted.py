"""Scripted attacker policies for the 3-vs-2 soccer task, working from the observation only.

Reference points for tests, benchmarks and sanity checks of learning curves:

* :func:`random_policy` draws each of the 19 actions uniformly.
* :func:`run_and_shoot_policy`: the carrier runs at the goal (sprinting when the observation
  carries the sticky flags, ``include_sticky_actions=True``) and shoots once within
  ``shoot_distance`` of it, facing the post away from the keeper; the others run at a free
  ball and otherwise send ``idle`` (so they keep any sticky run direction).

The agent's absolute position is read from the observation: the own keeper never moves from
``(-1, 0)``, so ``own = (-1, 0) - obs[0:2]`` (true in ``soccer_3v2``; only approximately so
in the real GRF).
"""
from __future__ import annotations

import numpy as np

from .soccer import DIRECTIONS, SHOT, SPRINT

_OWN_KEEPER_POS = np.array([-1.0, 0.0], np.float32)


def random_policy(obs: np.ndarray, rng: np.random.Generator, num_actions: int = 19) -> np.ndarray:
    """Uniform actions, ``[B, N]`` int64 for ``obs`` of shape ``[B, N, D]``."""
    return rng.integers(0, num_actions, size=obs.shape[:2])


def _direction_action(v: np.ndarray) -> np.ndarray:
    """The move action (1-8) whose direction is closest to ``v`` [..., 2]."""
    cos = v @ DIRECTIONS[1:].T                                         # [..., 8]
    return cos.argmax(-1) + 1


def run_and_shoot_policy(obs: np.ndarray, shoot_distance: float = 0.14) -> np.ndarray:
    """Run at goal with the ball and shoot when close. ``obs`` [B, N, >=25] -> actions [B, N].

    The observation layout is the soccer_3v2/GRF one: ``obs[..., 12:14]`` the ball relative to
    the agent, ``obs[..., 16]`` "attackers own the ball", ``obs[..., 8:10]`` the keeper
    relative to the agent."""
    me = _OWN_KEEPER_POS - obs[..., 0:2]                               # [B, N, 2]
    ball_rel = obs[..., 12:14]
    keeper_rel = obs[..., 8:10]
    we_own = obs[..., 16] > 0.5
    free = obs[..., 15] > 0.5
    # the carrier: the attacker closest to the ball while the team owns it
    d_ball = np.sqrt((ball_rel ** 2).sum(-1))
    carrier = we_own & (d_ball == d_ball.min(-1, keepdims=True)) & (d_ball < 0.03)

    to_goal = np.array([1.0, 0.0], np.float32) - me
    dist_goal = np.sqrt((to_goal ** 2).sum(-1))
    # run at a point a little off the keeper's side, to shoot past it
    aim_side = np.where(keeper_rel[..., 1] >= 0, -1.0, 1.0)
    run_target = to_goal + np.stack([np.zeros_like(aim_side), 0.03 * aim_side], -1)
    run = _direction_action(run_target)
    # to shoot, face the far post: top_right / bottom_right
    face_post = np.where(aim_side < 0, 4, 6)                           # top_right (-y), bottom_right (+y)

    actions = np.zeros(obs.shape[:2], np.int64)                        # idle
    chase = free & (d_ball > 0.0)
    actions = np.where(chase, _direction_action(ball_rel), actions)
    # the carrier: sprint first (sticky), then run; turn to the post one step before shooting
    close = dist_goal < shoot_distance
    carrier_act = np.where(close, SHOT, run)
    # one step before shooting, turn to face the far post unless running diagonally at it
    # already (a diagonal run faces a post: the shot goes there)
    central = np.abs(me[..., 1]) < 0.05
    turn = (dist_goal < shoot_distance + 0.015) & ~close & central
    carrier_act = np.where(turn, face_post, carrier_act)
    actions = np.where(carrier, carrier_act, actions)
    # sprint is sticky and only visible with include_sticky_actions (obs_dim 35 or 50, flags
    # last): the carrier then switches it on before running
    if obs.shape[-1] in (35, 50):
        sprinting = obs[..., -2] > 0.5
        actions = np.where(carrier & ~sprinting & ~close, SPRINT, actions)
    return actions
