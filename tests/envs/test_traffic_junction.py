import numpy as np
import pytest

from magicgnn.envs import make
from reference_loop import LoopBatch, LoopTrafficJunction
from magicgnn.envs.traffic_junction import LEVELS, make_traffic_junction

GAS, BRAKE = 0, 1


def window_cell(env, obs_row, k):
    return obs_row[2:].reshape(env.window ** 2, env.vocab)[k]


@pytest.mark.parametrize("level,obs_dim,arrivals,routes_each", [
    ("easy", 137, 2, 1), ("medium", 533, 4, 3), ("hard", 1325, 8, 7),
])
def test_levels_sizes_and_routes(level, obs_dim, arrivals, routes_each):
    env = make(f"traffic_junction_{level}")
    cfg = env.config
    assert (cfg.dim, cfg.max_cars, cfg.p_arrive, cfg.max_steps) == tuple(
        LEVELS[level][k] for k in ("dim", "max_cars", "p_arrive", "max_steps"))
    assert env.obs_dim == obs_dim and env.num_agents == cfg.max_cars and env.num_actions == 2
    assert [len(ids) for ids in env.arrival_routes] == [routes_each] * arrivals
    dim = cfg.dim
    for r in env.routes:
        assert (np.abs(np.diff(r, axis=0)).sum(axis=1) == 1).all()  # one cell per step
        assert env.road[r[:, 0], r[:, 1]].all()
        for end in (r[0], r[-1]):  # enters and leaves at the border
            assert end[0] in (0, dim - 1) or end[1] in (0, dim - 1)
    starts = [tuple(env.routes[ids[0]][0]) for ids in env.arrival_routes]
    assert len(set(starts)) == arrivals
    for ids in env.arrival_routes:  # routes of one arrival point end at different exits
        assert len({tuple(env.routes[k][-1]) for k in ids}) == len(ids) or level == "hard"


def test_medium_routes_turn_like_the_original():
    env = make("traffic_junction_medium")
    top = [env.routes[k] for k in env.arrival_routes[0]]  # straight, right, left from (0, 6)
    assert [len(r) for r in top] == [14, 13, 15]
    assert top[0][-1].tolist() == [13, 6] and top[1][-1].tolist() == [6, 0] and top[2][-1].tolist() == [7, 13]
    assert top[2][6:9].tolist() == [[6, 6], [7, 6], [7, 7]]  # left: one cell straight, turn, across


def test_window_at_the_border():
    env = make_traffic_junction(difficulty="easy", p_arrive=0.0)
    env.reset(seed=0)
    alive = np.zeros((1, 5), bool)
    alive[0, :2] = True
    obs = env.set_state(alive=alive, route=[[0, 1, 0, 0, 0]], route_pos=[[0, 0, 0, 0, 0]])
    top = obs[0, 0]  # car at (0, 3), entering from the top
    assert top[0] == 0 and top[1] == 0
    out = env.outside_index
    for k in (0, 1, 2, 3, 5, 6, 8):  # off the grid or off the road
        c = window_cell(env, top, k)
        assert c[out] == 1 and c.sum() == 1
    assert window_cell(env, top, 4)[0] == 1 and window_cell(env, top, 4)[env.car_index] == 1
    assert window_cell(env, top, 7)[1] == 1 and window_cell(env, top, 7)[env.car_index] == 0
    left = obs[0, 1]  # car at (3, 0): route id 1 of 2 routes
    assert left[1] == 1.0 and window_cell(env, left, 4)[3] == 1  # (3, 0) is road cell number 3
    assert not obs[0, 2:].any()  # cars outside the system see nothing


def test_collision_counts_for_both_cars_and_fails_the_episode():
    env = make_traffic_junction(num_envs=2, difficulty="easy", p_arrive=0.0, max_steps=4)
    env.reset(seed=0)
    alive = np.zeros((2, 5), bool)
    alive[0, :2] = True
    # row 0: two cars two cells before the centre (3, 3); row 1: empty
    env.set_state(alive=alive, route=np.array([[0, 1, 0, 0, 0]] * 2), route_pos=np.array([[2, 2, 0, 0, 0]] * 2),
                  wait=np.array([[2, 2, 0, 0, 0]] * 2))
    obs, rew, term, trunc, info = env.step(np.zeros((2, 5), int))
    np.testing.assert_allclose(rew[0, :2], [-0.03 - 10, -0.03 - 10], rtol=1e-6)
    assert info["collisions"][0].tolist() == [True, True, False, False, False]
    assert window_cell(env, obs[0, 0], 4)[env.car_index] == 2
    assert env.failed.tolist() == [True, False]
    for _ in range(3):
        obs, rew, term, trunc, info = env.step(np.full((2, 5), BRAKE))
    assert trunc.all() and not term.any()
    assert info["episode_success"].tolist() == [False, True]
    assert info["episode_length"].tolist() == [4, 4]


def test_time_penalty_grows_with_time_in_the_system():
    env = make_traffic_junction(difficulty="easy", p_arrive=0.0)
    env.reset(seed=0)
    env.set_state(alive=[[True, False, False, False, False]], route=np.zeros((1, 5)), route_pos=[[1, 0, 0, 0, 0]],
                  wait=[[4, 0, 0, 0, 0]])
    _, rew, _, _, _ = env.step(np.array([[BRAKE, 0, 0, 0, 0]]))
    np.testing.assert_allclose(rew[0], [-0.05, 0, 0, 0, 0], rtol=1e-6)
    assert env.route_pos[0, 0] == 1 and env.last_act[0, 0] == BRAKE
    _, rew, _, _, _ = env.step(np.array([[GAS, 1, 1, 1, 1]]))
    np.testing.assert_allclose(rew[0], [-0.06, 0, 0, 0, 0], rtol=1e-6)
    assert env.route_pos[0, 0] == 2


def test_car_leaves_after_its_last_cell():
    env = make_traffic_junction(difficulty="easy", p_arrive=0.0)
    env.reset(seed=0)
    env.set_state(alive=[[True, True, False, False, False]], route=[[0, 1, 0, 0, 0]], route_pos=[[6, 6, 0, 0, 0]],
                  wait=[[6, 6, 0, 0, 0]])
    obs, rew, _, _, info = env.step(np.array([[GAS, BRAKE, 0, 0, 0]]))
    assert info["alive"][0].tolist() == [False, True, False, False, False]
    assert not obs[0, 0].any() and rew[0, 0] == 0 and env.wait[0, 0] == 0
    np.testing.assert_allclose(rew[0, 1], -0.07, rtol=1e-6)


def test_cars_enter_only_up_to_max_cars_in_the_lowest_free_slots():
    env = make_traffic_junction(difficulty="medium", p_arrive=1.0, max_cars=3, max_steps=30)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full((1, 3), BRAKE))
    assert info["alive"].all()
    # the first three arrival points (in order) filled slots 0, 1, 2
    assert (env.route[0] // 3).tolist() == [0, 1, 2] and (env.route_pos[0] == 0).all()
    for _ in range(25):
        _, _, _, _, info = env.step(np.full((1, 3), GAS))
        assert info["alive"].sum() <= 3
    # a freed slot is refilled: slot 1 and 3 of 5 free, two arrivals take them in order
    env = make_traffic_junction(difficulty="easy", p_arrive=1.0)
    env.reset(seed=0)
    env.set_state(alive=[[True, False, True, False, False]], route=[[0, 0, 1, 0, 0]], route_pos=[[3, 0, 5, 0, 0]])
    _, _, _, _, info = env.step(np.full((1, 5), BRAKE))
    assert info["alive"][0].tolist() == [True, True, True, True, False]
    assert env.route[0, 1] == 0 and env.route[0, 3] == 1  # arrival point 0 (top), then 1 (left)


def test_arrival_rate_matches_p_arrive():
    env = make_traffic_junction(num_envs=256, seed=5, difficulty="hard", p_arrive=0.05)
    env.reset()
    _, _, _, _, info = env.step(np.zeros((256, 20), int))
    rate = info["alive"].sum() / (256 * 8)  # 8 arrival points, one draw each
    assert 0.03 < rate < 0.07


def test_episodes_run_max_steps_with_absent_cars_masked():
    env = make_traffic_junction(num_envs=8, seed=2, difficulty="medium")
    obs, info = env.reset()
    assert not info["alive"].any() and not obs.any()
    rng = np.random.default_rng(0)
    for step in range(1, 41):
        obs, rew, term, trunc, info = env.step(rng.integers(0, 2, (8, 10)))
        assert not term.any() and trunc.all() == (step == 40)
        gone = ~info["final_alive"]
        assert not info["final_obs"][gone].any() and not rew[gone].any()
    assert (info["episode_length"] == 40).all()
    assert (env.t == 0).all() and not env.alive.any()  # reset in the same step


def test_bad_config_and_actions():
    with pytest.raises(ValueError, match="unknown TrafficJunctionConfig"):
        make("traffic_junction_easy", n_cars=3)
    with pytest.raises(ValueError, match="difficulty"):
        make_traffic_junction(difficulty="expert")
    with pytest.raises(ValueError, match="dim"):
        make_traffic_junction(difficulty="hard", dim=16)
    with pytest.raises(ValueError, match="p_arrive"):
        make_traffic_junction(p_arrive=1.5)
    env = make_traffic_junction(num_envs=2)
    env.reset(seed=0)
    for bad in (np.zeros((2, 4), int), np.zeros((2, 5), np.float32), np.full((2, 5), 2)):
        with pytest.raises(ValueError, match="actions"):
            env.step(bad)


class _Recorder:
    """Wraps a Generator and keeps what ``random`` returned, to replay it into the reference."""

    def __init__(self, rng):
        self.rng, self.draws = rng, []

    def random(self, shape):
        out = self.rng.random(shape)
        self.draws.append(out)
        return out


@pytest.mark.parametrize("level,vision", [("easy", 1), ("medium", 1), ("hard", 1), ("medium", 0), ("hard", 2)])
def test_matches_the_loop_reference(level, vision):
    """Same draws and actions -> the same trajectory as the plain per-car loop implementation."""
    B = 4
    env = make_traffic_junction(num_envs=B, seed=0, difficulty=level, p_arrive=0.4, max_steps=25, vision=vision)
    ref = LoopBatch([LoopTrafficJunction(env.config) for _ in range(B)])
    env.reset()
    ref.reset()
    env._rng = _Recorder(env._rng)
    rng = np.random.default_rng(1)
    collisions = handovers = 0
    alive = np.zeros((B, env.num_agents), bool)
    for _ in range(50):
        actions = (rng.random((B, env.num_agents)) < 0.3).astype(np.int64)  # mostly gas
        obs, rew, term, trunc, info = env.step(actions)
        handovers += int((info["arrived"] & alive).sum())  # alive before and after, a new car
        alive = info["alive"]
        u_arrive, u_route = env._rng.draws[-2:]
        r_obs, r_rew, r_term, r_trunc, r_info = ref.step(actions, u_arrive=u_arrive, u_route=u_route)
        np.testing.assert_array_equal(info["final_obs"], r_info["final_obs"])
        np.testing.assert_array_equal(obs, r_obs)
        np.testing.assert_allclose(rew, r_rew, rtol=1e-6)
        np.testing.assert_array_equal(trunc, r_trunc)
        for key in ("alive", "arrived", "episode_done", "episode_success", "episode_length"):
            np.testing.assert_array_equal(info[key], r_info[key])
        np.testing.assert_allclose(info["episode_return"], r_info["episode_return"], rtol=1e-5, atol=1e-4)
        collisions += int(info["collisions"].sum())
    assert collisions > 0  # the comparison covered collisions
    assert handovers > 0  # ... and slots handed from one car to the next in a step


def test_render_text_and_rgb():
    env = make_traffic_junction(difficulty="easy", p_arrive=0.0)
    env.reset(seed=0)
    env.set_state(alive=[[True, True, True, False, False]], route=[[0, 1, 1, 0, 0]], route_pos=[[3, 3, 1, 0, 0]],
                  last_act=[[0, 0, 1, 0, 0]])
    text = env.render("ansi")
    assert "*" in text.splitlines()[3] and "<b>" in text.splitlines()[3]
    img = env.render("rgb_array")
    assert img.shape == (7 * 16, 7 * 16, 3) and img.dtype == np.uint8


def test_final_obs_is_obs_when_no_episode_finished():
    env = make_traffic_junction(num_envs=3, seed=0, difficulty="easy", max_steps=3)
    env.reset()
    obs, _, _, trunc, info = env.step(np.zeros((3, 5), int))
    assert not trunc.any() and info["final_obs"] is obs  # documented: one array, no copy
    env.step(np.zeros((3, 5), int))
    obs, _, _, trunc, info = env.step(np.zeros((3, 5), int))
    assert trunc.all() and info["final_obs"] is not obs and not obs.any()
