"""The real Google Research Football (``gfootball``) behind the batched interface of
``magicgnn.envs`` (preset ``grf_3v2``), for comparing with the stand-in ``soccer_3v2``.

Card
----
Needs the ``gfootball`` package (2.10.2: a C++ engine built from its source with SDL2 and
Boost.Python; ``scripts/install_gfootball.sh`` installs it into the active venv, with gym
0.25.2, whose wrappers gfootball's match). It is imported only inside :func:`make_grf`, which
raises ``ImportError`` with install instructions when it is missing.

B copies of ``gfootball.env.create_environment(scenario, representation="raw",
rewards="scoring", number_of_left_players_agent_controls=3)`` are stepped one after another
(the engine is not batched). **Seeding**: GRF seeds each episode's engine from
``config["game_engine_random_seed"]``, drawn from Python's unseeded ``random`` unless fixed,
and a fixed value makes every episode the same one; so before each episode of copy ``i`` the
adapter sets it to a draw of ``numpy.random.default_rng([seed, i])`` and GRF's
``reverse_team_processing`` to that draw's parity (GRF's own rule, applied to the first, unseeded
draw), ``reset(seed)`` restarting those streams. Same seed and actions: the same episodes (checked on the real engine
in the tests); ``seed=None``: fresh entropy.

* **Agents**: the three controlled left players; agent ``i`` is the player that GRF reports as
  ``active`` in its ``i``-th raw observation.
* **Actions**: ``Discrete(19)``, GRF's default action set, in the same order and with the same
  names as ``soccer_3v2`` (``envs.soccer.ACTION_NAMES``).
* **Observation**: exactly ``soccer_3v2``'s layout (:func:`magicgnn.envs.soccer.encode_observation`),
  built from GRF's raw observation: all players relative to the agent, ball relative, owner
  team one-hot, game mode one-hot; ``include_velocities`` appends GRF's
  ``left_team_direction``, ``right_team_direction`` and ``ball_direction``;
  ``include_sticky_actions`` GRF's ``sticky_actions``. This equals MAGIC's 25 values.
* **Reward**: GRF's ``scoring`` reward per controlled player (+1 for a goal, -1 for conceding).
* **Termination**: GRF's own ``done`` (the scenario ends on a goal, when the game leaves
  normal play, e.g. a throw-in, corner or goal kick, or when the team owning the ball changes;
  the keeper catching a shot is a change of possession) is ``terminated``; ``max_steps`` (80,
  MAGIC's cap) truncates. Same-step autoreset and the ``info`` keys of ``envs.base``;
  ``episode_success`` is "the attackers scored"; ``end_reason`` is 1 on a goal (reward > 0),
  2 when the final game mode is not normal play (out of play), 3 when the right team owns the
  ball, 2 otherwise, 4 at the cap.
* **Rendering**: the same top view as ``soccer_3v2`` (drawn from the raw positions), not GRF's
  3-D renderer.

Checked against the real engine (gfootball 2.10.2) in ``tests/envs/test_grf_adapter.py``
(those tests skip without it; the plumbing also runs against a stand-in module).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import MultiAgentVectorEnv, check_actions, check_count, check_seed, configure, episode_info
from .soccer import (ACTION_NAMES, GOAL, OUT_OF_PLAY, POSSESSION_CHANGE, TIME_LIMIT,
                     encode_observation)

from .._optional import message, require

#: the one-line install step printed when ``gfootball`` is missing
INSTALL_HINT = message("grf_3v2 (Google Research Football)", "gfootball", "gfootball")


@dataclass(frozen=True)
class GRFConfig:
    """Settings of :class:`GRFEnv`.

    Args:
        scenario (str): GRF scenario name (default: :obj:`"academy_3_vs_1_with_keeper"`).
        max_steps (int): episode cap, truncation (default: :obj:`80`).
        include_velocities (bool): append GRF's movement vectors, 15 values (default: :obj:`False`).
        include_sticky_actions (bool): append GRF's 10 sticky flags (default: :obj:`False`).
        num_controlled (int): left players controlled by the agents (default: :obj:`3`).
    """

    scenario: str = "academy_3_vs_1_with_keeper"
    max_steps: int = 80
    include_velocities: bool = False
    include_sticky_actions: bool = False
    num_controlled: int = 3

    def __post_init__(self):
        check_count("max_steps", self.max_steps)
        check_count("num_controlled", self.num_controlled)


def raw_to_arrays(raws: list[list[dict]]):
    """Stack GRF raw observations (``raws[b][i]``: env ``b``, controlled player ``i``) into the
    arrays :func:`encode_observation` takes, plus the ball owner team [B]."""
    first = [r[0] for r in raws]
    players = np.stack([np.concatenate([o["left_team"], o["right_team"]], 0) for o in first]).astype(np.float32)
    agents = np.stack([[o["left_team"][o["active"]] for o in r] for r in raws]).astype(np.float32)
    ball = np.stack([o["ball"] for o in first]).astype(np.float32)
    owner = np.array([int(o["ball_owned_team"]) for o in first], np.int64)
    mode = np.array([int(o["game_mode"]) for o in first], np.int64)
    vel = np.stack([np.concatenate([o["left_team_direction"], o["right_team_direction"]], 0) for o in first]).astype(np.float32)
    ball_vel = np.stack([o["ball_direction"] for o in first]).astype(np.float32)
    sticky = np.stack([[o["sticky_actions"] for o in r] for r in raws]).astype(np.float32)
    return dict(players=players, agents=agents, ball=ball, owner_team=owner, game_mode=mode,
                player_vel=vel, ball_vel=ball_vel, sticky=sticky)


class GRFEnv(MultiAgentVectorEnv):
    """B real GRF games behind the batched contract (see the module card).

    Args:
        config (GRFConfig): settings.
        envs (list): B ``gfootball`` environments (raw representation, 3 controlled players),
            in the place of the simulators' ``num_envs``.
        seed (int, optional): seed of the per-copy streams of engine seeds (see the card).
    """

    name = "grf_3v2"
    action_names = ACTION_NAMES

    def __init__(self, config: GRFConfig, envs: list, seed: int | None = None):
        # (config, the B copies, seed): the order of every env's constructor
        if not isinstance(config, GRFConfig):
            raise ValueError(f"config: expected a GRFConfig, got {type(config).__name__}")
        self._envs = list(envs)
        self.config = config
        self.num_envs = len(self._envs)
        self.num_agents = config.num_controlled
        self.num_actions = len(ACTION_NAMES)
        self._seed_streams(seed)
        self._raw: list[list[dict]] = [None] * self.num_envs
        self.t = np.zeros(self.num_envs, np.int64)
        self.ep_return = np.zeros(self.num_envs, np.float32)
        # 25 (+15) (+10) for the 3-vs-1 scenario; other scenarios: set by the first observation
        self.obs_dim = 25 + 15 * config.include_velocities + 10 * config.include_sticky_actions

    def _encode(self, raws) -> np.ndarray:
        a = raw_to_arrays(raws)
        cfg = self.config
        obs = encode_observation(
            a["players"], a["agents"], a["ball"], a["owner_team"], a["game_mode"],
            player_vel=a["player_vel"] if cfg.include_velocities else None,
            ball_vel=a["ball_vel"] if cfg.include_velocities else None,
            sticky=a["sticky"] if cfg.include_sticky_actions else None,
        )
        self.obs_dim = obs.shape[-1]
        return obs

    def _seed_streams(self, seed: int | None):
        self._engine_rngs = [np.random.default_rng(None if seed is None else [int(seed), b])
                             for b in range(self.num_envs)]

    def _reset_one(self, b: int):
        cfg = getattr(getattr(self._envs[b], "unwrapped", self._envs[b]), "_config", None)
        if cfg is not None:     # the next episode's engine seed (read when the episode is built)
            engine_seed = int(self._engine_rngs[b].integers(0, 2 ** 31 - 1))
            cfg["game_engine_random_seed"] = engine_seed
            # GRF derives the order in which it processes the teams from the first seed it
            # drew (an unseeded one, at construction); derive it from this one instead
            cfg["reverse_team_processing"] = bool(engine_seed % 2)
        raw = self._envs[b].reset()
        self._raw[b] = list(raw)
        self.t[b] = 0
        self.ep_return[b] = 0.0

    def reset(self, seed: int | None = None):
        if seed is not None:
            self._seed_streams(seed)
        for b in range(self.num_envs):
            self._reset_one(b)
        return self._encode(self._raw), {"alive": np.ones((self.num_envs, self.num_agents), bool)}

    def step(self, actions):
        act = check_actions(actions, self.num_envs, self.num_agents, self.num_actions)
        B, N = self.num_envs, self.num_agents
        rewards = np.zeros((B, N), np.float32)
        terminated = np.zeros(B, bool)
        for b, env in enumerate(self._envs):          # the engine runs one game at a time
            raw, reward, done, _ = env.step([int(x) for x in act[b]])
            self._raw[b] = list(raw)
            rewards[b] = np.asarray(reward, np.float32).reshape(-1)[:N]
            terminated[b] = bool(done)
        self.t += 1
        self.ep_return += rewards.sum(1)
        truncated = ~terminated & (self.t >= self.config.max_steps)
        done = terminated | truncated
        obs = self._encode(self._raw)
        goal = terminated & (rewards.max(1) > 0)
        owner = np.array([int(r[0]["ball_owned_team"]) for r in self._raw])
        stopped = np.array([int(r[0]["game_mode"]) != 0 for r in self._raw])
        reason = np.zeros(B, np.int8)
        reason[truncated] = TIME_LIMIT
        reason[terminated] = np.where(owner[terminated] == 1, POSSESSION_CHANGE, OUT_OF_PLAY)
        reason[terminated & stopped] = OUT_OF_PLAY
        reason[goal] = GOAL
        alive = np.ones((B, N), bool)
        info = {
            "alive": alive, "arrived": np.zeros_like(alive),
            **episode_info(obs.copy(), alive.copy(), done, goal.copy(), self.t, self.ep_return),
            "end_reason": reason,
        }
        if done.any():
            for b in np.flatnonzero(done):
                self._reset_one(int(b))
            obs = np.where(done[:, None, None], self._encode(self._raw), obs)
        return obs, rewards, terminated, truncated, info

    def render(self, mode: str = "rgb_array", index: int = 0):
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index: expected an int in [0, {self.num_envs}), got {index!r}")
        from .soccer_render import render_ansi, render_rgb

        o = self._raw[index][0]
        pos = np.concatenate([o["left_team"], o["right_team"]], 0)[:6]
        owner = -1 if o["ball_owned_team"] == -1 else int(o["ball_owned_player"]) + 4 * int(o["ball_owned_team"])
        dirs = np.concatenate([o["left_team_direction"], o["right_team_direction"]], 0)[:6]
        state = dict(pos=pos, ball=np.asarray(o["ball"]), owner=owner if owner < 6 else -1, t=int(self.t[index]),
                     facing=dirs / np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-8))
        if mode == "rgb_array":
            return render_rgb(state)
        if mode == "ansi":
            return render_ansi(state)
        raise ValueError(f"mode: expected 'rgb_array' or 'ansi', got {mode!r}")

    def close(self) -> None:
        for env in self._envs:
            env.close()


def make_grf(num_envs: int = 1, seed: int | None = None, **overrides) -> GRFEnv:
    """Build :class:`GRFEnv` over ``num_envs`` real GRF games; ``overrides`` are
    :class:`GRFConfig` fields. Raises ``magicgnn._optional.MissingExtra`` (an ``ImportError``) when
    ``gfootball`` is not installed."""
    config = configure(GRFConfig, overrides)
    check_count("num_envs", num_envs)
    football_env = require("gfootball.env", "gfootball", "grf_3v2 (Google Research Football)")
    seed = check_seed(seed)
    envs = []
    for _ in range(num_envs):
        envs.append(football_env.create_environment(
            env_name=config.scenario, representation="raw", rewards="scoring", stacked=False,
            number_of_left_players_agent_controls=config.num_controlled,
            write_goal_dumps=False, write_full_episode_dumps=False, render=False,
        ))
    env = GRFEnv(config, envs, seed)
    env.reset()
    return env


__all__ = ["GRFEnv", "GRFConfig", "make_grf", "raw_to_arrays", "INSTALL_HINT"]
