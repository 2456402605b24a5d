"""magicgnn.integrations.vmas: VMAS scenarios under the batched contract, tensors kept on device."""
import numpy as np
import pytest
import torch

pytest.importorskip("vmas")

from magicgnn.envs import from_vmas, make  # noqa: E402
from magicgnn.envs.conformance import check_batched_env, check_seeding  # noqa: E402
from magicgnn.integrations.vmas import VmasVectorEnv, scenario_options  # noqa: E402
from magicgnn.policies import make as make_policy  # noqa: E402
from magicgnn.rl.rollout import Collector  # noqa: E402

torch.set_num_threads(1)


@pytest.mark.parametrize("scenario, opts", [("balance", {}), ("navigation", {"n_agents": 2})])
def test_conformance(scenario, opts):
    env = from_vmas(scenario, 3, seed=0, output="numpy", max_steps=20, **opts)
    counts = check_batched_env(env, num_steps=60)
    assert counts["episodes"] >= 6 and counts["arrivals"] == 0
    env.close()


def test_seeding():
    check_seeding("vmas:balance", num_envs=2, num_steps=15, output="numpy", max_steps=10)


def test_torch_output_is_the_numpy_output_as_tensors():
    a = from_vmas("balance", 4, seed=3, max_steps=8)
    b = from_vmas("balance", 4, seed=3, max_steps=8, output="numpy")
    assert a.torch_native and not b.torch_native
    (oa, ia), (ob, ib) = a.reset(seed=3), b.reset(seed=3)
    assert isinstance(oa, torch.Tensor) and oa.dtype == torch.float32 and oa.device == a.device
    np.testing.assert_array_equal(oa.numpy(), ob)
    rng = np.random.default_rng(0)
    for t in range(20):
        act = rng.integers(0, a.num_actions, size=(4, a.num_agents))
        sa, sb = a.step(torch.as_tensor(act)), b.step(act)  # a tensor, and numpy actions
        for x, y in zip(sa[:2], sb[:2]):
            assert isinstance(x, torch.Tensor)
            np.testing.assert_array_equal(x.numpy(), y, err_msg=str(t))
        for x, y in zip(sa[2:4], sb[2:4]):  # the flags are numpy in both
            np.testing.assert_array_equal(x, y)
        for k in ("alive", "final_obs", "final_alive"):
            np.testing.assert_array_equal(sa[4][k].numpy(), sb[4][k])
        for k in ("arrived", "episode_done", "episode_success", "episode_length", "episode_return"):
            assert isinstance(sa[4][k], np.ndarray)
            np.testing.assert_array_equal(sa[4][k], sb[4][k])
    assert sb[4]["episode_length"].max() <= 8


def test_horizon_truncates_and_success_follows_termination():
    env = from_vmas("navigation", 2, seed=0, n_agents=2, max_steps=5, output="numpy",
                    success="terminated")
    env.reset()
    for t in range(5):
        _, _, term, trunc, info = env.step(np.zeros((2, 2), dtype=np.int64))  # action 0: stay
    assert info["episode_done"].all() and trunc.all() and not term.any()
    np.testing.assert_array_equal(info["episode_length"], [5, 5])
    assert not info["episode_success"].any()  # the horizon is no success


def test_bad_actions_as_tensors_raise_value_error():
    env = from_vmas("balance", 2, seed=0)
    env.reset()
    N, A = env.num_agents, env.num_actions
    for bad in (torch.zeros(2, N + 1, dtype=torch.long), torch.zeros(2, N),
                torch.full((2, N), A), torch.full((2, N), -1)):
        with pytest.raises(ValueError, match="actions: expected"):
            env.step(bad)


def test_refusals_name_the_problem():
    with pytest.raises(ValueError, match="continuous_actions: expected False"):
        from_vmas("balance", 1, continuous_actions=True)
    with pytest.raises(ValueError, match="multidiscrete_actions: set by from_vmas"):
        from_vmas("balance", 1, multidiscrete_actions=True)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['n_agentz'\].*n_agents"):
        make("vmas:balance", n_agentz=3)
    with pytest.raises(ValueError, match="vmas:no_such_scenario: unknown scenario; expected one of .*balance"):
        make("vmas:no_such_scenario")
    with pytest.raises(ValueError, match="output: expected one of"):
        from_vmas("balance", 1, output="jax")


def test_scenario_options_are_read_from_make_world():
    from vmas.scenarios import load

    assert {"n_agents", "package_mass"} <= scenario_options(load("balance.py").Scenario())


def test_collector_keeps_the_tensors_it_is_given():
    # the observation the policy sees is the env's own tensor (no numpy round trip, no copy),
    # and the env receives the sampled actions as a tensor
    env = from_vmas("balance", 3, seed=0, max_steps=6)
    seen = {}
    step = env.step

    def spy(actions):
        seen["actions"] = actions
        out = step(actions)
        seen["obs"] = out[0]
        return out

    env.step = spy
    policy = make_policy("magic", env.obs_dim, env.num_actions, hidden_size=16)
    collector = Collector(env, policy)
    collector.reset(seed=0)
    batch = collector.collect(steps=8, tbptt=4, grad=False)
    assert isinstance(seen["actions"], torch.Tensor)
    assert collector.obs.data_ptr() == seen["obs"].data_ptr()
    assert batch.rewards.shape == (8, 3, env.num_agents) and len(batch.episode_length) == 3
    assert isinstance(env, VmasVectorEnv)


def test_the_callers_random_streams_are_not_consumed():
    env = from_vmas("balance", 2, seed=0, max_steps=3)
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    env.reset()
    for _ in range(4):  # steps and an autoreset (new random starts)
        env.step(np.zeros((2, env.num_agents), dtype=np.int64))
    assert torch.equal(torch.rand(3), expected)


def test_render_copy():
    env = from_vmas("balance", 2, seed=0)
    env.reset()
    try:
        frame = env.render("rgb_array", index=1)
    except NotImplementedError as err:  # no OpenGL on this machine: a clear reason instead
        assert "OpenGL" in str(err)
        return
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    env.close()


def test_unseeded_adapters_differ_and_seeded_ones_agree():
    a, b = from_vmas("balance", 2, output="numpy"), from_vmas("balance", 2, output="numpy")
    assert not np.array_equal(a.reset()[0], b.reset()[0])
    c, d = from_vmas("balance", 2, seed=4, output="numpy"), from_vmas("balance", 2, seed=4, output="numpy")
    np.testing.assert_array_equal(c.reset()[0], d.reset()[0])


def _agent_positions(env):
    return np.stack([a.state.pos[:, :2].numpy() for a in env._env.agents], axis=1)


@pytest.mark.parametrize("output", ["torch", "numpy"])
def test_positions_are_the_agents_world_positions_and_follow_autoreset(output):
    env = from_vmas("navigation", 3, seed=0, n_agents=2, max_steps=4, output=output)
    _, info = env.reset(seed=0)
    pos = info["positions"]
    assert isinstance(pos, np.ndarray) and pos.shape == (3, 2, 2) and pos.dtype == np.float32
    np.testing.assert_array_equal(pos, _agent_positions(env))
    rng = np.random.default_rng(0)
    resets = 0
    for t in range(9):
        _, _, term, trunc, info = env.step(rng.integers(0, env.num_actions, size=(3, 2)))
        new = info["positions"]
        assert isinstance(new, np.ndarray) and new.dtype == np.float32 and new.flags.c_contiguous
        np.testing.assert_array_equal(new, _agent_positions(env))  # after the resets: the new episode's
        done = term | trunc
        if done.any():
            assert not np.allclose(new[done], pos[done])  # the worlds were reset
            resets += int(done.sum())
        pos = new
    assert resets >= 6  # at steps 4 and 8


def test_positions_are_numpy_and_equal_in_both_outputs():
    a = from_vmas("balance", 2, seed=5, max_steps=6)
    b = from_vmas("balance", 2, seed=5, max_steps=6, output="numpy")
    np.testing.assert_array_equal(a.reset(seed=5)[1]["positions"], b.reset(seed=5)[1]["positions"])
    rng = np.random.default_rng(0)
    for _ in range(14):
        act = rng.integers(0, a.num_actions, size=(2, a.num_agents))
        pa, pb = a.step(torch.as_tensor(act))[4]["positions"], b.step(act)[4]["positions"]
        assert isinstance(pa, np.ndarray)
        np.testing.assert_array_equal(pa, pb)
