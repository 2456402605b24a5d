"""3-vs-2 soccer: a batched numpy stand-in for Google Research Football's
``academy_3_vs_1_with_keeper``, the football task of MAGIC (Niu et al., AAMAS 2021).

Card
----
**Agents.** Three attackers (``attacker_0..2``, GRF's left-team players 1..3), all learned,
against a scripted defender and a scripted goalkeeper (GRF's right team). The left team's own
goalkeeper stands still at ``(-1, 0)``; it is in the observation because GRF's is.

**Pitch** (GRF's units): ``x`` in ``[-1, 1]`` (attacking towards ``+x``), ``y`` in
``[-0.42, 0.42]`` with ``+y`` towards the *bottom* of the screen (so GRF's ``top`` moves to
``-y``). The goal mouth is ``|y| < 0.044`` at ``x = +1`` under a crossbar at ``z = 0.05``.
One step is GRF's 0.1 s. Start: ball at ``(0.62, 0)`` at rest and free, attackers at
``(0.6, 0)``, ``(0.7, 0.2)``, ``(0.7, -0.2)``, defender at ``(0.75, 0)``, keeper at ``(1, 0)``,
each jittered by ``N(0, start_jitter)`` (the ball with attacker 0); attacker 0 gains the ball on
the first step.

**Actions** (``Discrete(19)``): GRF's default action set, same names and the same order, so an
index means the same thing here and in ``gfootball``:

====  ===================  ==================================================================
 0    idle                 no new command (sticky commands stay in force, as in GRF)
 1-8  left, top_left, top, top_right, right, bottom_right, bottom, bottom_left:
                           sticky run direction (``top`` is ``-y``)
 9    long_pass            lofted pass (flies over players, lands at the target)
10    high_pass            higher, slower lob; noisier than long_pass
11    short_pass           ground pass; can be intercepted on the way
12    shot                 ground shot at the goal, aimed at the post on the side the player
                           faces (``top``/``bottom`` component) or at the centre
13    sprint               sticky sprint on (faster, easier to tackle while carrying)
14    release_direction    stop running
15    release_sprint       sprint off
16    sliding              slide in the facing direction for 2 steps, then 2 steps down
                           (no effect on the ball carrier; attackers have nobody to tackle)
17    dribble              sticky dribble on (carrier slower, tackles half as likely to win)
18    release_dribble      dribble off
====  ===================  ==================================================================

Kicks (9-12) do something only for the ball carrier. **A pass goes to the teammate best
aligned with the passer's facing direction** (largest cosine between the facing and the vector
to the teammate; the facing is the last run direction, initially ``right``), led by the
receiver's velocity. Every kick's direction gets Gaussian angle noise with standard deviation
``noise_base + noise_per_distance * distance + noise_pressure * pressure`` where ``pressure =
max(0, 1 - d_nearest_opponent / pressure_radius)``, times 1.2 for ``long_pass`` and 1.5 for
``high_pass``, which also get range noise (std 12 % and 15 % of the flight).

**Observation** per attacker, float32, GRF/MAGIC ``multiagent`` layout (25 values):

=======  =================================================================================
0:8      left team (own keeper, attacker 0, 1, 2) ``(x, y)`` minus the agent's ``(x, y)``
8:12     right team (keeper, defender) ``(x, y)`` minus the agent's ``(x, y)``
12:15    ball ``(x, y, z)`` minus ``(agent x, agent y, 0)``
15:18    ball owner team one-hot: none, left (attackers), right (opponents)
18:25    game mode one-hot (GRF's 7: normal, kick-off, goal kick, free kick, corner, throw-in,
         penalty); always *normal* here, since every stoppage ends the episode
=======  =================================================================================

``include_velocities=True`` appends 15 values: player movement per step (left team 4 x 2,
right team 2 x 2) then the ball's ``(vx, vy, vz)``. ``include_sticky_actions=True`` then
appends the agent's 10 GRF sticky flags (left, top_left, top, top_right, right, bottom_right,
bottom, bottom_left, sprint, dribble).

**Reward**: +1 to every attacker when a goal is scored, nothing else.

**Termination**: ``terminated`` on a goal, the ball leaving the pitch (over a touch line, the
goal line or the crossbar), or a change of possession (the defender tackles or intercepts, or
the keeper saves or claims the ball); ``truncated`` after ``max_steps`` (80, MAGIC's cap).
``info["episode_success"]`` is "a goal was scored". ``info["end_reason"]`` (int8 [B]) says why
an episode ended: 0 running, 1 goal, 2 out of play, 3 possession change, 4 time limit.

**Opponents** (scripted, stochastic, ``d = difficulty`` in ``[0, 1]``; speeds per step):

* defender (speed ``0.008 + 0.005 d``): presses the carrier from the goal side (0.015 in front
  of it), runs to where a loose ball will land or roll, hesitates (keeps its velocity) with
  probability ``0.3 (1 - d)`` per step, steers with heading noise ``N(0, 0.3 (1 - d))``, and
  reacts to a pass or shot only ``round(1 + 2 (1 - d))`` steps after the kick (it was committed
  to the carrier). Within
  ``tackle_radius`` of the carrier it tackles: wins with probability ``0.15 + 0.45 d``, halved
  against a dribbler and from behind a running carrier, times 1.2 against a sprinter; after a
  miss it stays down 2 steps. It intercepts a ground ball passing within ``control_radius``
  with probability ``(0.25 + 0.5 d) clip(1 - speed / 0.09, 0.1, 1)``.
* keeper (speed ``0.008 + 0.006 d``): stands on its line level with half the ball's ``y``;
  when the carrier is within ``0.2 + 0.1 d`` of the goal it comes out along the goal-carrier
  line (at most 0.04) to narrow the angle, and within half that distance goes for the ball
  (claiming it, within ``keeper_reach``, with probability ``0.3 + 0.5 d`` per step). On a shot
  it reacts with probability ``0.3 + 0.4 d`` per step by moving across to the ball's path at
  ``0.006 + 0.006 d``; a ball passing within ``keeper_reach`` is saved with probability
  ``p + (1 - p) (1 - gap / keeper_reach)``, ``p = 0.4 + 0.4 d`` (certain straight at it).
* attackers: run 0.010, sprint 0.015; times 0.9 with the ball, times 0.7 more when dribbling.
  A free ball passing within ``control_radius`` (below ``z = 0.03``) is received with
  probability ``clip(1 - max(0, speed - 0.03) / 0.06, 0.3, 1)``; the kicker cannot touch it
  for 3 steps.

**Differences from GRF**: a 2-D point-mass model (the ball has a height only in lofted passes),
no player stamina, collisions, fouls, offside, headers or ball spin; the own keeper never moves;
an own goal (ball over ``x = -1``) counts as out of play with reward 0 (GRF's scoring reward
would give -1; it cannot practically happen here); opponents are simple scripts, not GRF's
built-in AI, so success rates are not comparable with the paper's numbers.

Settings: see :class:`SoccerConfig`. ``set_state`` builds hand-made positions (tests, demos).
Version history: v0 (this file).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .base import MultiAgentVectorEnv, check_actions, configure, episode_info

ACTION_NAMES = (
    "idle", "left", "top_left", "top", "top_right", "right", "bottom_right", "bottom",
    "bottom_left", "long_pass", "high_pass", "short_pass", "shot", "sprint",
    "release_direction", "release_sprint", "sliding", "dribble", "release_dribble",
)
IDLE, LONG_PASS, HIGH_PASS, SHORT_PASS, SHOT, SPRINT = 0, 9, 10, 11, 12, 13
RELEASE_DIRECTION, RELEASE_SPRINT, SLIDING, DRIBBLE, RELEASE_DRIBBLE = 14, 15, 16, 17, 18

_S = np.float32(np.sqrt(0.5))
# unit run direction of actions 0..8 (0: none); +y is the bottom of the screen, as in GRF
DIRECTIONS = np.array(
    [[0, 0], [-1, 0], [-_S, -_S], [0, -1], [_S, -_S], [1, 0], [_S, _S], [0, 1], [-_S, _S]],
    dtype=np.float32,
)

# player slots, in GRF's observation order (left team then right team)
OWN_KEEPER, ATTACKERS, KEEPER, DEFENDER = 0, slice(1, 4), 4, 5
NUM_PLAYERS = 6
START_POSITIONS = np.array(
    [[-1.0, 0.0], [0.6, 0.0], [0.7, 0.2], [0.7, -0.2], [1.0, 0.0], [0.75, 0.0]], dtype=np.float32
)
START_BALL = np.array([0.62, 0.0, 0.0], dtype=np.float32)

PITCH_X, PITCH_Y = 1.0, 0.42
GOAL_HALF_WIDTH, CROSSBAR = 0.044, 0.05
GAME_MODES = 7
# reasons an episode ended (info["end_reason"])
RUNNING, GOAL, OUT_OF_PLAY, POSSESSION_CHANGE, TIME_LIMIT = 0, 1, 2, 3, 4

_NO_OWNER = -1


@dataclass(frozen=True)
class SoccerConfig:
    """Settings of :class:`SoccerEnv` (distances in GRF pitch units, times in 0.1 s steps).

    Args:
        max_steps (int): episode cap, truncation (default: :obj:`80`, MAGIC's).
        difficulty (float): opponents' strength in ``[0, 1]`` (default: :obj:`0.6`).
        include_velocities (bool): append player and ball velocities, 15 values
            (default: :obj:`False`).
        include_sticky_actions (bool): append the agent's 10 GRF sticky flags
            (default: :obj:`False`).
        sticky_actions (bool): run direction, sprint and dribble persist until changed, as in
            GRF; if false, a step without a move command stops the player (default: :obj:`True`).
        start_jitter (float): std of the Gaussian jitter on start positions (default: :obj:`0.01`).
        run_speed (float): attacker running speed per step (default: :obj:`0.010`).
        sprint_speed (float): attacker sprinting speed per step (default: :obj:`0.015`).
        acceleration (float): largest change of a player's velocity per step (default: :obj:`0.004`).
        control_radius (float): reach for receiving, intercepting and tackling the ball
            (default: :obj:`0.025`).
        keeper_reach (float): the keeper's reach for saves and claims (default: :obj:`0.012`).
        tackle_radius (float): distance at which the defender tries a tackle (default: :obj:`0.025`).
        ball_deceleration (float): rolling resistance, ground ball speed lost per step
            (default: :obj:`0.0012`, about 0.6 m/s per second).
        gravity (float): for lofted balls, per step squared (default: :obj:`0.0019`).
        shot_speed (float): ball speed of a shot per step (default: :obj:`0.06`).
        shot_aim (float): ``|y|`` of the aimed point when the shooter faces up or down
            (default: :obj:`0.035`).
        noise_base (float): kick angle noise std at zero distance, radians (default: :obj:`0.02`).
        noise_per_distance (float): added std per unit of kick distance (default: :obj:`0.1`).
        noise_pressure (float): added std under full pressure (default: :obj:`0.12`).
        pressure_radius (float): opponent distance below which a kicker is pressed
            (default: :obj:`0.08`).
        render_scale (int): pixels per pitch unit of ``render("rgb_array")`` (default: :obj:`160`).
    """

    max_steps: int = 80
    difficulty: float = 0.6
    include_velocities: bool = False
    include_sticky_actions: bool = False
    sticky_actions: bool = True
    start_jitter: float = 0.01
    run_speed: float = 0.010
    sprint_speed: float = 0.015
    acceleration: float = 0.004
    control_radius: float = 0.025
    keeper_reach: float = 0.012
    tackle_radius: float = 0.025
    ball_deceleration: float = 0.0012
    gravity: float = 0.0019
    shot_speed: float = 0.06
    shot_aim: float = 0.035
    noise_base: float = 0.02
    noise_per_distance: float = 0.1
    noise_pressure: float = 0.12
    pressure_radius: float = 0.08
    render_scale: int = 160

    def __post_init__(self):
        if not isinstance(self.max_steps, (int, np.integer)) or self.max_steps < 1:
            raise ValueError(f"max_steps: expected a positive int, got {self.max_steps!r}")
        if not 0.0 <= float(self.difficulty) <= 1.0:
            raise ValueError(f"difficulty: expected a float in [0, 1], got {self.difficulty!r}")
        for name in ("start_jitter", "noise_base", "noise_per_distance", "noise_pressure"):
            if float(getattr(self, name)) < 0:
                raise ValueError(f"{name}: expected a float >= 0, got {getattr(self, name)!r}")
        for name in ("run_speed", "sprint_speed", "acceleration", "control_radius", "keeper_reach",
                     "tackle_radius", "gravity", "shot_speed", "pressure_radius", "ball_deceleration"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name}: expected a float > 0, got {getattr(self, name)!r}")
        if not isinstance(self.render_scale, (int, np.integer)) or self.render_scale < 40:
            raise ValueError(f"render_scale: expected an int >= 40, got {self.render_scale!r}")


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v * v).sum(-1))


def _unit(v: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    return v / np.maximum(_norm(v), eps)[..., None]


def _rotate(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def _steer(vel: np.ndarray, target_vel: np.ndarray, max_change: float) -> np.ndarray:
    """Move ``vel`` towards ``target_vel`` by at most ``max_change`` (a bounded acceleration)."""
    dv = target_vel - vel
    n = _norm(dv)
    scale = np.minimum(1.0, max_change / np.maximum(n, 1e-8))
    return vel + dv * scale[..., None]


class SoccerEnv(MultiAgentVectorEnv):
    """B copies of the 3-vs-2 game stepped together as array operations (see the module card).

    Args:
        num_envs (int): B, the batch size (default: :obj:`1`).
        seed (int, optional): seed of the environment's generator (default: :obj:`None`).
        config (SoccerConfig, optional): settings (default: :obj:`SoccerConfig()`).

    Shapes:
        - **obs**: ``[B, 3, obs_dim]`` float32, **actions**: ``[B, 3]`` int in ``[0, 19)``,
          **rewards**: ``[B, 3]`` float32, **terminated / truncated**: ``[B]`` bool.
    """

    name = "soccer_3v2"
    action_names = ACTION_NAMES

    def __init__(self, num_envs: int = 1, seed: int | None = None, config: SoccerConfig | None = None):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive int, got {num_envs!r}")
        self.config = config if config is not None else SoccerConfig()
        self.num_envs = int(num_envs)
        self.num_agents = 3
        self.num_actions = len(ACTION_NAMES)
        self.obs_dim = 25 + 15 * self.config.include_velocities + 10 * self.config.include_sticky_actions
        self.agents = tuple(f"attacker_{i}" for i in range(self.num_agents))
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._derive_opponent_parameters()
        self._allocate()
        self._reset_rows(np.ones(self.num_envs, dtype=bool))

    # ------------------------------------------------------------------ setup
    def _derive_opponent_parameters(self):
        d = float(self.config.difficulty)
        self.defender_speed = 0.008 + 0.005 * d
        self.defender_hesitation = 0.3 * (1.0 - d)
        self.defender_delay = int(round(1 + 2 * (1.0 - d)))
        self.tackle_prob = 0.15 + 0.45 * d
        self.intercept_prob = 0.25 + 0.5 * d
        self.keeper_speed = 0.008 + 0.006 * d
        self.keeper_reaction = 0.3 + 0.4 * d
        self.keeper_dive_speed = 0.006 + 0.006 * d
        self.keeper_save_prob = 0.4 + 0.4 * d
        self.keeper_claim_prob = 0.3 + 0.5 * d
        self.keeper_rush_distance = 0.2 + 0.1 * d
        # who may touch a free ball (never the own keeper) and from how far
        self._can_touch = np.array([False, True, True, True, True, True])
        self._reach = np.array([0.0, 1, 1, 1, 0, 1], np.float32) * self.config.control_radius
        self._reach[KEEPER] = self.config.keeper_reach

    def _allocate(self):
        B, P = self.num_envs, NUM_PLAYERS
        f32 = np.float32
        self.pos = np.zeros((B, P, 2), f32)
        self.vel = np.zeros((B, P, 2), f32)
        self.facing = np.zeros((B, P, 2), f32)
        self.ball = np.zeros((B, 3), f32)
        self.ball_vel = np.zeros((B, 3), f32)
        self.owner = np.full(B, _NO_OWNER, np.int64)
        self.move_dir = np.zeros((B, 3), np.int64)      # sticky direction action (0: none)
        self.sprinting = np.zeros((B, 3), bool)
        self.dribbling = np.zeros((B, 3), bool)
        self.slide_timer = np.zeros((B, 3), np.int64)   # >2: sliding, 1..2: getting up
        self.kick_cooldown = np.zeros((B, P), np.int64)  # steps before a kicker may touch again
        self.stun = np.zeros((B, P), np.int64)           # opponents down after a missed tackle
        self.shot_live = np.zeros(B, bool)               # a shot is travelling to goal
        self.defender_react = np.zeros(B, np.int64)      # steps until the defender reacts to a kick
        self.t = np.zeros(B, np.int64)
        self.ep_return = np.zeros(B, f32)

    def _reset_rows(self, rows: np.ndarray):
        n = int(rows.sum())
        if n == 0:
            return
        cfg = self.config
        jitter = self._rng.normal(0.0, cfg.start_jitter, size=(n, NUM_PLAYERS, 2)).astype(np.float32)
        jitter[:, OWN_KEEPER] = 0.0
        self.pos[rows] = START_POSITIONS + jitter
        self.vel[rows] = 0.0
        self.facing[rows] = np.array([1.0, 0.0], np.float32)
        self.facing[rows, KEEPER] = np.array([-1.0, 0.0], np.float32)
        self.facing[rows, DEFENDER] = np.array([-1.0, 0.0], np.float32)
        # the ball moves with attacker 0's jitter, so that it always starts at its feet
        self.ball[rows] = START_BALL
        self.ball[rows, :2] += jitter[:, 1]
        self.ball_vel[rows] = 0.0
        self.owner[rows] = _NO_OWNER
        self.move_dir[rows] = 0
        self.sprinting[rows] = False
        self.dribbling[rows] = False
        self.slide_timer[rows] = 0
        self.kick_cooldown[rows] = 0
        self.stun[rows] = 0
        self.shot_live[rows] = False
        self.defender_react[rows] = 0
        self.t[rows] = 0
        self.ep_return[rows] = 0.0

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None):
        """Reset every environment; ``seed`` re-seeds the generator.

        Returns ``(obs [B, 3, obs_dim] float32, info)``."""
        if seed is not None:
            self._seed = seed
            self._rng = np.random.default_rng(seed)
        self._reset_rows(np.ones(self.num_envs, dtype=bool))
        obs = self._observe()
        alive = np.ones((self.num_envs, self.num_agents), bool)
        return obs, {"alive": alive}

    def set_state(self, player_pos=None, ball_pos=None, ball_vel=None, owner=None,
                  move_dir=None, facing=None):
        """Overwrite the state of every environment of the batch (hand-built situations).

        Args:
            player_pos: ``[6, 2]`` or ``[B, 6, 2]`` positions in slot order (own keeper,
                attackers 0-2, keeper, defender); velocities are zeroed.
            ball_pos: ``[3]`` or ``[B, 3]``; ``ball_vel``: the same, per step.
            owner: ``None`` keeps it, ``-1`` a free ball, ``0..2`` attacker ``i``, 4 the keeper,
                5 the defender (int or ``[B]``). An owned ball is moved to its owner.
            move_dir: sticky run direction action (0-8) per attacker, ``[3]`` or ``[B, 3]``.
            facing: ``[3, 2]`` or ``[B, 3, 2]`` facing vectors of the attackers.

        Returns the observation ``[B, 3, obs_dim]``."""
        B = self.num_envs
        if player_pos is not None:
            self.pos[:] = np.broadcast_to(np.asarray(player_pos, np.float32), (B, NUM_PLAYERS, 2))
            self.vel[:] = 0.0
        if ball_pos is not None:
            self.ball[:] = np.broadcast_to(np.asarray(ball_pos, np.float32), (B, 3))
        if ball_vel is not None:
            self.ball_vel[:] = np.broadcast_to(np.asarray(ball_vel, np.float32), (B, 3))
        if facing is not None:
            self.facing[:, ATTACKERS] = _unit(np.broadcast_to(np.asarray(facing, np.float32), (B, 3, 2)))
        if move_dir is not None:
            md = np.broadcast_to(np.asarray(move_dir, np.int64), (B, 3))
            if md.min() < 0 or md.max() > 8:
                raise ValueError(f"move_dir: expected actions in [0, 8], got {md.min()}..{md.max()}")
            self.move_dir[:] = md
        if owner is not None:
            o = np.broadcast_to(np.asarray(owner, np.int64), (B,))
            if not np.isin(o, [-1, 0, 1, 2, 4, 5]).all():
                raise ValueError(f"owner: expected -1, 0..2 (attackers), 4 or 5, got {np.unique(o)}")
            slot = np.where((o >= 0) & (o <= 2), o + 1, o)
            self.owner[:] = slot
            self._attach_ball_to_owner()
        self.kick_cooldown[:] = 0
        self.shot_live[:] = False
        return self._observe()

    def step(self, actions):
        """Advance every environment one step (same-step autoreset; see ``envs.base``)."""
        act = check_actions(actions, self.num_envs, self.num_agents, self.num_actions)
        rng = self._rng
        B = self.num_envs
        # every random number of the step is drawn up front with fixed shapes, so a run depends
        # only on the seed and the actions
        noise = rng.normal(size=(B, 4)).astype(np.float32)        # kick angle, range, speed, defender heading
        unif = rng.random(size=(B, 10)).astype(np.float32)

        self._apply_commands(act)
        self._kick(act, noise)
        self._move_attackers()
        self._move_opponents(noise[:, 3], unif)
        goal, out = self._move_ball(unif)
        self._tackles(unif)

        self.kick_cooldown = np.maximum(self.kick_cooldown - 1, 0)
        self.stun = np.maximum(self.stun - 1, 0)
        self.t += 1

        lost = (self.owner == KEEPER) | (self.owner == DEFENDER)
        terminated = goal | out | lost
        truncated = ~terminated & (self.t >= self.config.max_steps)
        reward = np.where(goal, 1.0, 0.0).astype(np.float32)
        rewards = np.repeat(reward[:, None], self.num_agents, axis=1)
        self.ep_return += rewards.sum(1)

        reason = np.zeros(B, np.int8)
        reason[truncated] = TIME_LIMIT
        reason[lost] = POSSESSION_CHANGE
        reason[out] = OUT_OF_PLAY
        reason[goal] = GOAL

        obs = self._observe()
        done = terminated | truncated
        alive = np.ones((B, self.num_agents), bool)
        info = {
            "alive": alive,
            "arrived": np.zeros_like(alive),  # the same three attackers all episode
            **episode_info(obs.copy(), alive.copy(), done, goal & done, self.t, self.ep_return),
            "end_reason": reason,
        }
        if done.any():
            self._reset_rows(done)
            obs = np.where(done[:, None, None], self._observe(), obs)
        return obs, rewards, terminated, truncated, info

    def render(self, mode: str = "rgb_array", index: int = 0):
        """``"rgb_array"``: the pitch from above as ``[H, W, 3]`` uint8; ``"ansi"``: a text view.
        Both of environment ``index``."""
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected an int in [0, {self.num_envs}), got {index!r}")
        from .soccer_render import render_ansi, render_rgb

        state = dict(pos=self.pos[index], ball=self.ball[index], owner=int(self.owner[index]),
                     t=int(self.t[index]), facing=self.facing[index])
        if mode == "rgb_array":
            return render_rgb(state, scale=self.config.render_scale)
        if mode == "ansi":
            return render_ansi(state)
        raise ValueError(f"mode: expected 'rgb_array' or 'ansi', got {mode!r}")

    def render_legend(self) -> tuple:
        """What the colours of ``render("rgb_array")`` mean."""
        from .soccer_render import COLORS

        return tuple((label, COLORS[key]) for label, key in (
            ("attacker (agent)", "attacker"), ("own keeper (idle)", "own_keeper"),
            ("defender", "defender"), ("opposing keeper", "keeper"), ("ball", "ball")))

    # ------------------------------------------------------------------ dynamics
    def _apply_commands(self, act: np.ndarray):
        """Sticky commands: run direction, sprint, dribble; sliding starts a slide."""
        is_move = (act >= 1) & (act <= 8)
        if self.config.sticky_actions:
            self.move_dir = np.where(is_move, act, np.where(act == RELEASE_DIRECTION, 0, self.move_dir))
        else:
            self.move_dir = np.where(is_move, act, 0)
        self.sprinting = np.where(act == SPRINT, True, np.where(act == RELEASE_SPRINT, False, self.sprinting))
        self.dribbling = np.where(act == DRIBBLE, True, np.where(act == RELEASE_DRIBBLE, False, self.dribbling))
        carrier = self.owner[:, None] == np.arange(1, 4)[None, :]           # [B, 3]
        start_slide = (act == SLIDING) & ~carrier & (self.slide_timer == 0)
        self.slide_timer = np.where(start_slide, 5, np.maximum(self.slide_timer - 1, 0))

    def _pressure(self, at: np.ndarray) -> np.ndarray:
        """``max(0, 1 - d / pressure_radius)`` with ``d`` the nearest opponent's distance. [B]"""
        d = _norm(self.pos[:, KEEPER:] - at[:, None, :]).min(1)
        return np.clip(1.0 - d / self.config.pressure_radius, 0.0, 1.0)

    def _kick(self, act: np.ndarray, noise: np.ndarray):
        """Passes and shots by the ball carrier (other players' kick commands do nothing)."""
        cfg = self.config
        B = self.num_envs
        rows = np.arange(B)
        agent = np.clip(self.owner - 1, 0, 2)
        has_ball = (self.owner >= 1) & (self.owner <= 3)
        a = act[rows, agent]
        kick = has_ball & (a >= LONG_PASS) & (a <= SHOT)
        if not kick.any():
            return
        slot = agent + 1
        src = self.pos[rows, slot]                                      # [B, 2]
        face = self.facing[rows, slot]                                  # [B, 2]
        pressure = self._pressure(src)

        # pass target: the teammate best aligned with the facing direction
        mates = self.pos[:, ATTACKERS] - src[:, None, :]                # [B, 3, 2]
        cos = (_unit(mates) * face[:, None, :]).sum(-1)                 # [B, 3]
        cos[rows, agent] = -np.inf
        mate = cos.argmax(1) + 1
        to_mate = self.pos[rows, mate] - src
        dist = _norm(to_mate)

        # shot target: a post on the side the shooter faces, or the goal's centre
        aim_y = cfg.shot_aim * np.sign(np.where(np.abs(face[:, 1]) > 0.3, face[:, 1], 0.0))
        to_goal = np.stack([PITCH_X - src[:, 0], aim_y - src[:, 1]], -1)
        shot_dist = _norm(to_goal)

        is_shot = a == SHOT
        lofted = (a == LONG_PASS) | (a == HIGH_PASS)
        # lead the receiver by its velocity over the ball's rough travel time
        # ground pass: rolls to the receiver arriving at about 0.018 per step
        short_speed = np.minimum(np.sqrt(0.018 ** 2 + 2.0 * cfg.ball_deceleration * dist), 0.055)
        # lofted: slower over the ground so that the flight is long enough to clear a player
        # (peak height gravity * T^2 / 8 for a flight of T steps)
        long_speed = np.clip(0.012 + 0.03 * dist, 0.02, 0.045) * np.where(a == HIGH_PASS, 0.75, 1.0)
        speed = np.where(lofted, long_speed, short_speed)
        lead = self.vel[rows, mate] * (dist / speed)[:, None]
        target = np.where(is_shot[:, None], to_goal, to_mate + lead)
        d = np.where(is_shot, shot_dist, _norm(target))

        spread = np.where(a == HIGH_PASS, 1.5, np.where(a == LONG_PASS, 1.2, 1.0))
        sigma = spread * (cfg.noise_base + cfg.noise_per_distance * d + cfg.noise_pressure * pressure)
        direction = _rotate(_unit(target), sigma * noise[:, 0])
        speed = np.where(is_shot, cfg.shot_speed * (1.0 + 0.05 * noise[:, 2]), speed)
        # lofted: flight time d / speed, landing near the target, with range noise
        flight = d / speed * (1.0 + 0.1 * spread * noise[:, 1])
        vz = np.where(lofted, 0.5 * cfg.gravity * np.maximum(flight, 1.0), 0.0)

        vel = np.concatenate([direction * speed[:, None], vz[:, None]], -1).astype(np.float32)
        self.ball_vel = np.where(kick[:, None], vel, self.ball_vel)
        self.kick_cooldown[rows[kick], slot[kick]] = 3
        self.shot_live = np.where(kick, is_shot, self.shot_live)
        # the defender was committed to the carrier: it reacts to the kick only after a delay
        self.defender_react = np.where(kick, self.defender_delay, self.defender_react)
        self.owner = np.where(kick, _NO_OWNER, self.owner)

    def _move_attackers(self):
        cfg = self.config
        att = slice(1, 4)
        direction = DIRECTIONS[self.move_dir]                           # [B, 3, 2]
        carrier = self.owner[:, None] == np.arange(1, 4)[None, :]
        speed = np.where(self.sprinting, cfg.sprint_speed, cfg.run_speed)
        speed = speed * np.where(carrier, 0.9, 1.0) * np.where(carrier & self.dribbling, 0.7, 1.0)
        target = direction * speed[..., None]
        down = (self.slide_timer > 0) & (self.slide_timer <= 2)
        target = np.where(down[..., None], 0.0, target)
        vel = _steer(self.vel[:, att], target, cfg.acceleration)
        sliding = self.slide_timer > 2
        vel = np.where(sliding[..., None], self.facing[:, att] * (cfg.sprint_speed * 1.3), vel)
        self.vel[:, att] = vel
        self.pos[:, att] = self._clip_players(self.pos[:, att] + vel)
        moving = self.move_dir > 0
        self.facing[:, att] = np.where(moving[..., None], direction, self.facing[:, att])

    @staticmethod
    def _clip_players(p: np.ndarray) -> np.ndarray:
        # players may stray a little past the lines, not far
        return np.stack([np.clip(p[..., 0], -1.1, 1.1), np.clip(p[..., 1], -0.5, 0.5)], -1)

    def _move_opponents(self, heading_noise: np.ndarray, unif: np.ndarray):
        cfg = self.config
        B = self.num_envs
        rows = np.arange(B)
        owned = (self.owner >= 1) & (self.owner <= 3)
        goal = np.array([PITCH_X, 0.0], np.float32)
        ball = self.ball[:, :2]
        carrier_pos = self.pos[rows, np.clip(self.owner, 0, NUM_PLAYERS - 1)]

        # ---- defender: goal-side of the carrier, or where a loose ball will land / roll to
        goal_side = carrier_pos + 0.015 * _unit(goal - carrier_pos)
        steps_ahead = np.where(self.ball_vel[:, 2] != 0, 2.0 * self.ball_vel[:, 2] / cfg.gravity, 5.0)
        ball_ahead = ball + self.ball_vel[:, :2] * np.clip(steps_ahead, 0.0, 20.0)[:, None]
        target = np.where(owned[:, None], goal_side, ball_ahead)
        dp = self.pos[:, DEFENDER]
        to_target = target - dp
        dist = _norm(to_target)
        heading = _rotate(_unit(to_target), 0.3 * (1.0 - cfg.difficulty) * heading_noise)
        want = heading * np.minimum(self.defender_speed, dist)[:, None]
        hesitate = (unif[:, 0] < self.defender_hesitation) | (self.defender_react > 0)
        self.defender_react = np.maximum(self.defender_react - 1, 0)
        want = np.where(hesitate[:, None], self.vel[:, DEFENDER], want)
        want = np.where((self.stun[:, DEFENDER] > 0)[:, None], 0.0, want)
        v = _steer(self.vel[:, DEFENDER], want, cfg.acceleration)
        self.vel[:, DEFENDER] = v
        self.pos[:, DEFENDER] = self._clip_players(dp + v)

        # ---- keeper: on its line level with the ball; out to a close carrier; dive at shots
        kp = self.pos[:, KEEPER]
        line = np.stack([np.full(B, PITCH_X - 0.01, np.float32), np.clip(0.5 * ball[:, 1], -0.035, 0.035)], -1)
        # a close carrier: come off the line on the goal-carrier line to narrow the angle, and
        # go for the ball itself once the carrier is within half the rush distance
        to_carrier = carrier_pos - goal
        d_carrier = _norm(to_carrier)
        narrow = goal + _unit(to_carrier) * np.minimum(0.04, 0.5 * d_carrier)[:, None]
        out = np.where((d_carrier < 0.5 * self.keeper_rush_distance)[:, None], carrier_pos, narrow)
        rush = owned & (d_carrier < self.keeper_rush_distance)
        target = np.where(rush[:, None], out, line)
        speed = np.full(B, self.keeper_speed, np.float32)
        # a shot on its way: move to where the ball's path crosses the keeper's x
        bvx = self.ball_vel[:, 0]
        incoming = self.shot_live & (bvx > 1e-4) & (unif[:, 1] < self.keeper_reaction)
        y_cross = ball[:, 1] + self.ball_vel[:, 1] * (kp[:, 0] - ball[:, 0]) / np.where(bvx > 1e-4, bvx, 1.0)
        dive = np.stack([kp[:, 0], np.clip(y_cross, -0.07, 0.07)], -1)
        target = np.where(incoming[:, None], dive, target)
        speed = np.where(incoming, self.keeper_dive_speed, speed)
        to_target = target - kp
        want = _unit(to_target) * np.minimum(speed, _norm(to_target))[:, None]
        v = np.where(incoming[:, None], want, _steer(self.vel[:, KEEPER], want, cfg.acceleration))
        self.vel[:, KEEPER] = v
        self.pos[:, KEEPER] = self._clip_players(kp + v)

    def _attach_ball_to_owner(self):
        rows = np.arange(self.num_envs)
        owned = self.owner >= 0
        slot = np.clip(self.owner, 0, NUM_PLAYERS - 1)
        at = self.pos[rows, slot] + 0.008 * self.facing[rows, slot]
        self.ball[:, :2] = np.where(owned[:, None], at, self.ball[:, :2])
        self.ball[:, 2] = np.where(owned, 0.0, self.ball[:, 2])
        vel = np.concatenate([self.vel[rows, slot], np.zeros((self.num_envs, 1), np.float32)], -1)
        self.ball_vel = np.where(owned[:, None], vel, self.ball_vel)

    def _move_ball(self, unif: np.ndarray):
        """Carry an owned ball; fly a free one, with first touch, goal and out-of-play along the
        step's path. Returns ``(goal [B], out [B])``."""
        cfg = self.config
        B = self.num_envs
        rows = np.arange(B)
        free = self.owner == _NO_OWNER
        self._attach_ball_to_owner()

        b0 = self.ball.copy()
        v = self.ball_vel
        airborne = (b0[:, 2] > 0) | (v[:, 2] > 0)
        b1 = b0 + v
        vz = np.where(airborne, v[:, 2] - cfg.gravity, 0.0)
        landed = airborne & (b1[:, 2] <= 0)
        b1[:, 2] = np.maximum(b1[:, 2], 0.0)
        # rolling: constant deceleration; a landing ball loses half its speed; no drag in flight
        sp = _norm(v[:, :2])
        rolled = np.maximum(sp - cfg.ball_deceleration, 0.0) / np.maximum(sp, 1e-8)
        keep = np.where(landed, 0.5, np.where(airborne, 1.0, rolled))
        vxy = v[:, :2] * keep[:, None]
        new_vel = np.concatenate([vxy, np.where(landed, 0.0, vz)[:, None]], -1).astype(np.float32)
        new_vel[np.abs(new_vel).max(1) < 1e-4] = 0.0

        # first touch along the path b0 -> b1 (players at their new positions)
        seg = b1[:, :2] - b0[:, :2]                                     # [B, 2]
        seg2 = np.maximum((seg * seg).sum(-1), 1e-12)
        rel = self.pos - b0[:, None, :2]                                # [B, 6, 2]
        s = np.clip((rel * seg[:, None, :]).sum(-1) / seg2[:, None], 0.0, 1.0)  # [B, 6]
        gap = _norm(rel - s[..., None] * seg[:, None, :])
        z_at = b0[:, None, 2] + s * (b1[:, None, 2] - b0[:, None, 2])
        speed = _norm(v[:, :2])
        reach = self._reach
        p_touch = np.empty((B, NUM_PLAYERS), np.float32)
        p_touch[:, OWN_KEEPER] = 0.0
        p_touch[:, ATTACKERS] = np.clip(1.0 - np.maximum(speed - 0.03, 0.0) / 0.06, 0.3, 1.0)[:, None]
        # a ball straight at the keeper is held; at the edge of its reach, keeper_save_prob
        centred = np.clip(1.0 - gap[:, KEEPER] / cfg.keeper_reach, 0.0, 1.0)
        p_touch[:, KEEPER] = self.keeper_save_prob + (1.0 - self.keeper_save_prob) * centred
        p_touch[:, DEFENDER] = self.intercept_prob * np.clip(1.0 - speed / 0.09, 0.1, 1.0)
        # one draw per player: uniform columns 2..7
        can = (gap < reach) & (z_at < 0.03) & (self.kick_cooldown == 0) & (unif[:, 2:8] < p_touch)
        can &= self._can_touch
        can[:, DEFENDER] &= self.stun[:, DEFENDER] == 0
        can &= free[:, None]
        s_touch = np.where(can, s, np.inf)
        first = s_touch.argmin(1)
        s_first = s_touch[rows, first]

        # where the path leaves the pitch (parameter in [0, 1], inf if it stays in)
        def crossing(c0, c1, bound):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (bound - c0) / (c1 - c0)
            return np.where((c0 <= bound) & (c1 > bound) | (c0 >= bound) & (c1 < bound), t, np.inf)

        s_goal_line = crossing(b0[:, 0], b1[:, 0], PITCH_X)
        s_exit = np.minimum.reduce([
            s_goal_line, crossing(b0[:, 0], b1[:, 0], -PITCH_X),
            crossing(b0[:, 1], b1[:, 1], PITCH_Y), crossing(b0[:, 1], b1[:, 1], -PITCH_Y),
        ])
        # a ball already outside (set by hand) counts as leaving at once
        outside = (np.abs(b0[:, 0]) > PITCH_X) | (np.abs(b0[:, 1]) > PITCH_Y)
        s_exit = np.where(outside, 0.0, s_exit)
        touched = free & np.isfinite(s_first) & (s_first <= s_exit)
        leaves = free & np.isfinite(s_exit) & ~touched
        s_line = np.where(np.isfinite(s_goal_line), s_goal_line, 0.0)
        y_at_line = b0[:, 1] + s_line * seg[:, 1]
        z_at_line = b0[:, 2] + s_line * (b1[:, 2] - b0[:, 2])
        goal = leaves & (s_exit == s_goal_line) & (np.abs(y_at_line) < GOAL_HALF_WIDTH) & (z_at_line < CROSSBAR)
        out = leaves & ~goal

        self.ball = np.where(free[:, None], b1, self.ball).astype(np.float32)
        self.ball_vel = np.where(free[:, None], new_vel, self.ball_vel)
        self.owner = np.where(touched, first, self.owner)
        self.shot_live &= free & ~touched
        self._attach_ball_to_owner()
        return goal, out

    def _tackles(self, unif: np.ndarray):
        """The defender tackles and the keeper claims a carrier within reach."""
        cfg = self.config
        rows = np.arange(self.num_envs)
        owned = (self.owner >= 1) & (self.owner <= 3)
        carrier = self.pos[rows, np.clip(self.owner, 0, NUM_PLAYERS - 1)]
        agent = np.clip(self.owner - 1, 0, 2)
        dribble = self.dribbling[rows, agent]
        sprint = self.sprinting[rows, agent]
        p = self.tackle_prob * np.where(dribble, 0.5, 1.0) * np.where(sprint & ~dribble, 1.2, 1.0)
        # a tackle from behind a running carrier rarely wins the ball cleanly
        behind = (self.vel[rows, np.clip(self.owner, 0, NUM_PLAYERS - 1)] * (self.pos[:, DEFENDER] - carrier)).sum(-1) < 0
        p = p * np.where(behind, 0.5, 1.0)
        near = owned & (_norm(self.pos[:, DEFENDER] - carrier) < cfg.tackle_radius) & (self.stun[:, DEFENDER] == 0)
        won = near & (unif[:, 8] < p)
        missed = near & ~won
        self.stun[:, DEFENDER] = np.where(missed, 3, self.stun[:, DEFENDER])
        claim = owned & ~won & (_norm(self.pos[:, KEEPER] - carrier) < cfg.keeper_reach) & (unif[:, 9] < self.keeper_claim_prob)
        self.owner = np.where(won, DEFENDER, np.where(claim, KEEPER, self.owner))
        self._attach_ball_to_owner()

    # ------------------------------------------------------------------ observation
    def _observe(self) -> np.ndarray:
        cfg = self.config
        team = np.where(self.owner < 0, -1, np.where(self.owner <= 3, 0, 1))
        sticky = None
        if cfg.include_sticky_actions:
            sticky = np.zeros((self.num_envs, self.num_agents, 10), np.float32)
            sticky[..., :8] = np.eye(9, dtype=np.float32)[self.move_dir][..., 1:]
            sticky[..., 8] = self.sprinting
            sticky[..., 9] = self.dribbling
        return encode_observation(
            self.pos, self.pos[:, ATTACKERS], self.ball, team, np.zeros(self.num_envs, np.int64),
            player_vel=self.vel if cfg.include_velocities else None,
            ball_vel=self.ball_vel if cfg.include_velocities else None, sticky=sticky,
        )


def encode_observation(players, agents, ball, owner_team, game_mode, player_vel=None,
                       ball_vel=None, sticky=None) -> np.ndarray:
    """The per-agent observation of the module card, shared with the ``gfootball`` adapter.

    Args:
        players: ``[B, 6, 2]`` positions (left team 4, right team 2, GRF order).
        agents: ``[B, N, 2]`` positions of the observing agents.
        ball: ``[B, 3]``; owner_team: ``[B]`` int, GRF's ``ball_owned_team`` (-1, 0, 1);
        game_mode: ``[B]`` int in ``[0, 7)``.
        player_vel, ball_vel: ``[B, 6, 2]`` and ``[B, 3]`` (appended when given).
        sticky: ``[B, N, 10]`` GRF sticky-action flags (appended when given).

    Returns ``[B, N, 25 (+15) (+10)]`` float32."""
    B, N = agents.shape[:2]
    rel = (players[:, None, :, :] - agents[:, :, None, :]).reshape(B, N, -1)
    ball_rel = ball[:, None, :] - np.concatenate([agents, np.zeros((B, N, 1), agents.dtype)], -1)
    owner = np.eye(3, dtype=np.float32)[np.asarray(owner_team) + 1]     # none, left, right
    mode = np.eye(GAME_MODES, dtype=np.float32)[np.asarray(game_mode)]
    parts = [rel, ball_rel, np.broadcast_to(owner[:, None], (B, N, 3)),
             np.broadcast_to(mode[:, None], (B, N, GAME_MODES))]
    if player_vel is not None:
        vel = np.concatenate([player_vel.reshape(B, -1), ball_vel], -1)
        parts.append(np.broadcast_to(vel[:, None], (B, N, vel.shape[-1])))
    if sticky is not None:
        parts.append(sticky)
    return np.concatenate(parts, -1).astype(np.float32)


def make_soccer(num_envs: int = 1, seed: int | None = None, **overrides) -> SoccerEnv:
    """Build :class:`SoccerEnv`; ``overrides`` are :class:`SoccerConfig` fields."""
    return SoccerEnv(num_envs=num_envs, seed=seed, config=configure(SoccerConfig, overrides))


__all__ = ["SoccerEnv", "SoccerConfig", "make_soccer", "encode_observation", "ACTION_NAMES", "DIRECTIONS"]
