"""Traffic Junction easy's reward structure, measured with the scripted policies of
experiments/tj_analysis.py: the facts docs/results.md relies on to explain why learners
collapse to "always gas" there."""
import importlib.util
import os

import pytest

_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "experiments", "tj_analysis.py")


@pytest.fixture(scope="module")
def scores():
    spec = importlib.util.spec_from_file_location("tj_analysis", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return {name: mod.play(rule, episodes=600, num_envs=100, seed=3) for name, rule in mod.RULES.items()}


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
