"""The highway junction's vectorised physics against highway-env's own car objects stepped one
by one (``highway_reference.py``, the reference): same trajectories, same crashes, same env."""
import numpy as np
import pytest

pytest.importorskip("highway_env")

from magicgnn.envs import make  # noqa: E402
from magicgnn.envs.conformance import check_batched_env, check_seeding  # noqa: E402
from highway_reference import make_reference  # noqa: E402  (tests/envs)


def _pair(**kw):
    return [make_reference(**kw), make("highway_junction", **kw)]


@pytest.mark.parametrize("turn_signals", [False, True])
def test_vectorized_physics_matches_the_reference_over_1000_steps(turn_signals):
    """1,000 steps of random actions, busy junction (crashes, impacts, arrivals, resets): every
    car within 1e-6 m and 1e-6 rad of highway-env's, and identical crash, mask and arrival flags
    (and observations, with the v2 turn signals too)."""
    ref, vec = _pair(num_envs=1, seed=3, n_max=10, p_arrive=0.3, max_steps=50,
                     turn_signals=turn_signals)
    o_ref, i_ref = ref.reset()
    o_vec, i_vec = vec.reset()
    assert np.array_equal(i_ref["alive"], i_vec["alive"])
    rng = np.random.default_rng(0)
    crashes = arrivals = impacts = 0
    for t in range(1000):
        a = rng.choice(2, size=(1, 10), p=[0.7, 0.3])
        out_ref, out_vec = ref.step(a), vec.step(a)
        s_ref, s_vec = ref.car_state(), vec.car_state()
        for key in ("alive", "arrived", "collisions", "timeouts", "exits", "episode_done",
                    "episode_success"):
            assert np.array_equal(out_ref[4][key], out_vec[4][key]), (t, key)
        assert np.abs(s_ref["position"] - s_vec["position"]).max() <= 1e-6, t
        assert np.abs(s_ref["heading"] - s_vec["heading"]).max() <= 1e-6, t
        assert np.abs(s_ref["speed"] - s_vec["speed"]).max() <= 1e-6, t
        np.testing.assert_allclose(out_ref[0], out_vec[0], atol=1e-5)  # observations
        np.testing.assert_allclose(out_ref[1], out_vec[1], atol=1e-6)  # rewards
        crashes += int(out_ref[4]["collisions"].sum())
        arrivals += int(out_ref[4]["arrived"].sum())
        impacts += int(vec._phys.has_impact[vec.alive].any())  # predicted overlap pending
    assert crashes > 50 and arrivals > 200 and impacts > 0  # all paths were exercised


def test_rear_end_crash_frame_by_frame():
    """One frame per decision: a car runs into a stopped one on the same lane, both paths crash
    both cars in the same frame, at the same positions until then."""
    ref, vec = _pair(num_envs=1, seed=0, n_max=2, p_arrive=0.0, max_steps=10,
                     simulation_frequency=10, policy_frequency=10)
    for env in (ref, vec):
        env.reset()
        env.place_car(0, arm=2, route=0, distance=20.0, speed=0.0)
        env.place_car(0, arm=2, route=0, distance=27.2, speed=9.0)
    moved = []
    for _ in range(4):
        a = np.array([[1, 0]])
        out = [env.step(a) for env in (ref, vec)]
        s_ref, s_vec = ref.car_state(), vec.car_state()
        assert np.array_equal(out[0][4]["collisions"], out[1][4]["collisions"])
        assert np.abs(s_ref["position"] - s_vec["position"]).max() <= 1e-9
        moved.append(int(out[0][4]["collisions"][0]))
    assert sum(moved) == 2


def test_vectorized_conformance_and_seeding():
    env = make("highway_junction", num_envs=4, seed=0, p_arrive=0.2)
    counts = check_batched_env(env, num_steps=200)
    assert counts["episodes"] >= 4 and counts["arrivals"] > 50
    check_seeding("highway_junction", num_envs=2, num_steps=60)


def test_vectorized_requires_cars_to_leave_before_the_exit_lane_ends():
    with pytest.raises(ValueError, match="exit_distance"):
        make("highway_junction", exit_distance=99.0)


def test_physics_option_names_the_one_back_end():
    make("highway_junction", physics="vectorized").close()  # a run.json may state it
    for other in ("highway_env", "numpy"):
        with pytest.raises(ValueError, match="physics: expected 'vectorized'.*highway_reference"):
            make("highway_junction", physics=other)


def test_rendering_syncs_the_arrays_into_highway_env_graphics():
    ref, vec = _pair(num_envs=1, seed=2, n_max=6, p_arrive=0.5, render_size=128)
    for env in (ref, vec):
        env.reset()
        for _ in range(4):
            env.step(np.zeros((1, 6), dtype=np.int64))
    assert np.array_equal(ref.render("rgb_array"), vec.render("rgb_array"))
    assert ref.render("ansi") == vec.render("ansi")
