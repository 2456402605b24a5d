"""Scripted attacker policies for the 3-vs-2 soccer task, working from the observation only.

Reference points for tests, benchmarks and sanity checks of learning curves:

* :func:`random_policy` draws each of the 19 actions uniformly.
* :func:`idle_policy` sends ``idle`` for every agent (what the opponents do unchallenged).
* :func:`run_and_shoot_policy`: the carrier runs at the goal (sprinting when the observation
  carries the sticky flags, ``include_sticky_actions=True``) and shoots once within
  ``shoot_distance`` of it, facing the post away from the keeper; the others run at a free
  ball and otherwise send ``idle`` (so they keep any sticky run direction).
* :func:`passing_policy`: run-and-shoot, except that a carrier pressed by the defender (within
  ``press_distance``, and nearer the goal than the carrier) passes along the ground to the
  teammate farthest from the defender: it first turns to that teammate (a move action; the
  pass goes to the teammate faced, in GRF as in ``soccer_3v2``) and sends ``short_pass`` once
  its sticky run direction (``include_sticky_actions=True``) points that way. Without the
  sticky flags it passes at once, in whatever direction it faces.

``idle`` / ``run_and_shoot`` / ``passing`` are the three reference policies that
``experiments/sim_vs_grf.py`` plays on ``soccer_3v2`` and on the real game (``grf_3v2``).

The agent's absolute position is read from the observation: the own keeper never moves from
``(-1, 0)``, so ``own = (-1, 0) - obs[0:2]`` (true in ``soccer_3v2`` with its default settings;
in the real GRF, and with ``GRF_CALIBRATED``, the own keeper walks out to ``x = -0.83`` in the
first 20 steps, so the estimate is up to 0.17 short and ``run_and_shoot_policy`` does not reach
its shooting distance there).
"""
from __future__ import annotations

import numpy as np

from .soccer import DIRECTIONS, SHORT_PASS, SHOT, SPRINT

_OWN_KEEPER_POS = np.array([-1.0, 0.0], np.float32)


def random_policy(obs: np.ndarray, rng: np.random.Generator, num_actions: int = 19) -> np.ndarray:
    """Uniform actions, ``[B, N]`` int64 for ``obs`` of shape ``[B, N, D]``."""
    return rng.integers(0, num_actions, size=obs.shape[:2])


def idle_policy(obs: np.ndarray) -> np.ndarray:
    """``idle`` (0) for every agent: ``[B, N]`` int64 for ``obs`` of shape ``[B, N, D]``."""
    return np.zeros(obs.shape[:2], np.int64)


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


def passing_policy(obs: np.ndarray, press_distance: float = 0.1, shoot_distance: float = 0.14) -> np.ndarray:
    """Run-and-shoot with a ground pass out of pressure. ``obs`` [B, N, >=25] -> actions [B, N].

    The carrier is pressed when the defender (``obs[..., 10:12]``, relative) is within
    ``press_distance`` and ahead of it (``dx > 0``) while it is farther than
    ``shoot_distance + 0.05`` from goal; it then picks the teammate ``j`` farthest from the
    defender, sends the move action ``a_j`` closest to the direction of ``j`` and, once its
    sticky run direction (the first 8 of the last 10 flags of a 35- or 50-value observation)
    is ``a_j``, ``short_pass`` (at once when the observation has no sticky flags)."""
    actions = run_and_shoot_policy(obs, shoot_distance=shoot_distance)
    me = _OWN_KEEPER_POS - obs[..., 0:2]                               # [B, N, 2]
    ball_rel = obs[..., 12:14]
    d_ball = np.sqrt((ball_rel ** 2).sum(-1))
    we_own = obs[..., 16] > 0.5
    carrier = we_own & (d_ball == d_ball.min(-1, keepdims=True)) & (d_ball < 0.03)
    defender_rel = obs[..., 10:12]
    d_def = np.sqrt((defender_rel ** 2).sum(-1))
    dist_goal = np.sqrt(((np.array([1.0, 0.0], np.float32) - me) ** 2).sum(-1))
    pressed = carrier & (d_def < press_distance) & (defender_rel[..., 0] > 0) & (dist_goal > shoot_distance + 0.05)

    mates_rel = obs[..., 2:8].reshape(*obs.shape[:2], 3, 2)            # attackers 0-2 relative to me
    defender_to_mates = mates_rel - defender_rel[..., None, :]
    far = np.sqrt((defender_to_mates ** 2).sum(-1))                     # [B, N, 3]
    self_slot = np.sqrt((mates_rel ** 2).sum(-1)) < 1e-6
    far = np.where(self_slot, -np.inf, far)
    j = far.argmax(-1)
    to_mate = np.take_along_axis(mates_rel, j[..., None, None].repeat(2, -1), -2)[..., 0, :]
    turn = _direction_action(to_mate)
    if obs.shape[-1] in (35, 50):
        sticky_dir = obs[..., -10:-2]
        current = np.where(sticky_dir.max(-1) > 0.5, sticky_dir.argmax(-1) + 1, 0)
        pass_now = current == turn
    else:
        pass_now = np.ones(obs.shape[:2], bool)
    return np.where(pressed, np.where(pass_now, SHORT_PASS, turn), actions)


def run_and_shoot_teacher(env, obs, alive):
    """:func:`run_and_shoot_policy` as a teacher (``magicgnn.rl.teachers``): ``teacher(env, obs,
    alive)``, from the observation only."""
    return run_and_shoot_policy(obs)


def passing_teacher(env, obs, alive):
    """:func:`passing_policy` as a teacher: ``teacher(env, obs, alive)``."""
    return passing_policy(obs)
