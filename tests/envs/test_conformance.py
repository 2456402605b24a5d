"""The shipped conformance checks over every registered preset.

Presets whose module (or optional dependency, e.g. gfootball for ``grf_3v2``) is not importable
here are skipped. Slow simulators (highway_junction) run with a small budget."""
import importlib
import warnings

import numpy as np
import pytest

from magicgnn.envs import PRESETS, make
from magicgnn.envs.conformance import check_batched_env, check_parallel_api, check_seeding

# steps of check_batched_env, steps of check_seeding, cycles of the PettingZoo test
BUDGET = {"highway_junction": (8, 4, 8), "grf_3v2": (30, 20, 30)}  # slow engines: fewer steps
DEFAULT_BUDGET = (150, 40, 100)


def _make_or_skip(name, **kwargs):
    try:
        return make(name, **kwargs)
    except ImportError as exc:  # module not written yet, or optional dependency missing
        pytest.skip(f"{name}: {exc}")


@pytest.mark.parametrize("name", PRESETS)
def test_batched_contract(name):
    steps, _, _ = BUDGET.get(name, DEFAULT_BUDGET)
    env = _make_or_skip(name, num_envs=2, seed=0)
    counts = check_batched_env(env, num_steps=steps)
    assert counts["steps"] == steps
    env.close()


@pytest.mark.parametrize("name", PRESETS)
def test_seeding(name):
    _, steps, _ = BUDGET.get(name, DEFAULT_BUDGET)
    _make_or_skip(name, num_envs=1, seed=0).close()
    check_seeding(name, num_envs=2, num_steps=steps)


@pytest.mark.parametrize("name", PRESETS)
def test_pettingzoo_parallel_api(name):
    _, _, cycles = BUDGET.get(name, DEFAULT_BUDGET)
    _make_or_skip(name, num_envs=1, seed=0).close()
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        check_parallel_api(name, num_cycles=cycles)


@pytest.mark.parametrize("name", [n for n in PRESETS if n.startswith(("predator_prey", "traffic_junction"))])
def test_grid_presets_finish_episodes(name):
    counts = check_batched_env(make(name, num_envs=4, seed=1), num_steps=100)
    assert counts["episodes"] >= 4  # autoreset paths were exercised
    if name.startswith("traffic_junction"):
        assert counts["arrivals"] > 0  # cars came: the arrival checks were exercised
    else:
        assert counts["arrivals"] == 0  # Predator-Prey's agents never change


@pytest.mark.parametrize("name", ["soccer_3v2", "highway_junction"])
def test_arrivals_of_the_other_presets(name):
    steps, _, _ = BUDGET.get(name, DEFAULT_BUDGET)
    counts = check_batched_env(_make_or_skip(name, num_envs=2, seed=0), num_steps=steps)
    if name == "soccer_3v2":
        assert counts["arrivals"] == 0
    else:
        assert counts["arrivals"] > 0  # the first cars enter within a few steps


class _Broken:
    """Wraps an env and breaks one rule of the contract, to show the checks can fail."""

    def __init__(self, env, flaw):
        self.env, self.flaw = env, flaw

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, seed=None):
        return self.env.reset(seed=seed)

    def step(self, actions):
        if self.flaw == "accepts_floats":
            actions = np.asarray(actions).astype(np.int64) % self.env.num_actions
        obs, rew, term, trunc, info = self.env.step(actions)
        if self.flaw == "float64_obs":
            obs = obs.astype(np.float64)
        if self.flaw == "no_final_obs":
            info = {k: v for k, v in info.items() if k != "final_obs"}
        if self.flaw == "wrong_length":
            info["episode_length"] = np.where(info["episode_done"], info["episode_length"] + 1, 0)
        if self.flaw == "no_arrived":
            info = {k: v for k, v in info.items() if k != "arrived"}
        if self.flaw == "arrived_not_alive":
            info["arrived"] = np.ones_like(info["alive"])
        if self.flaw == "missed_arrivals":
            info["arrived"] = np.zeros_like(info["alive"])
        return obs, rew, term, trunc, info


@pytest.mark.parametrize("flaw", ["accepts_floats", "float64_obs", "no_final_obs", "wrong_length",
                                  "no_arrived", "arrived_not_alive", "missed_arrivals"])
def test_checks_catch_a_broken_env(flaw):
    if flaw == "missed_arrivals":  # an env whose agents come and go
        env = _Broken(make("traffic_junction_easy", num_envs=2, seed=0), flaw)
    else:
        env = _Broken(make("predator_prey", num_envs=2, seed=0, dim=3, n_predators=2, max_steps=5), flaw)
    with pytest.raises(AssertionError):
        check_batched_env(env, num_steps=30)


def test_module_of_every_preset_is_declared():
    from magicgnn.envs import _REGISTRY

    for name, (module, func, _) in _REGISTRY.items():
        assert isinstance(module, str) and isinstance(func, str)
        if name.startswith(("predator_prey", "traffic_junction")):
            assert hasattr(importlib.import_module(f"magicgnn.envs.{module}"), func)
