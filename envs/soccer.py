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
 1-8  left..bottom_left    sticky run direction, in this order: left, top_left, top,
                           top_right, right, bottom_right, bottom, bottom_left (``top`` is ``-y``)
 9    long_pass            lofted pass (flies over players, lands at the target)
10    high_pass            higher, slower lob; noisier than long_pass
11    short_pass           ground pass; can be intercepted on the way
12    shot                 ground shot at the goal, aimed at the post on the side the player
                           faces (``top``/``bottom`` component) or at the centre
13    sprint               sticky sprint on (faster, easier to tackle while carrying)
14    release_direction    stop running
15    release_sprint       sprint off
16    sliding              slide in the facing direction for 3 steps, then 2 steps down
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

**Positions**: ``info["positions"]`` (float32 [B, 3, 2], in the info of ``reset()`` and of every
``step()``): the three attackers' ``(x, y)`` on the pitch, in the pitch units above (not
metres: GRF's pitch is 2 units long and 0.84 wide, ``+y`` down the screen), the positions of the
returned observation (in a row that finished in the step, the new episode's start positions).
The opponents and the own keeper are no agents and have no entry. The attackers are always
alive, so every entry is a real position. A new array each call.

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
no player stamina, collisions, fouls, offside, headers or ball spin; the own keeper never moves
and a carried ball never leaves the pitch (both as in GRF with :data:`GRF_CALIBRATED`);
an own goal (ball over ``x = -1``) counts as out of play with reward 0 (GRF's scoring reward
would give -1; it cannot practically happen here); opponents are simple scripts, not GRF's
built-in AI, so success rates are not comparable with the paper's numbers.

Settings: see :class:`SoccerConfig`; every constant of the dynamics is one of its documented
fields (the formulas above with their default values), and the opponents' ``x + y d`` are its
``(x, y)`` pairs. ``set_state`` builds hand-made positions (tests, demos).
Version history: v0 (this file; the defaults are v0's dynamics, checked against a recorded
trajectory in ``tests/envs/test_soccer.py``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .base import MultiAgentVectorEnv, NumpyRNGState, check_actions, check_count, configure, episode_info

#: GRF's default action set, by index (``Discrete(19)``)
ACTION_NAMES = (
    "idle", "left", "top_left", "top", "top_right", "right", "bottom_right", "bottom",
    "bottom_left", "long_pass", "high_pass", "short_pass", "shot", "sprint",
    "release_direction", "release_sprint", "sliding", "dribble", "release_dribble",
)
IDLE, LONG_PASS, HIGH_PASS, SHORT_PASS, SHOT, SPRINT = 0, 9, 10, 11, 12, 13
RELEASE_DIRECTION, RELEASE_SPRINT, SLIDING, DRIBBLE, RELEASE_DRIBBLE = 14, 15, 16, 17, 18

_S = np.float32(np.sqrt(0.5))
#: unit run direction of actions 0..8 (0: none); +y is the bottom of the screen, as in GRF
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
# SoccerConfig fields that are pairs of floats (the opponents' (a, b): a + b * difficulty)
_PAIRS = ("lob_speed", "lob_speed_range", "player_bounds", "defender_speed", "defender_hesitation",
          "defender_heading_noise", "defender_kick_delay", "tackle_prob", "intercept_prob", "keeper_speed",
          "keeper_reaction", "keeper_dive_speed", "keeper_save_prob", "keeper_claim_prob",
          "keeper_rush_distance")


@dataclass(frozen=True)
class SoccerConfig:
    """Settings of :class:`SoccerEnv` (distances in GRF pitch units, times in 0.1 s steps).

    Each ``(a, b)`` pair among the opponents' settings is the value ``a + b d`` at
    ``difficulty`` d.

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

    Kicks:
        pass_arrival_speed (float): speed at which a ground pass reaches the receiver (default:
            :obj:`0.018`); launched at ``sqrt(pass_arrival_speed^2 + 2 ball_deceleration d)``.
        pass_max_speed (float): cap on the launch speed of a ground pass (default: :obj:`0.055`).
        lob_speed (tuple): ground speed of a lofted pass over ``d`` is ``lob_speed[0] +
            lob_speed[1] d`` (default: :obj:`(0.012, 0.03)`) ...
        lob_speed_range (tuple): ... clipped to this range (default: :obj:`(0.02, 0.045)`).
        high_pass_speed_factor (float): a high pass's ground speed relative to a long pass's
            (default: :obj:`0.75`).
        long_pass_noise_factor (float): angle-noise multiplier of a long pass (default: :obj:`1.2`).
        high_pass_noise_factor (float): angle-noise multiplier of a high pass (default: :obj:`1.5`).
        lob_range_noise (float): std of a lofted pass's relative range error, times the noise
            multiplier (default: :obj:`0.1`).
        shot_speed_noise (float): std of a shot's relative speed error (default: :obj:`0.05`).
        shot_aim_facing (float): ``|facing_y|`` above which a shot goes to a post instead of
            the centre (default: :obj:`0.3`).
        kick_cooldown_steps (int): steps after a kick before the kicker may touch the ball
            (default: :obj:`3`).

    Ball:
        ball_offset (float): an owned ball sits this far in front of its owner (default: :obj:`0.008`).
        landing_speed_kept (float): fraction of the ground speed a lofted ball keeps on landing
            (default: :obj:`0.5`).
        ball_stop_speed (float): a free ball slower than this stops (default: :obj:`1e-4`).
        control_height (float): a ball above this height cannot be controlled (default: :obj:`0.03`).
        receive_easy_speed (float): attackers receive slower balls for sure (default: :obj:`0.03`) ...
        receive_speed_range (float): ... and lose that certainty linearly over this much more
            speed (default: :obj:`0.06`) ...
        receive_min_prob (float): ... down to this probability (default: :obj:`0.3`).
        intercept_speed_limit (float): the defender's interception chance falls linearly to
            ``intercept_min_factor`` of ``intercept_prob`` at this ball speed (default: :obj:`0.09`).
        intercept_min_factor (float): see ``intercept_speed_limit`` (default: :obj:`0.1`).

    Attackers:
        carry_speed_factor (float): the carrier's speed relative to running (default: :obj:`0.9`).
        dribble_speed_factor (float): a dribbling carrier's further factor (default: :obj:`0.7`).
        slide_speed_factor (float): a slide's speed relative to ``sprint_speed`` (default: :obj:`1.3`).
        slide_steps (int): steps of a slide (default: :obj:`3`).
        slide_recovery_steps (int): steps on the ground after it (default: :obj:`2`).
        player_bounds (tuple): ``(|x|, |y|)`` limits of player positions (default: :obj:`(1.1, 0.5)`).

    Opponents:
        defender_speed (tuple): per step (default: :obj:`(0.008, 0.005)`).
        defender_hesitation (tuple): probability per step of keeping the old velocity
            (default: :obj:`(0.3, -0.3)`).
        defender_heading_noise (tuple): std of the heading noise, radians (default: :obj:`(0.3, -0.3)`).
        defender_kick_delay (tuple): steps before the defender reacts to a kick, rounded
            (default: :obj:`(3.0, -2.0)`).
        tackle_prob (tuple): a tackle's chance of winning the ball (default: :obj:`(0.15, 0.45)`).
        intercept_prob (tuple): chance of intercepting a slow ground ball within reach
            (default: :obj:`(0.25, 0.5)`).
        keeper_speed (tuple): per step (default: :obj:`(0.008, 0.006)`).
        keeper_reaction (tuple): probability per step of reacting to a shot (default: :obj:`(0.3, 0.4)`).
        keeper_dive_speed (tuple): per step (default: :obj:`(0.006, 0.006)`).
        keeper_save_prob (tuple): save chance at the edge of its reach (default: :obj:`(0.4, 0.4)`).
        keeper_claim_prob (tuple): chance per step of taking the ball off a carrier within reach
            (default: :obj:`(0.3, 0.5)`).
        keeper_rush_distance (tuple): carrier distance to goal at which the keeper comes out
            (default: :obj:`(0.2, 0.1)`).
        defender_goal_side (float): how far in front of the carrier (towards the goal) the
            defender presses (default: :obj:`0.015`).
        defender_lookahead (float): steps ahead of a rolling ball the defender runs to
            (default: :obj:`5.0`).
        defender_max_lookahead (float): cap on the steps ahead of any loose ball (default: :obj:`20.0`).
        tackle_recovery_steps (int): steps the defender is down after a missed tackle (default: :obj:`2`).
        dribble_tackle_factor (float): tackle chance factor against a dribbler (default: :obj:`0.5`).
        sprint_tackle_factor (float): against a sprinter (default: :obj:`1.2`).
        behind_tackle_factor (float): from behind a running carrier (default: :obj:`0.5`).
        keeper_line_offset (float): the keeper's line, inside the goal line (default: :obj:`0.01`).
        keeper_track (float): the keeper stands level with this fraction of the ball's ``y``
            (default: :obj:`0.5`) ...
        keeper_track_max (float): ... at most this far off centre (default: :obj:`0.035`).
        keeper_narrow_max (float): how far out it comes to narrow the angle (default: :obj:`0.04`) ...
        keeper_narrow_fraction (float): ... at most this fraction of the carrier's distance
            (default: :obj:`0.5`).
        keeper_charge_fraction (float): within this fraction of ``keeper_rush_distance`` it goes
            for the ball (default: :obj:`0.5`).
        keeper_dive_range (float): ``|y|`` reach of a dive (default: :obj:`0.07`).

    Own keeper:
        own_keeper_line (float): the ``x`` the attackers' own keeper walks out to, on ``y = 0``
            (default: :obj:`-1.0`, its start) ...
        own_keeper_speed (float): ... at this speed per step (default: :obj:`0.0`: it never
            moves; GRF's walks out to about ``-0.83`` in its first 20 steps, see
            :data:`GRF_CALIBRATED`).
        carried_ball_leaves (bool): a ball carried over a line leaves the pitch too (a goal if
            it crosses the goal mouth), as in GRF, where a player can dribble the ball into the
            net (default: :obj:`False`, v0: only a free ball can leave).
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
    # kicks
    pass_arrival_speed: float = 0.018
    pass_max_speed: float = 0.055
    lob_speed: tuple = (0.012, 0.03)
    lob_speed_range: tuple = (0.02, 0.045)
    high_pass_speed_factor: float = 0.75
    long_pass_noise_factor: float = 1.2
    high_pass_noise_factor: float = 1.5
    lob_range_noise: float = 0.1
    shot_speed_noise: float = 0.05
    shot_aim_facing: float = 0.3
    kick_cooldown_steps: int = 3
    # ball
    ball_offset: float = 0.008
    landing_speed_kept: float = 0.5
    ball_stop_speed: float = 1e-4
    control_height: float = 0.03
    receive_easy_speed: float = 0.03
    receive_speed_range: float = 0.06
    receive_min_prob: float = 0.3
    intercept_speed_limit: float = 0.09
    intercept_min_factor: float = 0.1
    # attackers
    carry_speed_factor: float = 0.9
    dribble_speed_factor: float = 0.7
    slide_speed_factor: float = 1.3
    slide_steps: int = 3
    slide_recovery_steps: int = 2
    player_bounds: tuple = (1.1, 0.5)
    # opponents: (a, b) pairs are a + b * difficulty
    defender_speed: tuple = (0.008, 0.005)
    defender_hesitation: tuple = (0.3, -0.3)
    defender_heading_noise: tuple = (0.3, -0.3)
    defender_kick_delay: tuple = (3.0, -2.0)
    tackle_prob: tuple = (0.15, 0.45)
    intercept_prob: tuple = (0.25, 0.5)
    keeper_speed: tuple = (0.008, 0.006)
    keeper_reaction: tuple = (0.3, 0.4)
    keeper_dive_speed: tuple = (0.006, 0.006)
    keeper_save_prob: tuple = (0.4, 0.4)
    keeper_claim_prob: tuple = (0.3, 0.5)
    keeper_rush_distance: tuple = (0.2, 0.1)
    defender_goal_side: float = 0.015
    defender_lookahead: float = 5.0
    defender_max_lookahead: float = 20.0
    tackle_recovery_steps: int = 2
    dribble_tackle_factor: float = 0.5
    sprint_tackle_factor: float = 1.2
    behind_tackle_factor: float = 0.5
    keeper_line_offset: float = 0.01
    keeper_track: float = 0.5
    keeper_track_max: float = 0.035
    keeper_narrow_max: float = 0.04
    keeper_narrow_fraction: float = 0.5
    keeper_charge_fraction: float = 0.5
    keeper_dive_range: float = 0.07
    # own keeper
    own_keeper_line: float = -1.0
    own_keeper_speed: float = 0.0
    carried_ball_leaves: bool = False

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
        for name in _PAIRS:
            value = getattr(self, name)
            try:
                pair = tuple(float(x) for x in value)
            except TypeError:
                pair = ()
            if len(pair) != 2 or not np.isfinite(pair).all():
                raise ValueError(f"{name}: expected a pair of finite floats, got {value!r}")
            object.__setattr__(self, name, pair)     # lists (from JSON) become tuples
        for name in ("pass_arrival_speed", "pass_max_speed", "high_pass_speed_factor", "ball_offset",
                     "ball_stop_speed", "control_height", "receive_speed_range", "intercept_speed_limit",
                     "carry_speed_factor", "dribble_speed_factor", "slide_speed_factor"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name}: expected a float > 0, got {getattr(self, name)!r}")
        for name in ("long_pass_noise_factor", "high_pass_noise_factor", "lob_range_noise", "shot_speed_noise",
                     "shot_aim_facing", "landing_speed_kept", "receive_easy_speed", "receive_min_prob",
                     "intercept_min_factor", "defender_goal_side", "defender_lookahead", "defender_max_lookahead",
                     "dribble_tackle_factor", "sprint_tackle_factor", "behind_tackle_factor", "keeper_line_offset",
                     "keeper_track", "keeper_track_max", "keeper_narrow_max", "keeper_narrow_fraction",
                     "keeper_charge_fraction", "keeper_dive_range", "own_keeper_speed"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name}: expected a float >= 0, got {getattr(self, name)!r}")
        for name in ("kick_cooldown_steps", "slide_steps", "slide_recovery_steps", "tackle_recovery_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name}: expected an int >= 0, got {v!r}")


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


class SoccerEnv(NumpyRNGState, MultiAgentVectorEnv):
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

    def __init__(self, config: SoccerConfig | None = None, num_envs: int = 1, seed: int | None = None):
        # (config, num_envs, seed): the order of every simulator's constructor
        if config is not None and not isinstance(config, SoccerConfig):
            raise ValueError(f"config: expected a SoccerConfig or None, got {type(config).__name__}")
        self.config = config if config is not None else SoccerConfig()
        self.num_envs = check_count("num_envs", num_envs)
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
        """The opponents' parameters at ``difficulty`` d: ``a + b d`` for each ``(a, b)`` pair
        of :class:`SoccerConfig` (the kick delay rounded to whole steps)."""
        cfg = self.config
        d = float(cfg.difficulty)
        at = lambda pair: pair[0] + pair[1] * d
        self.defender_speed = at(cfg.defender_speed)
        self.defender_hesitation = at(cfg.defender_hesitation)
        self.defender_heading_noise = at(cfg.defender_heading_noise)
        self.defender_delay = int(round(at(cfg.defender_kick_delay)))
        self.tackle_prob = at(cfg.tackle_prob)
        self.intercept_prob = at(cfg.intercept_prob)
        self.keeper_speed = at(cfg.keeper_speed)
        self.keeper_reaction = at(cfg.keeper_reaction)
        self.keeper_dive_speed = at(cfg.keeper_dive_speed)
        self.keeper_save_prob = at(cfg.keeper_save_prob)
        self.keeper_claim_prob = at(cfg.keeper_claim_prob)
        self.keeper_rush_distance = at(cfg.keeper_rush_distance)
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
        return obs, {"alive": alive, "positions": self._positions()}

    def _positions(self) -> np.ndarray:
        """``info["positions"]``: the attackers' ``(x, y)`` [B, 3, 2] float32, a new array."""
        return self.pos[:, ATTACKERS].copy()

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
        self._move_own_keeper()
        carrier_pos = self._carrier_position()
        self._move_defender(carrier_pos, noise[:, 3], unif[:, 0])
        self._move_keeper(carrier_pos, unif[:, 1])
        goal, out = self._move_ball(unif[:, 2:8])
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
        info["positions"] = self._positions()  # after the resets: those of the returned obs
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
    # One step runs, in this order: _apply_commands, _kick, _move_attackers, _move_defender,
    # _move_keeper, _move_ball (_integrate_ball, _first_touch, _leaving_point), _tackles.
    def _apply_commands(self, act: np.ndarray):
        """Sticky commands: run direction, sprint, dribble; sliding starts a slide of
        ``slide_steps`` steps followed by ``slide_recovery_steps`` steps on the ground."""
        cfg = self.config
        is_move = (act >= 1) & (act <= 8)
        if cfg.sticky_actions:
            self.move_dir = np.where(is_move, act, np.where(act == RELEASE_DIRECTION, 0, self.move_dir))
        else:
            self.move_dir = np.where(is_move, act, 0)
        self.sprinting = np.where(act == SPRINT, True, np.where(act == RELEASE_SPRINT, False, self.sprinting))
        self.dribbling = np.where(act == DRIBBLE, True, np.where(act == RELEASE_DRIBBLE, False, self.dribbling))
        carrier = self.owner[:, None] == np.arange(1, 4)[None, :]           # [B, 3]
        start_slide = (act == SLIDING) & ~carrier & (self.slide_timer == 0)
        total = cfg.slide_steps + cfg.slide_recovery_steps
        self.slide_timer = np.where(start_slide, total, np.maximum(self.slide_timer - 1, 0))

    def _pressure(self, at: np.ndarray) -> np.ndarray:
        """``max(0, 1 - d / pressure_radius)`` with ``d`` the nearest opponent's distance. [B]"""
        d = _norm(self.pos[:, KEEPER:] - at[:, None, :]).min(1)
        return np.clip(1.0 - d / self.config.pressure_radius, 0.0, 1.0)

    def _pass_target(self, agent: np.ndarray, src: np.ndarray, face: np.ndarray):
        """The teammate best aligned with the passer's facing (largest cosine): its slot [B],
        the vector to it [B, 2] and its distance [B]."""
        rows = np.arange(self.num_envs)
        mates = self.pos[:, ATTACKERS] - src[:, None, :]                # [B, 3, 2]
        cos = (_unit(mates) * face[:, None, :]).sum(-1)                 # [B, 3]
        cos[rows, agent] = -np.inf
        mate = cos.argmax(1) + 1
        to_mate = self.pos[rows, mate] - src
        return mate, to_mate, _norm(to_mate)

    def _shot_target(self, src: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Vector from ``src`` to the aimed point: ``(1, +-shot_aim)`` on the side the shooter
        faces when ``|facing_y| > shot_aim_facing``, else the goal's centre. [B, 2]"""
        cfg = self.config
        aim_y = cfg.shot_aim * np.sign(np.where(np.abs(face[:, 1]) > cfg.shot_aim_facing, face[:, 1], 0.0))
        return np.stack([PITCH_X - src[:, 0], aim_y - src[:, 1]], -1)

    def _kick_speed(self, a: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Ground speed of a pass over ``dist`` [B]: a ground pass ``min(sqrt(v_a^2 + 2 k
        dist), pass_max_speed)`` (arrives at ``v_a = pass_arrival_speed`` under the rolling
        deceleration ``k``); a lofted one ``clip(c0 + c1 dist, lo, hi)`` (``lob_speed``,
        ``lob_speed_range``), times ``high_pass_speed_factor`` for a high pass."""
        cfg = self.config
        lofted = (a == LONG_PASS) | (a == HIGH_PASS)
        short_speed = np.minimum(np.sqrt(cfg.pass_arrival_speed ** 2 + 2.0 * cfg.ball_deceleration * dist),
                                 cfg.pass_max_speed)
        # lofted: slower over the ground so that the flight is long enough to clear a player
        # (peak height gravity * T^2 / 8 for a flight of T steps)
        long_speed = np.clip(cfg.lob_speed[0] + cfg.lob_speed[1] * dist, *cfg.lob_speed_range) \
            * np.where(a == HIGH_PASS, cfg.high_pass_speed_factor, 1.0)
        return np.where(lofted, long_speed, short_speed)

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
        mate, to_mate, dist = self._pass_target(agent, src, face)
        to_goal = self._shot_target(src, face)
        shot_dist = _norm(to_goal)

        is_shot = a == SHOT
        lofted = (a == LONG_PASS) | (a == HIGH_PASS)
        speed = self._kick_speed(a, dist)
        # lead the receiver by its velocity over the ball's rough travel time
        lead = self.vel[rows, mate] * (dist / speed)[:, None]
        target = np.where(is_shot[:, None], to_goal, to_mate + lead)
        d = np.where(is_shot, shot_dist, _norm(target))

        spread = np.where(a == HIGH_PASS, cfg.high_pass_noise_factor,
                          np.where(a == LONG_PASS, cfg.long_pass_noise_factor, 1.0))
        sigma = spread * (cfg.noise_base + cfg.noise_per_distance * d + cfg.noise_pressure * pressure)
        direction = _rotate(_unit(target), sigma * noise[:, 0])
        speed = np.where(is_shot, cfg.shot_speed * (1.0 + cfg.shot_speed_noise * noise[:, 2]), speed)
        # lofted: flight time d / speed, landing near the target, with range noise
        flight = d / speed * (1.0 + cfg.lob_range_noise * spread * noise[:, 1])
        vz = np.where(lofted, 0.5 * cfg.gravity * np.maximum(flight, 1.0), 0.0)

        vel = np.concatenate([direction * speed[:, None], vz[:, None]], -1).astype(np.float32)
        self.ball_vel = np.where(kick[:, None], vel, self.ball_vel)
        self.kick_cooldown[rows[kick], slot[kick]] = cfg.kick_cooldown_steps
        self.shot_live = np.where(kick, is_shot, self.shot_live)
        # the defender was committed to the carrier: it reacts to the kick only after a delay
        self.defender_react = np.where(kick, self.defender_delay, self.defender_react)
        self.owner = np.where(kick, _NO_OWNER, self.owner)

    def _move_attackers(self):
        """Run (``run_speed``) or sprint (``sprint_speed``) in the sticky direction, times
        ``carry_speed_factor`` with the ball and ``dribble_speed_factor`` more when dribbling,
        with bounded acceleration; a slide moves at ``slide_speed_factor * sprint_speed``."""
        cfg = self.config
        att = slice(1, 4)
        direction = DIRECTIONS[self.move_dir]                           # [B, 3, 2]
        carrier = self.owner[:, None] == np.arange(1, 4)[None, :]
        speed = np.where(self.sprinting, cfg.sprint_speed, cfg.run_speed)
        speed = speed * np.where(carrier, cfg.carry_speed_factor, 1.0) \
            * np.where(carrier & self.dribbling, cfg.dribble_speed_factor, 1.0)
        target = direction * speed[..., None]
        down = (self.slide_timer > 0) & (self.slide_timer <= cfg.slide_recovery_steps)
        target = np.where(down[..., None], 0.0, target)
        vel = _steer(self.vel[:, att], target, cfg.acceleration)
        sliding = self.slide_timer > cfg.slide_recovery_steps
        vel = np.where(sliding[..., None], self.facing[:, att] * (cfg.sprint_speed * cfg.slide_speed_factor), vel)
        self.vel[:, att] = vel
        self.pos[:, att] = self._clip_players(self.pos[:, att] + vel)
        moving = self.move_dir > 0
        self.facing[:, att] = np.where(moving[..., None], direction, self.facing[:, att])

    def _move_own_keeper(self):
        """The attackers' own keeper walks to ``(own_keeper_line, 0)`` at ``own_keeper_speed``
        (bounded acceleration); with the default speed 0 it stands still."""
        cfg = self.config
        if cfg.own_keeper_speed <= 0:
            return
        kp = self.pos[:, OWN_KEEPER]
        to_line = np.array([cfg.own_keeper_line, 0.0], np.float32) - kp
        want = _unit(to_line) * np.minimum(cfg.own_keeper_speed, _norm(to_line))[:, None]
        v = _steer(self.vel[:, OWN_KEEPER], want, cfg.acceleration)
        self.vel[:, OWN_KEEPER] = v
        self.pos[:, OWN_KEEPER] = self._clip_players(kp + v)

    def _clip_players(self, p: np.ndarray) -> np.ndarray:
        """Players may stray a little past the lines, not far: ``|x| <= player_bounds[0]``,
        ``|y| <= player_bounds[1]``."""
        bx, by = self.config.player_bounds
        return np.stack([np.clip(p[..., 0], -bx, bx), np.clip(p[..., 1], -by, by)], -1)

    def _carrier_position(self) -> np.ndarray:
        rows = np.arange(self.num_envs)
        return self.pos[rows, np.clip(self.owner, 0, NUM_PLAYERS - 1)]

    def _defender_target(self, carrier_pos: np.ndarray) -> np.ndarray:
        """``defender_goal_side`` in front of the carrier (towards the goal) while the attackers
        own the ball; else where a loose ball will be: a lofted ball's landing point (``2 v_z /
        g`` steps ahead), a rolling one ``defender_lookahead`` steps ahead (at most
        ``defender_max_lookahead``). [B, 2]"""
        cfg = self.config
        owned = (self.owner >= 1) & (self.owner <= 3)
        goal = np.array([PITCH_X, 0.0], np.float32)
        goal_side = carrier_pos + cfg.defender_goal_side * _unit(goal - carrier_pos)
        steps_ahead = np.where(self.ball_vel[:, 2] != 0, 2.0 * self.ball_vel[:, 2] / cfg.gravity,
                               cfg.defender_lookahead)
        ball_ahead = self.ball[:, :2] + self.ball_vel[:, :2] * np.clip(steps_ahead, 0.0, cfg.defender_max_lookahead)[:, None]
        return np.where(owned[:, None], goal_side, ball_ahead)

    def _move_defender(self, carrier_pos: np.ndarray, heading_noise: np.ndarray, unif: np.ndarray):
        """Head for :meth:`_defender_target` at ``defender_speed`` with heading noise
        ``N(0, defender_heading_noise)``; keep the old velocity (hesitate) with probability
        ``defender_hesitation`` or while reacting to a kick; stand while down after a miss."""
        cfg = self.config
        dp = self.pos[:, DEFENDER]
        to_target = self._defender_target(carrier_pos) - dp
        dist = _norm(to_target)
        heading = _rotate(_unit(to_target), self.defender_heading_noise * heading_noise)
        want = heading * np.minimum(self.defender_speed, dist)[:, None]
        hesitate = (unif < self.defender_hesitation) | (self.defender_react > 0)
        self.defender_react = np.maximum(self.defender_react - 1, 0)
        want = np.where(hesitate[:, None], self.vel[:, DEFENDER], want)
        want = np.where((self.stun[:, DEFENDER] > 0)[:, None], 0.0, want)
        v = _steer(self.vel[:, DEFENDER], want, cfg.acceleration)
        self.vel[:, DEFENDER] = v
        self.pos[:, DEFENDER] = self._clip_players(dp + v)

    def _keeper_target(self, carrier_pos: np.ndarray) -> np.ndarray:
        """On its line (``keeper_line_offset`` inside the goal line) level with
        ``keeper_track * ball_y`` (at most ``keeper_track_max``); with a carrier within
        ``keeper_rush_distance`` of the goal, out on the goal-carrier line by
        ``min(keeper_narrow_max, keeper_narrow_fraction * d)``, and at the carrier itself
        within ``keeper_charge_fraction`` of that distance. [B, 2]"""
        cfg = self.config
        B = self.num_envs
        owned = (self.owner >= 1) & (self.owner <= 3)
        goal = np.array([PITCH_X, 0.0], np.float32)
        ball = self.ball[:, :2]
        line = np.stack([np.full(B, PITCH_X - cfg.keeper_line_offset, np.float32),
                         np.clip(cfg.keeper_track * ball[:, 1], -cfg.keeper_track_max, cfg.keeper_track_max)], -1)
        to_carrier = carrier_pos - goal
        d_carrier = _norm(to_carrier)
        narrow = goal + _unit(to_carrier) * np.minimum(cfg.keeper_narrow_max, cfg.keeper_narrow_fraction * d_carrier)[:, None]
        out = np.where((d_carrier < cfg.keeper_charge_fraction * self.keeper_rush_distance)[:, None], carrier_pos, narrow)
        rush = owned & (d_carrier < self.keeper_rush_distance)
        return np.where(rush[:, None], out, line)

    def _move_keeper(self, carrier_pos: np.ndarray, unif: np.ndarray):
        """Walk to :meth:`_keeper_target` at ``keeper_speed`` (bounded acceleration); on a shot
        coming in, with probability ``keeper_reaction`` per step, dive at ``keeper_dive_speed``
        (no acceleration limit) to where the ball's path crosses its ``x`` (``|y| <=
        keeper_dive_range``)."""
        cfg = self.config
        kp = self.pos[:, KEEPER]
        ball = self.ball[:, :2]
        target = self._keeper_target(carrier_pos)
        speed = np.full(self.num_envs, self.keeper_speed, np.float32)
        bvx = self.ball_vel[:, 0]
        incoming = self.shot_live & (bvx > 1e-4) & (unif < self.keeper_reaction)
        y_cross = ball[:, 1] + self.ball_vel[:, 1] * (kp[:, 0] - ball[:, 0]) / np.where(bvx > 1e-4, bvx, 1.0)
        dive = np.stack([kp[:, 0], np.clip(y_cross, -cfg.keeper_dive_range, cfg.keeper_dive_range)], -1)
        target = np.where(incoming[:, None], dive, target)
        speed = np.where(incoming, self.keeper_dive_speed, speed)
        to_target = target - kp
        want = _unit(to_target) * np.minimum(speed, _norm(to_target))[:, None]
        v = np.where(incoming[:, None], want, _steer(self.vel[:, KEEPER], want, cfg.acceleration))
        self.vel[:, KEEPER] = v
        self.pos[:, KEEPER] = self._clip_players(kp + v)

    def _attach_ball_to_owner(self):
        """An owned ball sits ``ball_offset`` in front of its owner and moves with it."""
        rows = np.arange(self.num_envs)
        owned = self.owner >= 0
        slot = np.clip(self.owner, 0, NUM_PLAYERS - 1)
        at = self.pos[rows, slot] + self.config.ball_offset * self.facing[rows, slot]
        self.ball[:, :2] = np.where(owned[:, None], at, self.ball[:, :2])
        self.ball[:, 2] = np.where(owned, 0.0, self.ball[:, 2])
        vel = np.concatenate([self.vel[rows, slot], np.zeros((self.num_envs, 1), np.float32)], -1)
        self.ball_vel = np.where(owned[:, None], vel, self.ball_vel)

    def _integrate_ball(self):
        """One step of a free ball from ``b0`` to ``b1 = b0 + v``: in flight ``v_z`` falls by
        ``gravity``, no drag; on landing it keeps ``landing_speed_kept`` of its ground speed;
        rolling it loses ``ball_deceleration``; below ``ball_stop_speed`` it stops. Returns
        ``(b0, b1, new_vel)``."""
        cfg = self.config
        b0 = self.ball.copy()
        v = self.ball_vel
        airborne = (b0[:, 2] > 0) | (v[:, 2] > 0)
        b1 = b0 + v
        vz = np.where(airborne, v[:, 2] - cfg.gravity, 0.0)
        landed = airborne & (b1[:, 2] <= 0)
        b1[:, 2] = np.maximum(b1[:, 2], 0.0)
        sp = _norm(v[:, :2])
        rolled = np.maximum(sp - cfg.ball_deceleration, 0.0) / np.maximum(sp, 1e-8)
        keep = np.where(landed, cfg.landing_speed_kept, np.where(airborne, 1.0, rolled))
        vxy = v[:, :2] * keep[:, None]
        new_vel = np.concatenate([vxy, np.where(landed, 0.0, vz)[:, None]], -1).astype(np.float32)
        new_vel[np.abs(new_vel).max(1) < cfg.ball_stop_speed] = 0.0
        return b0, b1, new_vel

    def _touch_probability(self, speed: np.ndarray, keeper_gap: np.ndarray) -> np.ndarray:
        """Per player, the probability of controlling a ball passing within reach [B, 6]:
        attackers ``clip(1 - max(0, s - receive_easy_speed) / receive_speed_range,
        receive_min_prob, 1)``; the keeper ``p + (1 - p)(1 - gap / keeper_reach)``, ``p =
        keeper_save_prob``; the defender ``intercept_prob clip(1 - s / intercept_speed_limit,
        intercept_min_factor, 1)``; never the own keeper."""
        cfg = self.config
        p_touch = np.empty((self.num_envs, NUM_PLAYERS), np.float32)
        p_touch[:, OWN_KEEPER] = 0.0
        p_touch[:, ATTACKERS] = np.clip(1.0 - np.maximum(speed - cfg.receive_easy_speed, 0.0) / cfg.receive_speed_range,
                                        cfg.receive_min_prob, 1.0)[:, None]
        # a ball straight at the keeper is held; at the edge of its reach, keeper_save_prob
        centred = np.clip(1.0 - keeper_gap / cfg.keeper_reach, 0.0, 1.0)
        p_touch[:, KEEPER] = self.keeper_save_prob + (1.0 - self.keeper_save_prob) * centred
        p_touch[:, DEFENDER] = self.intercept_prob * np.clip(1.0 - speed / cfg.intercept_speed_limit,
                                                            cfg.intercept_min_factor, 1.0)
        return p_touch

    def _first_touch(self, b0: np.ndarray, b1: np.ndarray, unif: np.ndarray):
        """The first player (at its new position) who controls the free ball along ``b0 ->
        b1``: within its reach, the ball below ``control_height``, not the kicker during its
        cooldown, with :meth:`_touch_probability` (one uniform draw per player). Returns the
        slot [B] and the path parameter in ``[0, 1]`` (``inf`` when nobody touches it)."""
        cfg = self.config
        rows = np.arange(self.num_envs)
        free = self.owner == _NO_OWNER
        seg = b1[:, :2] - b0[:, :2]                                     # [B, 2]
        seg2 = np.maximum((seg * seg).sum(-1), 1e-12)
        rel = self.pos - b0[:, None, :2]                                # [B, 6, 2]
        s = np.clip((rel * seg[:, None, :]).sum(-1) / seg2[:, None], 0.0, 1.0)  # [B, 6]
        gap = _norm(rel - s[..., None] * seg[:, None, :])
        z_at = b0[:, None, 2] + s * (b1[:, None, 2] - b0[:, None, 2])
        p_touch = self._touch_probability(_norm(self.ball_vel[:, :2]), gap[:, KEEPER])
        can = (gap < self._reach) & (z_at < cfg.control_height) & (self.kick_cooldown == 0) & (unif < p_touch)
        can &= self._can_touch
        can[:, DEFENDER] &= self.stun[:, DEFENDER] == 0
        can &= free[:, None]
        s_touch = np.where(can, s, np.inf)
        first = s_touch.argmin(1)
        return first, s_touch[rows, first]

    @staticmethod
    def _leaving_point(b0: np.ndarray, b1: np.ndarray):
        """Where the path ``b0 -> b1`` leaves the pitch: ``(s_exit, s_goal_line)``, path
        parameters in ``[0, 1]`` (``inf`` if it stays in; 0 for a ball already outside)."""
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
        return np.where(outside, 0.0, s_exit), s_goal_line

    def _carried_ball_leaves(self, before: np.ndarray, carried: np.ndarray):
        """With ``carried_ball_leaves``: did a carried ball's move ``before -> now`` cross a line
        (a goal through the goal mouth, else out of play)? ``(goal [B], out [B])``."""
        if not self.config.carried_ball_leaves:
            none = np.zeros(self.num_envs, bool)
            return none, none
        now = self.ball
        s_exit, s_goal_line = self._leaving_point(before, now)
        leaves = carried & np.isfinite(s_exit)
        y_at_line = before[:, 1] + np.where(np.isfinite(s_goal_line), s_goal_line, 0.0) * (now[:, 1] - before[:, 1])
        goal = leaves & (s_exit == s_goal_line) & (np.abs(y_at_line) < GOAL_HALF_WIDTH)
        return goal, leaves & ~goal

    def _move_ball(self, unif: np.ndarray):
        """Carry an owned ball; move a free one (:meth:`_integrate_ball`), which the first
        player to touch it (:meth:`_first_touch`) controls unless it left the pitch before
        (:meth:`_leaving_point`): a goal if it crossed the goal mouth under the bar, else out
        of play. Returns ``(goal [B], out [B])``."""
        free = self.owner == _NO_OWNER
        before = self.ball.copy()
        self._attach_ball_to_owner()
        carried_goal, carried_out = self._carried_ball_leaves(before, ~free)
        b0, b1, new_vel = self._integrate_ball()
        first, s_first = self._first_touch(b0, b1, unif)
        s_exit, s_goal_line = self._leaving_point(b0, b1)

        touched = free & np.isfinite(s_first) & (s_first <= s_exit)
        leaves = free & np.isfinite(s_exit) & ~touched
        seg = b1[:, :2] - b0[:, :2]
        s_line = np.where(np.isfinite(s_goal_line), s_goal_line, 0.0)
        y_at_line = b0[:, 1] + s_line * seg[:, 1]
        z_at_line = b0[:, 2] + s_line * (b1[:, 2] - b0[:, 2])
        goal = leaves & (s_exit == s_goal_line) & (np.abs(y_at_line) < GOAL_HALF_WIDTH) & (z_at_line < CROSSBAR)
        out = leaves & ~goal
        goal |= carried_goal
        out |= carried_out

        self.ball = np.where(free[:, None], b1, self.ball).astype(np.float32)
        self.ball_vel = np.where(free[:, None], new_vel, self.ball_vel)
        self.owner = np.where(touched, first, self.owner)
        self.shot_live &= free & ~touched
        self._attach_ball_to_owner()
        return goal, out

    def _tackles(self, unif: np.ndarray):
        """The defender tackles a carrier within ``tackle_radius``: wins with ``tackle_prob``,
        times ``dribble_tackle_factor`` against a dribbler, ``sprint_tackle_factor`` against a
        sprinter (not dribbling) and ``behind_tackle_factor`` from behind a running carrier;
        a miss puts it down for ``tackle_recovery_steps``. The keeper claims a carrier within
        ``keeper_reach`` with ``keeper_claim_prob``."""
        cfg = self.config
        rows = np.arange(self.num_envs)
        owned = (self.owner >= 1) & (self.owner <= 3)
        carrier = self.pos[rows, np.clip(self.owner, 0, NUM_PLAYERS - 1)]
        agent = np.clip(self.owner - 1, 0, 2)
        dribble = self.dribbling[rows, agent]
        sprint = self.sprinting[rows, agent]
        p = self.tackle_prob * np.where(dribble, cfg.dribble_tackle_factor, 1.0) \
            * np.where(sprint & ~dribble, cfg.sprint_tackle_factor, 1.0)
        # a tackle from behind a running carrier rarely wins the ball cleanly
        behind = (self.vel[rows, np.clip(self.owner, 0, NUM_PLAYERS - 1)] * (self.pos[:, DEFENDER] - carrier)).sum(-1) < 0
        p = p * np.where(behind, cfg.behind_tackle_factor, 1.0)
        near = owned & (_norm(self.pos[:, DEFENDER] - carrier) < cfg.tackle_radius) & (self.stun[:, DEFENDER] == 0)
        won = near & (unif[:, 8] < p)
        missed = near & ~won
        # the counter is decremented at the end of this step: down for the next recovery steps
        self.stun[:, DEFENDER] = np.where(missed, cfg.tackle_recovery_steps + 1, self.stun[:, DEFENDER])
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


#: SoccerConfig overrides that bring soccer_3v2 closer to the real game (grf_3v2), from GRF's raw
#: observations and the end-of-episode table of experiments/sim_vs_grf.py (docs/results.md,
#: "Soccer: simulator vs Google Research Football"). Measured: the rolling ball loses about
#: 0.0005 per step (median over ground passes), a short pass leaves the foot at about 0.016 per
#: step (median), GRF's own keeper walks out to x = -0.83 at up to 0.012-0.014 per step in the
#: first 20 steps, and a player can dribble the ball over the goal line (a goal through the
#: mouth). Fitted: after a failed tackle GRF's defender stands off instead of pressing again
#: (idle attackers reach the 80-step cap in about 40 % of episodes): tackle_recovery_steps 40;
#: GRF's opponents pick off most passes of the passing script: intercept_prob (0.6, 0.4) and
#: control_radius 0.035. The defaults stay v0's, on which every soccer_3v2 result so far was
#: trained.
GRF_CALIBRATED = dict(
    ball_deceleration=0.0005, pass_arrival_speed=0.01, own_keeper_line=-0.83, own_keeper_speed=0.012,
    carried_ball_leaves=True, tackle_recovery_steps=40, intercept_prob=(0.6, 0.4), control_radius=0.035,
)


def make_soccer(num_envs: int = 1, seed: int | None = None, **overrides) -> SoccerEnv:
    """Build :class:`SoccerEnv`; ``overrides`` are :class:`SoccerConfig` fields."""
    return SoccerEnv(num_envs=num_envs, seed=seed, config=configure(SoccerConfig, overrides))


__all__ = ["SoccerEnv", "SoccerConfig", "make_soccer", "encode_observation", "ACTION_NAMES", "DIRECTIONS",
           "GRF_CALIBRATED"]
