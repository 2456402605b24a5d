"""Conformance checks of the batched-env contract (``magicgnn.envs.base``), shipped with the
package in the way PettingZoo ships ``parallel_api_test`` and ``seed_test``.

* ``check_batched_env(env, num_steps=...)``: spaces, shapes and dtypes, the ``info`` keys, the
  alive mask (absent agents have zero observations), the arrivals (``arrived`` within ``alive``,
  false in finished rows, true wherever an empty slot filled), same-step autoreset and the
  ``final_*`` / ``episode_*`` bookkeeping, ``ValueError`` on bad actions, and, where
  ``reset()`` reports ``info["positions"]``, that every ``step()`` does too, as a new finite
  float32 [B, N, 2] array each call that shares no memory with the env's state arrays.
* ``check_seeding(name, ...)``: the same seed gives the same trajectories; another seed, and
  another environment of the same batch, give different ones.
* ``check_parallel_api(name, ...)``: PettingZoo's own ``parallel_api_test`` on
  ``make_parallel(name)``.

Each raises ``AssertionError`` with a message on the first violation.
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces

_REQUIRED_INFO = ("alive", "arrived", "final_obs", "final_alive", "episode_done", "episode_success",
                  "episode_length", "episode_return")


def _random_actions(rng: np.random.Generator, env) -> np.ndarray:
    return rng.integers(0, env.num_actions, size=(env.num_envs, env.num_agents), dtype=np.int64)


def _check_obs(env, obs, alive, where: str) -> None:
    B, N, D = env.num_envs, env.num_agents, env.obs_dim
    assert isinstance(obs, np.ndarray) and obs.shape == (B, N, D), f"{where}: obs shape {getattr(obs, 'shape', None)} != {(B, N, D)}"
    assert obs.dtype == np.float32, f"{where}: obs dtype {obs.dtype} != float32"
    assert np.isfinite(obs).all(), f"{where}: obs has non-finite values"
    assert isinstance(alive, np.ndarray) and alive.shape == (B, N) and alive.dtype == bool, f"{where}: alive must be bool [B, N]"
    assert not np.any(obs[~alive]), f"{where}: absent agents must have all-zero observations"


def _state_arrays(env):
    """``(name, array)`` for the numpy arrays among the env's attributes and those of the objects
    it holds (one level down: a physics engine, a wrapped env), which a returned array must not
    alias."""
    for name, value in vars(env).items():
        if isinstance(value, np.ndarray):
            yield name, value
        elif hasattr(value, "__dict__") and not isinstance(value, type):
            for inner, arr in vars(value).items():
                if isinstance(arr, np.ndarray):
                    yield f"{name}.{inner}", arr


def _check_positions(env, info, where: str, previous) -> np.ndarray:
    """``info["positions"]``: float32 [B, N, 2], finite, a new array: no memory shared with the
    previous call's (``previous``: ``(array, copy)`` or ``None``), which must be unchanged, nor
    with the env's state arrays. Returns it."""
    B, N = env.num_envs, env.num_agents
    assert "positions" in info, f"{where}: info lacks 'positions' (reset() reports it: every step() must)"
    pos = info["positions"]
    assert isinstance(pos, np.ndarray), f"{where}: positions must be a numpy array, got {type(pos).__name__}"
    assert pos.shape == (B, N, 2), f"{where}: positions shape {pos.shape} != {(B, N, 2)}"
    assert pos.dtype == np.float32, f"{where}: positions dtype {pos.dtype} != float32"
    assert np.isfinite(pos).all(), f"{where}: positions has non-finite values (absent agents too must be finite)"
    if previous is not None:
        before, copy = previous
        assert not np.may_share_memory(pos, before), f"{where}: positions must be a new array each call (it shares memory with the previous call's)"
        assert np.array_equal(before, copy), f"{where}: the env changed the positions it returned in an earlier call"
    for name, arr in _state_arrays(env):
        assert not np.may_share_memory(pos, arr), f"{where}: positions share memory with env.{name}: return a copy, callers must not alias the env's state"
    return pos


def check_batched_env(env, num_steps: int = 200, seed: int = 0) -> dict:
    """Run ``env`` for ``num_steps`` random steps and check the contract. Returns counts
    (``steps``, ``episodes``, ``arrivals``) so a caller can assert that episodes did finish."""
    B = env.num_envs
    _check_spaces(env)
    obs, info = env.reset(seed=seed)
    assert isinstance(info, dict) and "alive" in info, "reset() info must hold 'alive'"
    _check_obs(env, obs, info["alive"], "reset")
    has_positions = "positions" in info  # optional; where reset() reports it, every step() must
    if has_positions:
        _check_positions(env, info, "reset", None)
    _check_bad_actions(env)
    obs, info = env.reset(seed=seed)
    prev_alive = info["alive"]
    previous = None
    if has_positions:
        pos = _check_positions(env, info, "second reset", None)
        previous = (pos, pos.copy())
    else:
        assert "positions" not in info, "reset() reported 'positions' only on the second call"

    rng = np.random.default_rng(seed)
    lengths = np.zeros(B, dtype=np.int64)
    returns = np.zeros(B, dtype=np.float64)
    episodes = arrivals = 0
    for step in range(num_steps):
        obs, rew, term, trunc, info = env.step(_random_actions(rng, env))
        where = f"step {step}"
        missing = [k for k in _REQUIRED_INFO if k not in info]
        assert not missing, f"{where}: info lacks {missing}"
        _check_obs(env, obs, info["alive"], where)
        _check_obs(env, info["final_obs"], info["final_alive"], where + " final_obs")
        if has_positions:
            pos = _check_positions(env, info, where, previous)
            previous = (pos, pos.copy())
        else:
            assert "positions" not in info, f"{where}: step() info has 'positions' but reset() info has not (report it in both)"
        assert rew.shape == (B, env.num_agents) and rew.dtype == np.float32, f"{where}: rewards must be float32 [B, N]"
        assert np.isfinite(rew).all(), f"{where}: non-finite rewards"
        absent = ~prev_alive & ~info["final_alive"]  # absent before and after the step
        assert not np.any(rew[absent]), f"{where}: an agent absent before and after a step got a reward"
        arrivals += _check_arrivals(env, info, prev_alive, where)
        prev_alive = info["alive"]
        done = _check_episode_keys(env, obs, term, trunc, info, where)
        lengths += 1
        returns += rew.sum(axis=1, dtype=np.float64)
        if done.any():
            _check_finished(info, done, lengths, returns, where)
            episodes += int(done.sum())
            lengths[done] = 0
            returns[done] = 0.0
    return {"steps": num_steps, "episodes": episodes, "arrivals": arrivals}


def _check_spaces(env) -> None:
    """The sizes are positive ints and the spaces a ``Box(obs_dim)`` and a ``Discrete``."""
    for attr in ("num_envs", "num_agents", "obs_dim", "num_actions"):
        value = getattr(env, attr)
        assert isinstance(value, (int, np.integer)) and value >= 1, f"{attr} must be a positive int, got {value!r}"
    assert isinstance(env.single_observation_space, spaces.Box), "single_observation_space must be a Box"
    assert env.single_observation_space.shape == (env.obs_dim,), "single_observation_space shape != (obs_dim,)"
    assert isinstance(env.single_action_space, spaces.Discrete), "single_action_space must be Discrete"
    assert env.single_action_space.n == env.num_actions, "single_action_space.n != num_actions"


def _check_bad_actions(env) -> None:
    """Actions of the wrong shape, dtype or range must raise ``ValueError``."""
    B, N = env.num_envs, env.num_agents
    bad = {
        "wrong shape": np.zeros((B, N + 1), dtype=np.int64),
        "float dtype": np.zeros((B, N), dtype=np.float32),
        "too large": np.full((B, N), env.num_actions, dtype=np.int64),
        "negative": np.full((B, N), -1, dtype=np.int64),
    }
    for what, actions in bad.items():
        try:
            env.step(actions)
        except ValueError:
            pass
        else:
            raise AssertionError(f"step() with actions of {what} must raise ValueError")


def _check_arrivals(env, info, prev_alive, where: str) -> int:
    """``info["arrived"]``: bool [B, N], within ``alive``, false in finished rows, true wherever
    an empty slot filled. Returns the number of arrivals."""
    B, N = env.num_envs, env.num_agents
    arrived = info["arrived"]
    assert isinstance(arrived, np.ndarray) and arrived.shape == (B, N) and arrived.dtype == bool, f"{where}: arrived must be bool [B, N]"
    assert not np.any(arrived & ~info["alive"]), f"{where}: arrived must be a subset of alive"
    finished = info["episode_done"]
    assert not np.any(arrived[finished]), f"{where}: arrived must be false in rows that finished (a new episode)"
    entered = ~prev_alive & info["alive"] & ~finished[:, None]  # an empty slot filled
    assert not np.any(entered & ~arrived), f"{where}: a slot that was empty and is alive now must be arrived"
    return int(arrived.sum())


def _check_episode_keys(env, obs, term, trunc, info, where: str) -> np.ndarray:
    """``terminated`` / ``truncated`` and the ``episode_*`` and ``final_*`` keys of one step.
    Returns ``episode_done`` [B]."""
    B = env.num_envs
    for name, arr in (("terminated", term), ("truncated", trunc)):
        assert isinstance(arr, np.ndarray) and arr.shape == (B,) and arr.dtype == bool, f"{where}: {name} must be bool [B]"
    done = info["episode_done"]
    assert done.dtype == bool and done.shape == (B,), f"{where}: episode_done must be bool [B]"
    assert np.array_equal(done, term | trunc), f"{where}: episode_done != terminated | truncated"
    for key, dtype in (("episode_success", np.bool_), ("episode_length", np.int64), ("episode_return", np.float32)):
        arr = info[key]
        assert arr.shape == (B,) and arr.dtype == dtype, f"{where}: {key} must be {np.dtype(dtype)} [B], got {arr.dtype} {arr.shape}"
        assert not np.any(arr[~done]), f"{where}: {key} must be 0 where the episode is not done"
    not_done = ~done
    assert np.array_equal(info["final_obs"][not_done], obs[not_done]), f"{where}: final_obs != obs where not done"
    assert np.array_equal(info["final_alive"][not_done], info["alive"][not_done]), f"{where}: final_alive != alive where not done"
    return done


def _check_finished(info, done, lengths, returns, where: str) -> None:
    """The finished rows' ``episode_length`` and ``episode_return`` against the steps and
    rewards counted since their episode began."""
    assert np.array_equal(info["episode_length"][done], lengths[done]), (
        f"{where}: episode_length {info['episode_length'][done]} != steps counted {lengths[done]}"
    )
    np.testing.assert_allclose(info["episode_return"][done], returns[done], rtol=1e-4, atol=1e-3,
                               err_msg=f"{where}: episode_return != summed rewards")


def check_seeding(name: str, num_envs: int = 2, num_steps: int = 50, seed: int = 123, **overrides) -> None:
    """Same seed -> identical trajectories; a different seed, and the other environments of a
    batch, -> different ones (checked over ``num_steps`` steps with seeded random actions)."""
    from . import make

    def rollout(s):
        env = make(name, num_envs=num_envs, seed=s, **overrides)
        rng = np.random.default_rng(0)
        obs, info = env.reset(seed=s)
        trace, positions = [obs], [info.get("positions")]
        for _ in range(num_steps):
            obs, rew, term, trunc, info = env.step(_random_actions(rng, env))
            trace += [obs, rew, term, trunc, info["alive"], info["final_obs"]]
            positions.append(info.get("positions"))
        env.close()
        return trace, positions

    (a, pos_a), (b, pos_b), (c, _) = rollout(seed), rollout(seed), rollout(seed + 1)
    for x, y in zip(a, b):
        assert np.array_equal(x, y), f"{name}: the same seed gave different trajectories"
    for x, y in zip(pos_a, pos_b):  # (None where the env reports no positions)
        assert (x is None and y is None) or np.array_equal(x, y), f"{name}: the same seed gave different info['positions']"
    assert any(not np.array_equal(x, y) for x, y in zip(a, c)), f"{name}: seeds {seed} and {seed + 1} gave the same trajectory"
    if num_envs >= 2:
        obs = np.stack([x for x in a[::6]])  # observations over time [T, B, N, D]
        assert not np.array_equal(obs[:, 0], obs[:, 1]), f"{name}: environments 0 and 1 of a batch were identical"


def check_parallel_api(name: str, num_cycles: int = 100, seed: int = 0, **overrides) -> None:
    """PettingZoo's ``parallel_api_test`` on ``make_parallel(name, **overrides)``."""
    from pettingzoo.test import parallel_api_test

    from . import make_parallel

    env = make_parallel(name, seed=seed, **overrides)
    parallel_api_test(env, num_cycles=num_cycles)
    env.close()
