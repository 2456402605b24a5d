"""Traffic Junction easy's reward structure, measured with the scripted policies of
experiments/tj_analysis.py: the facts docs/results.md relies on to explain why learners
collapse to "always gas" there."""
import importlib.util
import os

import numpy as np
import pytest

_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "experiments", "tj_analysis.py")


@pytest.fixture(scope="module")
def analysis():
    spec = importlib.util.spec_from_file_location("tj_analysis", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def scores(analysis):
    return {name: analysis.play(rule, episodes=600, num_envs=100, seed=3)
            for name, rule in analysis.RULES.items()}


def test_all_gas_succeeds_about_a_quarter_of_the_time(scores):
    assert 0.2 < scores["all_gas"][1] < 0.36


def test_a_lone_yield_succeeds_more_often_but_returns_less_than_all_gas(scores):
    # rear-end collisions persist (the two cars move together), so yielding with a car behind
    # costs more than the junction collision it avoids
    (gas_ret, gas_succ), (yield_ret, yield_succ) = scores["all_gas"], scores["yield"]
    assert yield_succ > gas_succ + 0.3 and yield_ret < gas_ret


def test_coordinated_braking_is_nearly_always_safe_and_best(scores):
    ret, succ = scores["yield_and_followers"]
    assert succ > 0.97 and ret > max(r for r, _ in scores.values()) - 1e-9
    assert scores["yield_if_alone"][0] > scores["all_gas"][0]


def test_keeping_distance_without_messages_does_not_solve_it(scores):
    # the local alternative to communication (brake whenever the next cell holds a car) queues
    # cars back onto the arrival cell, where new cars enter regardless: far below coordination
    ret, succ = scores["yield_keep_distance"]
    assert succ < scores["yield_and_followers"][1] - 0.2 and ret < scores["yield_if_alone"][0]


def test_probe_situations_tell_a_follower_with_a_hidden_conflict_from_one_without(analysis):
    V, H, J = analysis.VERTICAL, analysis.HORIZONTAL, analysis.JUNCTION
    # cars 0-2: vertical front car, its follower, horizontal front car (env 0 only); car 3 absent
    state = {"alive": np.array([[1, 1, 1, 0], [1, 1, 0, 0]], bool),
             "route": np.array([[V, V, H, V], [V, V, H, V]]),
             "route_pos": np.array([[J - 1, J - 2, J - 1, J - 2], [J - 1, J - 2, J - 1, J - 2]])}
    sit = analysis._situations(state)
    assert sit["behind a front car, conflict"].tolist() == [[False, True, False, False], [False] * 4]
    assert sit["behind a front car, no conflict"].tolist() == [[False] * 4, [False, True, False, False]]
    assert sit["vertical, conflict, car behind"].tolist() == [[True, False, False, False], [False] * 4]
    assert sit["vertical, conflict, alone"].sum() == 0 and sit["horizontal, conflict"][0, 2]


def test_message_spread_separates_within_environment_from_overall_variation(analysis):
    z = np.array([[[1.0, 0.0], [1.0, 0.0], [9.0, 9.0]],    # env 0: two alive cars, same vector
                  [[3.0, 0.0], [5.0, 0.0], [0.0, 0.0]],    # env 1: two alive cars, 2 apart
                  [[7.0, 7.0], [0.0, 0.0], [0.0, 0.0]]])   # env 2: one alive car (no within term)
    alive = np.array([[1, 1, 0], [1, 1, 0], [1, 0, 0]], bool)
    within, overall = analysis.spread(z, alive)
    assert within == pytest.approx((0 + 0 + 1 + 1) / 4)  # squared distances to each env's mean
    za = z[alive]
    assert overall == pytest.approx(((za - za.mean(0)) ** 2).sum(1).mean())
    assert overall > 10 * within
