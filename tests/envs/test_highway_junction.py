"""Tests of the highway-env backed junction (``magicgnn.envs.highway_junction``).

highway-env is slow (pure Python physics), so each test uses few steps and few cars.
"""
import numpy as np
import pytest

pytest.importorskip("highway_env")

from magicgnn.envs import make  # noqa: E402
from magicgnn.envs.highway_junction import (  # noqa: E402
    HighwayJunctionConfig,
    make_highway_junction,
)
from highway_reference import make_reference  # noqa: E402  (tests/envs: the per-object physics)

GAS, BRAKE = 0, 1


def actions(env, value):
    return np.full((env.num_envs, env.num_agents), value, dtype=np.int64)


# each behaviour test runs on the library env and on the per-object reference
PHYSICS = pytest.mark.parametrize("physics", ["vectorized", "reference"])


def build(physics, **overrides):
    return (make_highway_junction if physics == "vectorized" else make_reference)(**overrides)


def min_gap(env, index=0):
    """Smallest centre distance between two cars of environment ``index`` [m] (inf with < 2)."""
    pos = env.car_state()["position"][index][env.alive[index]]
    if len(pos) < 2:
        return np.inf
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    return d[np.triu_indices(len(pos), 1)].min()


def test_config_rejects_unknown_and_bad_values():
    with pytest.raises(ValueError, match="unknown HighwayJunctionConfig field"):
        make("highway_junction", n_maxx=3)
    with pytest.raises(ValueError, match="policy_frequency"):
        HighwayJunctionConfig(simulation_frequency=10, policy_frequency=3)
    with pytest.raises(ValueError, match="p_arrive"):
        HighwayJunctionConfig(p_arrive=1.5)
    with pytest.raises(ValueError, match="spawn_clearance"):
        HighwayJunctionConfig(spawn_clearance=2.0)
    with pytest.raises(ValueError, match="n_max"):
        HighwayJunctionConfig(n_max=0)
    assert HighwayJunctionConfig(action_speeds=[9, 4.5, 0]).action_speeds == (9.0, 4.5, 0.0)


def test_spaces_shapes_and_info():
    env = make("highway_junction", num_envs=2, seed=0, n_max=3, vision_count=2)
    assert env.obs_dim == 6 + 3 + 2 + 7 * 2  # ego incl. tau / T, route, last action, neighbours
    assert env.action_names == ("gas", "brake")
    assert str(env) == ("HighwayJunctionEnv(name='highway_junction', num_envs=2, num_agents=3, "
                        "obs_dim=25, num_actions=2)")
    obs, info = env.reset()
    assert obs.shape == (2, 3, 25) and obs.dtype == np.float32
    obs, rew, term, trunc, info = env.step(actions(env, GAS))
    assert rew.shape == (2, 3) and rew.dtype == np.float32
    assert term.shape == trunc.shape == (2,) and term.dtype == bool
    for key in ("alive", "final_obs", "final_alive", "episode_done", "episode_success",
                "episode_length", "episode_return", "collisions"):
        assert key in info
    assert info["alive"].shape == (2, 3) and info["alive"].dtype == bool
    assert not obs[~info["alive"]].any()  # absent cars see zeros
    with pytest.raises(ValueError, match="actions"):
        env.step(np.full((2, 3), 2))


def test_same_seed_same_trajectory_and_other_seed_differs():
    def run(seed):
        env = make_highway_junction(seed=seed, n_max=4, p_arrive=0.5, max_steps=6)
        rng = np.random.default_rng(123)
        obs, _ = env.reset()
        out = [obs]
        for _ in range(8):  # crosses one autoreset
            obs, rew, _, _, info = env.step(rng.integers(0, 2, (1, 4)))
            out += [obs, rew, info["alive"]]
        return out

    a, b, c = run(7), run(7), run(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_reset_with_seed_restarts_the_stream():
    env = make_highway_junction(n_max=4, p_arrive=0.5)
    first, _ = env.reset(seed=5)
    env.step(actions(env, GAS))
    again, _ = env.reset(seed=5)
    assert np.array_equal(first, again)


@PHYSICS
def test_no_collision_on_spawn_with_20_cars_braking(physics):
    # Stock highway-env puts 20 controlled cars on 4 lanes and they crash at step 1.
    env = build(physics, seed=0, n_max=20, p_arrive=1.0, max_steps=50)
    obs, info = env.reset()
    assert info["alive"].sum() == 4  # one car per entry: the others wait for room
    for _ in range(12):
        obs, rew, _, _, info = env.step(actions(env, BRAKE))
        assert info["collisions"].sum() == 0
        assert min_gap(env) >= env.config.spawn_clearance
    assert info["alive"].sum() == 4
    assert np.allclose(rew[info["alive"]], -0.01 * env.tau[info["alive"]])


@PHYSICS
def test_arrivals_never_overlap_under_random_driving(physics):
    # Cars keep driving, so entries free up and many arrivals happen. When a car appears, no
    # other car is on its entry lane within spawn_clearance, and none anywhere overlaps it.
    env = build(physics, seed=1, n_max=20, p_arrive=1.0, max_steps=200)
    env.reset()
    rng = np.random.default_rng(0)
    arrivals = 0
    for _ in range(25):
        _, _, _, _, info = env.step(rng.choice(2, size=(1, 20), p=[0.8, 0.2]))
        state = env.car_state()
        pos, alive = state["position"][0], info["alive"][0]
        for i in np.flatnonzero(info["arrived"][0]):
            arrivals += 1  # arrived in this step
            assert not state["crashed"][0, i]
            arm = env.arm[0, i]
            lane_dir = np.array([np.sin(arm * np.pi / 2), -np.cos(arm * np.pi / 2)])  # arm 0: -y
            lane_lat = np.array([-lane_dir[1], lane_dir[0]])
            for j in np.flatnonzero(alive):
                if j == i:
                    continue
                delta = pos[j] - pos[i]
                assert np.linalg.norm(delta) > np.hypot(5.0, 2.0)  # no overlap
                if abs(delta @ lane_lat) < 4.0:  # on the same entry lane
                    assert abs(delta @ lane_dir) >= env.config.spawn_clearance
    assert arrivals > 8


@PHYSICS
def test_crossing_collision_is_detected_and_fails_the_episode(physics):
    # Hand-built: two cars going straight from arms 0 and 1 reach the crossing point together.
    env = build(physics, seed=0, n_max=2, p_arrive=0.0, max_steps=8)
    env.reset()
    env.place_car(0, arm=0, route=1, distance=24.0)
    env.place_car(0, arm=1, route=1, distance=20.0)  # 4 m less to the crossing point
    crash_step = None
    for t in range(1, 9):
        _, rew, _, trunc, info = env.step(actions(env, GAS))
        if info["collisions"][0]:
            crash_step = t
            assert info["collisions"][0] == 2
            assert np.allclose(rew[0], -0.01 * t - 10.0)
            assert not info["alive"][0].any()  # crashed cars leave the road
            assert physics != "reference" or env.sims[0].road.vehicles == []
    assert crash_step is not None and crash_step < 8
    assert trunc[0] and info["episode_done"][0]
    assert not info["episode_success"][0]
    assert info["episode_length"][0] == 8
    expected = sum(-0.02 * t for t in range(1, crash_step + 1)) - 20.0
    assert np.isclose(info["episode_return"][0], expected, atol=1e-4)


@PHYSICS
def test_rear_end_collision_is_detected(physics):
    env = build(physics, seed=0, n_max=2, p_arrive=0.0, max_steps=10)
    env.reset()
    front = env.place_car(0, arm=2, route=0, distance=20.0, speed=0.0)
    env.place_car(0, arm=2, route=0, distance=32.0, speed=9.0)
    hit = False
    for _ in range(6):
        a = actions(env, GAS)
        a[0, front] = BRAKE
        _, _, _, _, info = env.step(a)
        hit |= bool(info["collisions"][0] == 2)
    assert hit


def test_episode_without_collision_succeeds():
    env = make_highway_junction(seed=0, n_max=1, p_arrive=0.0, max_steps=3)
    env.reset()
    env.place_car(0, arm=3, route=2)
    for _ in range(3):
        obs, rew, _, _, info = env.step(actions(env, GAS))
    assert info["episode_done"][0] and info["episode_success"][0]
    assert np.isclose(info["episode_return"][0], -0.01 * (1 + 2 + 3))
    # same-step autoreset: the car is in the final observation, the new episode is empty
    assert info["final_alive"][0, 0] and info["final_obs"][0, 0].any()
    assert not info["alive"][0, 0] and not obs[0, 0].any()


@PHYSICS
def test_masks_follow_arrivals_and_exits(physics):
    # One slot, arrivals every step, gas only: car drives through, exits, slot is masked for
    # exactly one step, then the next car arrives in the same slot.
    env = build(physics, seed=0, n_max=1, p_arrive=1.0, max_steps=60,
                spawn_distance=10.0, exit_distance=5.0)
    obs, info = env.reset()
    assert info["alive"][0, 0] and obs[0, 0].any()
    alive, rewards, taus = [], [], []
    for _ in range(14):
        was_alive = bool(env.alive[0, 0])
        obs, rew, _, _, info = env.step(actions(env, GAS))
        if was_alive and not info["alive"][0, 0]:
            # it left: it is at least exit_distance down its exit lane and did not crash
            assert info["collisions"][0] == 0
            assert physics != "reference" or env.sims[0].road.vehicles == []
        alive.append(bool(info["alive"][0, 0]))
        rewards.append(float(rew[0, 0]))
        taus.append(int(env.tau[0, 0]))
        assert obs[0, 0].any() == alive[-1]  # zero observation exactly when masked
        assert info["arrived"][0, 0] == (alive[-1] and not was_alive)
    alive = np.array(alive)
    gaps = np.flatnonzero(~alive)
    assert gaps.size >= 1 and alive[gaps[0] + 1]  # masked one step, then a new arrival
    life = gaps[0] + 1  # steps the first car was in the system
    assert np.allclose(rewards[:life], -0.01 * np.arange(1, life + 1))
    assert rewards[life] == 0.0  # the slot was empty during that step
    assert info["collisions"].sum() == 0


def test_speed_levers_leave_trajectories_identical():
    def run(**levers):
        env = make_reference(seed=3, n_max=8, p_arrive=0.5, max_steps=100, **levers)
        env.reset()
        rng = np.random.default_rng(1)
        out = []
        for _ in range(15):
            obs, rew, _, _, info = env.step(rng.integers(0, 2, (1, 8)))
            out += [obs, rew, info["collisions"]]
        return out

    fast = run()
    slow = run(fast_collision_check=False, fast_lane_lookup=False)
    assert sum(x.sum() for x in fast[2::3]) > 0  # the run includes crashes
    assert all(np.array_equal(x, y) for x, y in zip(fast, slow))


@PHYSICS
def test_render_rgb_and_ansi_headless(physics):
    env = build(physics, seed=0, n_max=4, p_arrive=1.0, render_size=128)
    env.reset()
    img = env.render("rgb_array")
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8 and img.std() > 0
    text = env.render("ansi")
    assert "car 0" in text
    with pytest.raises(ValueError, match="mode"):
        env.render("human")


def test_pettingzoo_parallel_api():
    pytest.importorskip("magicgnn.envs.parallel")
    from pettingzoo.test import parallel_api_test

    from magicgnn.envs import make_parallel

    env = make_parallel("highway_junction", seed=0, n_max=4, p_arrive=0.5, max_steps=8)
    parallel_api_test(env, num_cycles=10)


@PHYSICS
def test_a_waiting_car_times_out_once_and_fails_the_episode(physics):
    """Brake forever: the car is still on the road at tau = max_trip_steps, loses the timeout
    penalty in that step only, drives on, and the episode is not a success."""
    env = build(physics, seed=0, n_max=1, p_arrive=0.0, max_steps=8, max_trip_steps=5,
                timeout_penalty=3.0)
    env.reset()
    env.place_car(0, arm=1, route=1)
    timeouts, rewards = [], []
    for _ in range(8):
        obs, rew, _, _, info = env.step(actions(env, BRAKE))
        timeouts.append(int(info["timeouts"][0]))
        rewards.append(float(rew[0, 0]))
        assert info["exits"][0] == 0 and info["collisions"][0] == 0
    assert timeouts == [0, 0, 0, 0, 1, 0, 0, 0]
    expected = -0.01 * np.arange(1, 9)
    expected[4] -= 3.0
    assert np.allclose(rewards, expected)
    assert info["final_alive"][0, 0]  # it stayed on the road
    assert info["episode_done"][0] and not info["episode_success"][0]
    assert np.isclose(info["episode_return"][0], expected.sum(), atol=1e-5)


def test_without_a_trip_limit_waiting_succeeds():
    """max_trip_steps=0 is v0's success (no collision only): braking forever succeeds."""
    env = make_highway_junction(seed=0, n_max=1, p_arrive=0.0, max_steps=40, max_trip_steps=0)
    env.reset()
    env.place_car(0, arm=1, route=1)
    for _ in range(40):
        obs, rew, _, _, info = env.step(actions(env, BRAKE))
        assert info["timeouts"][0] == 0
    assert info["episode_done"][0] and info["episode_success"][0]


@PHYSICS
def test_exits_count_the_cars_that_leave_through_their_exit(physics):
    env = build(physics, seed=0, n_max=2, p_arrive=0.0, max_steps=30)
    env.reset()
    env.place_car(0, arm=0, route=1)
    env.place_car(0, arm=2, route=2)
    exits = 0
    for _ in range(30):
        was = env.alive[0].sum()
        obs, rew, _, _, info = env.step(actions(env, GAS))
        exits += int(info["exits"][0])
        if info["exits"][0]:
            assert env.alive[0].sum() == was - info["exits"][0]
    assert exits == 2 and info["episode_success"][0]


@PHYSICS
def test_turn_signals_show_each_neighbours_route(physics):
    """v2 option: each neighbour row ends with onehot(that car's route); off, the rows are the
    v1 rows unchanged."""
    on = build(physics, seed=0, n_max=3, p_arrive=0.0, vision_count=2, turn_signals=True)
    off = build(physics, seed=0, n_max=3, p_arrive=0.0, vision_count=2)
    assert on.obs_dim == off.obs_dim + 3 * 2
    routes = {0: 0, 1: 2, 2: 1}  # arm -> route: left, right, straight
    for env in (on, off):
        env.reset()
        for arm, route in routes.items():
            env.place_car(0, arm=arm, route=route, distance=5.0)
    o_on, alive = on.observe()
    o_off, _ = off.observe()
    assert alive[0].all()
    head = 6 + 3 + 2  # ego, own route, last action
    rows_on = o_on[0, :, head:].reshape(3, 2, 10)
    rows_off = o_off[0, :, head:].reshape(3, 2, 7)
    np.testing.assert_array_equal(rows_on[..., :7], rows_off)  # kinematics unchanged
    pos = on.car_state()["position"][0]
    for i in range(3):
        others = [j for j in range(3) if j != i]
        near = sorted(others, key=lambda j: np.linalg.norm(pos[j] - pos[i]))  # all within 40 m
        for k, j in enumerate(near):
            assert rows_on[i, k, 0] == 1.0
            np.testing.assert_array_equal(rows_on[i, k, 7:], np.eye(3)[routes[j]])
    with pytest.raises(ValueError, match="turn_signals"):
        HighwayJunctionConfig(turn_signals="yes")
