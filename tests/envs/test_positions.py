"""``info["positions"]``: every env reports its agents' positions [B, N, 2] float32 in the info of
``reset()`` and of every ``step()``, those of the returned observation (after a same-step
autoreset, the new episode's), and the conformance check holds every env to that."""
import numpy as np
import pytest

from magicgnn.envs import make
from magicgnn.envs.conformance import check_batched_env
from magicgnn.envs.soccer import ATTACKERS, START_POSITIONS


def _random(rng, env):
    return rng.integers(0, env.num_actions, size=(env.num_envs, env.num_agents))


# ------------------------------------------------------------------ every env: shape and contract
GRID = [("predator_prey_5", {}), ("predator_prey_10", {}), ("predator_prey", {"observation": "coordinates"}),
        ("traffic_junction_easy", {}), ("traffic_junction_medium", {}), ("traffic_junction_hard", {}),
        ("soccer_3v2", {})]


@pytest.mark.parametrize("name, opts", GRID)
def test_grid_and_soccer_envs_report_positions(name, opts):
    env = make(name, num_envs=3, seed=0, **opts)
    obs, info = env.reset(seed=0)
    assert info["positions"].shape == (3, env.num_agents, 2) and info["positions"].dtype == np.float32
    counts = check_batched_env(env, num_steps=60)  # positions: in every step, new, finite
    assert counts["steps"] == 60
    env.close()


def _highway(physics, **overrides):
    """The library's highway junction, or the tests' per-object reference of its physics."""
    pytest.importorskip("highway_env")
    if physics == "vectorized":
        return make("highway_junction", **overrides)
    from highway_reference import make_reference  # (tests/envs)

    return make_reference(**overrides)


@pytest.mark.parametrize("physics", ["vectorized", "reference"])
def test_highway_junction_reports_positions(physics):
    env = _highway(physics, num_envs=2, seed=0, p_arrive=0.3, max_steps=8)
    _, info = env.reset()
    assert info["positions"].shape == (2, env.num_agents, 2) and info["positions"].dtype == np.float32
    counts = check_batched_env(env, num_steps=20)
    assert counts["episodes"] >= 2 and counts["arrivals"] > 0
    env.close()


# ------------------------------------------------------------------ Predator-Prey
def _centre_cells(env, obs):
    """The (row, col) that the one-hot observation encodes for each predator (its window's centre
    cell's location one-hot)."""
    dim, v, w = env.config.dim, env.config.vision, env.window
    k = v * w + v  # the centre of the (2v+1)^2 window, row-major
    cell = obs[..., k * env.vocab:k * env.vocab + dim * dim].argmax(-1)
    return np.stack(np.divmod(cell, dim), axis=-1)


def test_predator_prey_positions_follow_moves_and_match_state_and_observation():
    env = make("predator_prey", num_envs=2, seed=0, dim=5, n_predators=3, max_steps=50)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["positions"], env.get_state()["predator_pos"])
    start = np.array([[[2, 2], [0, 0], [4, 1]], [[1, 3], [3, 0], [2, 4]]])
    env.set_state(predator_pos=start, prey_pos=[[4, 4], [0, 0]])
    # predator 0 up, 1 left (blocked by the wall), 2 right / 0 down, 1 stay, 2 right (wall)
    obs, _, _, _, info = env.step(np.array([[0, 3, 1], [2, 4, 1]]))
    pos = info["positions"]
    assert pos.dtype == np.float32 and pos.shape == (2, 3, 2)
    np.testing.assert_array_equal(pos, [[[1, 2], [0, 0], [4, 2]], [[2, 3], [3, 0], [2, 4]]])
    np.testing.assert_array_equal(pos, env.get_state()["predator_pos"])
    np.testing.assert_array_equal(pos, _centre_cells(env, obs))
    moved = np.abs(pos - start).sum(-1)
    np.testing.assert_array_equal(moved, [[1, 0, 1], [1, 0, 0]])  # one cell, or none at a wall
    pos[:] = -7  # a copy: writing into it changes nothing in the env
    assert env.get_state()["predator_pos"].min() >= 0


def test_predator_prey_coordinates_observation_encodes_the_positions():
    env = make("predator_prey", num_envs=4, seed=1, dim=6, observation="coordinates")
    rng = np.random.default_rng(0)
    env.reset(seed=1)
    for _ in range(30):
        obs, _, _, _, info = env.step(_random(rng, env))
        np.testing.assert_allclose(info["positions"], obs[..., :2] * (env.config.dim - 1), atol=1e-5)


def test_predator_prey_positions_after_autoreset_are_the_new_episodes():
    env = make("predator_prey", num_envs=2, seed=3, dim=5, n_predators=2, max_steps=50)
    env.reset(seed=3)
    # env 0: both predators one step from the prey (it ends this step), env 1 goes on
    env.set_state(predator_pos=[[[1, 2], [2, 1]], [[0, 0], [0, 1]]], prey_pos=[[2, 2], [4, 4]])
    obs, _, term, _, info = env.step(np.array([[2, 1], [4, 4]]))  # env 0: down, right onto the prey
    assert term.tolist() == [True, False]
    state = env.get_state()["predator_pos"]
    np.testing.assert_array_equal(info["positions"], state)  # env 0: the new episode's starts
    np.testing.assert_array_equal(info["positions"][1], [[0, 0], [0, 1]])
    np.testing.assert_array_equal(info["positions"], _centre_cells(env, obs))
    np.testing.assert_array_equal(_centre_cells(env, info["final_obs"])[0], [[2, 2], [2, 2]])  # the last ones


def test_predator_prey_positions_of_a_random_run_match_the_state():
    env = make("predator_prey_5", num_envs=8, seed=0)
    rng = np.random.default_rng(1)
    _, info = env.reset(seed=0)
    finished = 0
    for _ in range(120):
        obs, _, term, trunc, info = env.step(_random(rng, env))
        np.testing.assert_array_equal(info["positions"], env.get_state()["predator_pos"])
        np.testing.assert_array_equal(info["positions"], _centre_cells(env, obs))
        finished += int((term | trunc).sum())
    assert finished >= 8  # autoresets happened


# ------------------------------------------------------------------ Traffic Junction
def _route_cells(env):
    """(row, col) of each alive car from the state: routes[route][route_pos]."""
    s = env.get_state()
    out = np.zeros(s["route"].shape + (2,), dtype=np.float32)
    for b, n in zip(*np.nonzero(s["alive"])):
        out[b, n] = env.routes[s["route"][b, n]][s["route_pos"][b, n]]
    return out


def _tj_centre_cells(env, obs, alive):
    """(row, col) that the observation of each alive car encodes (its window centre's road-cell
    one-hot; road cells are numbered row-major)."""
    v, w = env.config.vision, env.window
    k = v * w + v
    number = obs[..., 2 + k * env.vocab:2 + k * env.vocab + env.n_loc].argmax(-1)
    rr, cc = np.nonzero(env.road)
    return np.where(alive[..., None], np.stack([rr[number], cc[number]], -1), 0)


@pytest.mark.parametrize("difficulty", ["easy", "medium", "hard"])
def test_traffic_junction_positions_are_road_cells_of_the_cars(difficulty):
    env = make(f"traffic_junction_{difficulty}", num_envs=4, seed=0)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    assert not info["positions"].any()  # no car yet: every slot holds 0
    prev_pos, prev_alive, moves, resets = info["positions"], info["alive"], 0, 0
    for t in range(200):
        act = (rng.random((4, env.num_agents)) < 0.3).astype(np.int64)  # mostly gas
        obs, _, _, trunc, info = env.step(act)
        pos, alive = info["positions"], info["alive"]
        cells = pos.astype(np.int64)
        np.testing.assert_array_equal(cells, pos)  # whole cells
        assert env.road[cells[alive][:, 0], cells[alive][:, 1]].all()  # on the road
        assert not pos[~alive].any()  # absent: 0
        np.testing.assert_array_equal(pos, _route_cells(env))
        np.testing.assert_array_equal(cells, _tj_centre_cells(env, obs, alive))
        # a car that stayed (same slot, not a new one) moved one cell on gas, none on brake
        kept = prev_alive & alive & ~info["arrived"] & ~trunc[:, None]
        step = np.abs(pos - prev_pos).sum(-1)
        np.testing.assert_array_equal(step[kept], (act[kept] == 0).astype(np.float32))
        moves += int((kept & (act == 0)).sum())
        if trunc.any():  # the new episodes start empty
            assert not alive[trunc].any() and not pos[trunc].any()
            resets += int(trunc.sum())
        prev_pos, prev_alive = pos, alive
    assert moves > 50 and resets >= 4


# ------------------------------------------------------------------ soccer
def test_soccer_positions_are_the_attackers_and_match_the_observation():
    env = make("soccer_3v2", num_envs=6, seed=0, max_steps=15)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    start = START_POSITIONS[ATTACKERS]  # jittered by N(0, 0.01)
    np.testing.assert_allclose(info["positions"], np.broadcast_to(start, (6, 3, 2)), atol=0.06)
    resets = 0
    for _ in range(60):
        obs, _, term, trunc, info = env.step(_random(rng, env))
        pos = info["positions"]
        assert pos.dtype == np.float32 and pos.shape == (6, 3, 2)
        np.testing.assert_array_equal(pos, env.pos[:, ATTACKERS])
        # the observation holds the ball relative to the agent (12:14) and the attackers relative
        # to it (2:8): both give back the positions
        np.testing.assert_allclose(pos, env.ball[:, None, :2] - obs[..., 12:14], atol=1e-5)
        np.testing.assert_allclose(obs[:, 0, 2:8].reshape(6, 3, 2), pos - pos[:, :1], atol=1e-5)
        done = term | trunc
        if done.any():  # the new episodes' start positions (jittered)
            np.testing.assert_allclose(pos[done], np.broadcast_to(start, pos[done].shape), atol=0.06)
            resets += int(done.sum())
    assert resets >= 6


# ------------------------------------------------------------------ highway junction
@pytest.mark.parametrize("physics", ["vectorized", "reference"])
def test_highway_positions_are_the_cars_in_metres(physics):
    env = _highway(physics, num_envs=2, seed=1, p_arrive=0.4, max_steps=6)
    rng = np.random.default_rng(0)
    obs, info = env.reset()
    resets = 0
    for t in range(25):
        obs, _, _, trunc, info = env.step(rng.choice(2, size=(2, env.num_agents), p=[0.8, 0.2]))
        pos, alive = info["positions"], info["alive"]
        assert pos.dtype == np.float32 and pos.shape == (2, env.num_agents, 2)
        np.testing.assert_allclose(pos, env.car_state()["position"], atol=1e-4)  # after the resets
        np.testing.assert_allclose(pos[alive], obs[alive][:, 1:3] * 100.0, atol=1e-3)  # ego x / 100, y / 100
        assert not pos[~alive].any()
        assert np.abs(pos).max() <= 120.0  # on the 100 m arms around the centre
        if trunc.any():
            resets += int(trunc.sum())
    assert resets >= 4


def test_highway_positions_agree_with_the_reference_physics():
    ref, vec = (_highway(p, num_envs=1, seed=3, p_arrive=0.3, max_steps=20)
                for p in ("reference", "vectorized"))
    np.testing.assert_allclose(ref.reset()[1]["positions"], vec.reset()[1]["positions"], atol=1e-4)
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.choice(2, size=(1, ref.num_agents), p=[0.7, 0.3])
        np.testing.assert_allclose(ref.step(a)[4]["positions"], vec.step(a)[4]["positions"], atol=1e-4)


# ------------------------------------------------------------------ the conformance check
class _BrokenPositions:
    """Wraps Predator-Prey and breaks one rule of ``info["positions"]``."""

    def __init__(self, env, flaw):
        self.env, self.flaw = env, flaw
        self._same = None

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _fix(self, info):
        pos = info["positions"]
        if self.flaw == "float64":
            info["positions"] = pos.astype(np.float64)
        elif self.flaw == "wrong_shape":
            info["positions"] = pos[:, :-1]
        elif self.flaw == "not_finite":
            pos[0, 0, 0] = np.nan
        elif self.flaw == "one_array":  # the same buffer, overwritten each call
            if self._same is None:
                self._same = pos
            self._same[...] = pos
            info["positions"] = self._same
        elif self.flaw == "aliases_state":  # an array the env holds (set by the test)
            self.env._alias[...] = pos
            info["positions"] = self.env._alias
        return info

    def reset(self, seed=None):
        obs, info = self.env.reset(seed=seed)
        if self.flaw == "only_in_step":
            del info["positions"]
            return obs, info
        return obs, self._fix(info)

    def step(self, actions):
        obs, rew, term, trunc, info = self.env.step(actions)
        if self.flaw == "only_in_reset":
            del info["positions"]
            return obs, rew, term, trunc, info
        if self.flaw == "only_in_step":
            return obs, rew, term, trunc, info
        return obs, rew, term, trunc, self._fix(info)


@pytest.mark.parametrize("flaw", ["float64", "wrong_shape", "not_finite", "one_array", "aliases_state",
                                  "only_in_reset", "only_in_step"])
def test_conformance_catches_broken_positions(flaw):
    env = make("predator_prey", num_envs=2, seed=0, dim=4, n_predators=2, max_steps=5)
    env._alias = np.zeros((2, 2, 2), np.float32)  # state of the env that positions must not alias
    with pytest.raises(AssertionError, match="positions"):
        check_batched_env(_BrokenPositions(env, flaw), num_steps=10)


def test_conformance_accepts_an_env_without_positions():
    class NoPositions(_BrokenPositions):
        def reset(self, seed=None):
            obs, info = self.env.reset(seed=seed)
            del info["positions"]
            return obs, info

        def step(self, actions):
            out = self.env.step(actions)
            del out[4]["positions"]
            return out

    env = make("predator_prey", num_envs=2, seed=0, dim=4, n_predators=2, max_steps=5)
    assert check_batched_env(NoPositions(env, None), num_steps=10)["episodes"] > 0
