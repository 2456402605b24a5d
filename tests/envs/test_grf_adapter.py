"""Tests of the gfootball adapter (envs/grf_adapter.py).

The plumbing (observation layout, rewards, same-step autoreset, info keys) runs against a
stand-in ``gfootball`` module that answers ``create_environment`` with games emitting GRF's
raw-observation format. The ``real_`` tests run against the real engine where it is installed
(``bash scripts/install_gfootball.sh``) and skip cleanly without it."""
import importlib.util
import sys
import types

import numpy as np
import pytest

from magicgnn.envs import make
from magicgnn.envs.conformance import check_batched_env
from magicgnn.envs.grf_adapter import INSTALL_HINT, raw_to_arrays
from magicgnn.envs.soccer import GOAL, encode_observation

HAS_GFOOTBALL = importlib.util.find_spec("gfootball") is not None


def _raw(t, active, owner_team=0):
    """One GRF raw observation of the 3-vs-1 scenario at step ``t``."""
    left = np.array([[-1.0, 0.0], [0.6 + 0.01 * t, 0.0], [0.7, 0.2], [0.7, -0.2]])
    right = np.array([[1.0, 0.0], [0.75 - 0.01 * t, 0.0]])
    return {
        "left_team": left, "right_team": right,
        "left_team_direction": np.full((4, 2), 0.01), "right_team_direction": np.full((2, 2), -0.01),
        "ball": np.array([0.62 + 0.01 * t, 0.0, 0.11]), "ball_direction": np.array([0.01, 0.0, 0.0]),
        "ball_owned_team": owner_team, "ball_owned_player": 1, "game_mode": 0, "active": active,
        "sticky_actions": np.eye(10)[active],
    }


class _FakeGame:
    """Scores at step ``goal_at``; records the actions it got."""

    def __init__(self, goal_at):
        self.goal_at, self.t, self.actions, self.resets = goal_at, 0, [], 0

    def reset(self):
        self.t, self.resets = 0, self.resets + 1
        return [_raw(0, i + 1) for i in range(3)]

    def step(self, action):
        self.actions.append(list(action))
        self.t += 1
        done = self.t >= self.goal_at
        reward = np.ones(3) if done else np.zeros(3)
        return [_raw(self.t, i + 1) for i in range(3)], reward, done, {}

    def close(self):
        pass


@pytest.fixture
def fake_gfootball(monkeypatch):
    games = []

    def create_environment(env_name, representation, number_of_left_players_agent_controls, **kwargs):
        assert env_name == "academy_3_vs_1_with_keeper" and representation == "raw"
        assert number_of_left_players_agent_controls == 3
        games.append(_FakeGame(goal_at=3 + len(games)))
        return games[-1]

    package = types.ModuleType("gfootball")
    env_module = types.ModuleType("gfootball.env")
    env_module.create_environment = create_environment
    package.env = env_module
    monkeypatch.setitem(sys.modules, "gfootball", package)
    monkeypatch.setitem(sys.modules, "gfootball.env", env_module)
    return games


@pytest.mark.skipif(HAS_GFOOTBALL, reason="gfootball is installed")
def test_missing_gfootball_gives_a_clear_error():
    with pytest.raises(ImportError, match="scripts/install_gfootball.sh") as info:
        make("grf_3v2")
    assert "soccer_3v2" in str(info.value)
    assert INSTALL_HINT in str(info.value)


def test_unknown_setting_is_rejected_before_importing():
    with pytest.raises(ValueError, match="unknown GRFConfig field"):
        make("grf_3v2", difficulty=0.5)


def test_raw_observation_matches_the_magic_layout():
    raws = [[_raw(0, i + 1) for i in range(3)]]
    a = raw_to_arrays(raws)
    obs = encode_observation(a["players"], a["agents"], a["ball"], a["owner_team"], a["game_mode"])
    assert obs.shape == (1, 3, 25)
    me = np.array([0.7, 0.2])                            # agent 1 = left player 2
    o = obs[0, 1]
    np.testing.assert_allclose(o[0:2], np.array([-1.0, 0.0]) - me, atol=1e-6)
    np.testing.assert_allclose(o[4:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(o[10:12], np.array([0.75, 0.0]) - me, atol=1e-6)
    np.testing.assert_allclose(o[12:15], [0.62 - 0.7, -0.2, 0.11], atol=1e-6)
    np.testing.assert_array_equal(o[15:18], [0, 1, 0])   # left team owns the ball
    np.testing.assert_array_equal(o[18:25], np.eye(7)[0])


def test_adapter_plumbing_with_a_stand_in_engine(fake_gfootball):
    env = make("grf_3v2", num_envs=2, seed=0, include_velocities=True, include_sticky_actions=True)
    assert (env.num_envs, env.num_agents, env.obs_dim, env.num_actions) == (2, 3, 50, 19)
    obs, info = env.reset()
    assert obs.shape == (2, 3, 50) and info["alive"].all()
    done_at = {}
    for t in range(1, 6):
        obs, rewards, terminated, truncated, info = env.step(np.full((2, 3), 5))
        for b in np.flatnonzero(info["episode_done"]):
            done_at.setdefault(int(b), t)
            assert info["episode_success"][b] and info["end_reason"][b] == GOAL
            assert info["episode_return"][b] == 3.0 and info["episode_length"][b] == t
            # the returned row is the next episode's first observation, the final one is kept
            np.testing.assert_allclose(obs[b, 0, 10], 0.75 - 0.6, atol=1e-6)          # defender
            np.testing.assert_allclose(info["final_obs"][b, 0, 10], 0.15 - 0.02 * t, atol=1e-6)
    assert done_at == {0: 3, 1: 4}
    assert fake_gfootball[0].actions[0] == [5, 5, 5]
    assert fake_gfootball[0].resets >= 2


def test_adapter_contract_with_a_stand_in_engine(fake_gfootball):
    env = make("grf_3v2", num_envs=2, seed=0, max_steps=2)
    counts = check_batched_env(env, num_steps=12)
    assert counts["episodes"] > 0
    assert env.render("rgb_array").dtype == np.uint8
    assert "K" in env.render("ansi")


real = pytest.mark.skipif(not HAS_GFOOTBALL, reason="gfootball is not installed (scripts/install_gfootball.sh)")


def _magic_observation(raws):
    """MAGIC's 25 values, as its GRF fork's MultiAgentStateWrapper builds them ('pos' part):
    left team, right team and ball relative to the active player, owner team one-hot, game mode
    one-hot; written out here independently of the adapter's encoder."""
    out = []
    for o in raws:
        me = np.asarray(o["left_team"][o["active"]])
        v = list((np.asarray(o["left_team"]) - me).ravel()) + list((np.asarray(o["right_team"]) - me).ravel())
        v += list(np.asarray(o["ball"]) - np.append(me, 0.0))
        v += [1, 0, 0] if o["ball_owned_team"] == -1 else [0, 1, 0] if o["ball_owned_team"] == 0 else [0, 0, 1]
        v += list(np.eye(7)[o["game_mode"]])
        out.append(v)
    return np.asarray(out, np.float32)


def _episodes(env, policy, n, max_steps=300):
    """Finished episodes (reason, length, return, final obs) of ``policy(obs)`` on copy 0."""
    obs, _ = env.reset()
    out = []
    for _ in range(max_steps):
        obs, rewards, terminated, truncated, info = env.step(policy(obs))
        if info["episode_done"][0]:
            out.append((int(info["end_reason"][0]), int(info["episode_length"][0]),
                        float(info["episode_return"][0]), info["final_obs"][0], bool(terminated[0]), rewards[0].copy()))
            if len(out) == n:
                break
    return out


@real
def test_real_gfootball_actions_and_observation_layout():
    from gfootball.env import football_action_set

    from magicgnn.envs.soccer import ACTION_NAMES

    assert tuple(str(a) for a in football_action_set.action_set_v1) == ACTION_NAMES
    env = make("grf_3v2", num_envs=1, seed=0)
    obs, _ = env.reset()
    assert obs.shape == (1, 3, 25) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[0], _magic_observation(env._raw[0]), atol=1e-6)
    # GRF hands agent 0 its own keeper on the reset step, then the attacker nearest the ball
    assert [o["active"] for o in env._raw[0]] == [0, 2, 3]
    obs, *_ = env.step(np.zeros((1, 3), np.int64))
    assert [o["active"] for o in env._raw[0]] == [1, 2, 3]
    np.testing.assert_allclose(obs[0, 1, 8:12], [1.0 - 0.7, -0.2, 0.75 - 0.7, -0.2], atol=0.03)
    for _ in range(4):
        obs, *_ = env.step(np.full((1, 3), 5))          # right
        np.testing.assert_allclose(obs[0], _magic_observation(env._raw[0]), atol=1e-6)
    assert env._raw[0][0]["left_team_direction"][1][0] > 0.003      # "right" runs towards +x
    env.close()


@real
def test_real_gfootball_possession_change_cap_and_autoreset():
    from magicgnn.envs.soccer import OUT_OF_PLAY, POSSESSION_CHANGE, TIME_LIMIT
    from magicgnn.envs.soccer_scripted import idle_policy, run_and_shoot_policy

    env = make("grf_3v2", num_envs=1, seed=0)
    # run-and-shoot mostly loses the ball to the defender or the keeper: a change of possession
    episodes = _episodes(env, run_and_shoot_policy, 3)
    assert POSSESSION_CHANGE in [e[0] for e in episodes]
    for reason, length, ret, final, terminated, rewards in episodes:
        assert terminated == (reason != TIME_LIMIT) and ret == (3.0 if reason == GOAL else 0.0)
        if reason == POSSESSION_CHANGE:
            np.testing.assert_array_equal(final[:, 15:18], np.tile([0, 0, 1], (3, 1)))   # right team owns it
        if reason == OUT_OF_PLAY:
            assert final[0, 18] == 0                                                     # not normal play
    # the autoreset observation is the next episode's start: ball free near (0.62, 0)
    obs, _ = env.reset()
    assert abs(obs[0, 0, 12] - (0.62 - (-1.0))) < 0.03 and obs[0, 0, 15] == 1   # agent 0: own keeper
    env.close()
    capped = make("grf_3v2", num_envs=1, seed=0, max_steps=3)
    (reason, length, ret, final, terminated, rewards), = _episodes(capped, idle_policy, 1)
    assert reason == TIME_LIMIT and length == 3 and not terminated
    capped.close()


@real
def test_real_gfootball_goal_and_out_of_play():
    from magicgnn.envs.soccer import OUT_OF_PLAY

    # GRF's empty-goal scenario, one controlled player: a shot scores; running over the goal
    # line beside the goal gives a goal kick (out of play)
    env = make("grf_3v2", num_envs=1, seed=0, scenario="academy_empty_goal_close", num_controlled=1)
    ends = []
    for script in ([0, 12] + [0] * 30, [0] + [6] * 80):
        env.reset()
        for a in script:
            _, rewards, terminated, truncated, info = env.step(np.array([[a]]))
            if info["episode_done"][0]:
                ends.append((int(info["end_reason"][0]), float(info["episode_return"][0]), bool(terminated[0]),
                             info["final_obs"][0, 0, -7:].argmax()))
                break
    assert ends[0][:3] == (GOAL, 1.0, True)
    assert ends[1][:3] == (OUT_OF_PLAY, 0.0, True) and ends[1][3] != 0    # not normal play
    env.close()


@real
def test_real_gfootball_seeding():
    from magicgnn.envs.soccer_scripted import run_and_shoot_policy

    def trajectory(seed):
        env = make("grf_3v2", num_envs=2, seed=seed)
        obs, _ = env.reset()
        out = [obs]
        for _ in range(40):
            obs, *_ = env.step(run_and_shoot_policy(obs))
            out.append(obs)
        env.close()
        return np.stack(out)

    a, b, c = trajectory(3), trajectory(3), trajectory(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert not np.array_equal(a[:, 0], a[:, 1]), "copies of one batch must differ"


@real
def test_real_gfootball_contract():
    env = make("grf_3v2", num_envs=1, seed=0)
    counts = check_batched_env(env, num_steps=30)
    assert counts["steps"] == 30
    env.close()
