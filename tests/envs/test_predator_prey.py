import numpy as np
import pytest

from magicgnn.envs import make
from magicgnn.envs.predator_prey import PredatorPreyConfig, make_predator_prey
from reference_loop import LoopBatch, LoopPredatorPrey


def cell(env, obs_row, k):
    """The vocab vector of window cell k of one agent's observation."""
    return obs_row.reshape(env.window ** 2, env.vocab)[k]


@pytest.mark.parametrize("dim,vision,expected", [(10, 1, 936), (20, 1, 3636), (10, 0, 104)])
def test_obs_dim(dim, vision, expected):
    env = make_predator_prey(dim=dim, vision=vision, n_predators=3)
    assert env.obs_dim == expected
    obs, info = env.reset(seed=0)
    assert obs.shape == (1, 3, expected) and obs.dtype == np.float32
    assert info["alive"].all()


def test_presets_use_paper_settings():
    for name, (dim, n, steps) in {"predator_prey_5": (10, 5, 40), "predator_prey_10": (20, 10, 80)}.items():
        env = make(name)
        cfg = env.config
        assert (cfg.dim, cfg.n_predators, cfg.vision, cfg.max_steps, cfg.mode) == (dim, n, 1, steps, "mixed")
    assert make("predator_prey_5").use_table and not make("predator_prey_10").use_table


def test_window_at_the_border_and_counts():
    env = make_predator_prey(dim=5, n_predators=2, vision=1)
    env.reset(seed=0)
    # predator 0 in the top-left corner, predator 1 and the prey right of it
    obs = env.set_state(predator_pos=[[[0, 0], [0, 1]]], prey_pos=[[0, 1]])
    o = obs[0, 0]
    outside = env.outside_index
    for k in (0, 1, 2, 3, 6):  # top row and left column of the 3x3 window are outside the grid
        c = cell(env, o, k)
        assert c[outside] == 1 and c[:25].sum() == 0 and c.sum() == 1
    centre = cell(env, o, 4)
    assert centre[0] == 1 and centre[env.predator_index] == 1 and centre[env.prey_index] == 0
    right = cell(env, o, 5)
    assert right[1] == 1 and right[env.predator_index] == 1 and right[env.prey_index] == 1
    below = cell(env, o, 7)
    assert below[5] == 1 and below.sum() == 1  # cell (1, 0) has index 1 * 5 + 0
    assert cell(env, o, 8)[6] == 1
    # index dim^2 is never set
    assert not obs[0].reshape(-1, env.vocab)[:, 25].any()


def test_moves_clamp_at_walls():
    env = make_predator_prey(dim=4, n_predators=4, vision=0)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[0, 0], [0, 3], [3, 3], [3, 0]]], prey_pos=[[1, 1]])
    env.step(np.array([[0, 1, 2, 3]]))  # up, right, down, left: all into walls
    assert env.predator_pos[0].tolist() == [[0, 0], [0, 3], [3, 3], [3, 0]]
    env.step(np.array([[2, 3, 0, 4]]))  # down, left, up, stay
    assert env.predator_pos[0].tolist() == [[1, 0], [0, 2], [2, 3], [3, 0]]


def test_arrived_predator_stays_and_is_not_penalised():
    env = make_predator_prey(dim=5, n_predators=2, vision=1)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[2, 1], [4, 4]]], prey_pos=[[2, 2]])
    _, rew, term, trunc, _ = env.step(np.array([[1, 4]]))  # predator 0 moves right onto the prey
    np.testing.assert_allclose(rew, [[0.0, -0.05]], atol=1e-7)
    assert env.reached[0].tolist() == [True, False] and not term[0] and not trunc[0]
    _, rew, _, _, _ = env.step(np.array([[3, 0]]))  # it tries to leave: ignored
    assert env.predator_pos[0, 0].tolist() == [2, 2]
    assert env.predator_pos[0, 1].tolist() == [3, 4]
    np.testing.assert_allclose(rew, [[0.0, -0.05]], atol=1e-7)


def test_episode_ends_when_all_have_arrived():
    env = make_predator_prey(dim=5, n_predators=3, vision=1)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[2, 2], [2, 2], [1, 2]]], prey_pos=[[2, 2]], reached=[[True, True, False]], t=[6])
    obs, rew, term, trunc, info = env.step(np.array([[0, 0, 2]]))
    assert term[0] and not trunc[0] and info["episode_done"][0] and info["episode_success"][0]
    assert info["episode_length"][0] == 7
    np.testing.assert_allclose(rew, [[0.0, 0.0, 0.0]])
    # the finished episode's last observation has all three predators on the prey
    centre = cell(env, info["final_obs"][0, 0], 4)
    assert centre[env.predator_index] == 3 and centre[env.prey_index] == 1
    # the batch row has been reset in the same step
    assert env.t[0] == 0 and not env.reached.any()
    assert not np.array_equal(obs, info["final_obs"])
    starts = np.concatenate([env.predator_pos[0], env.prey_pos[0][None]])
    assert len({tuple(p) for p in starts}) == 4  # distinct start cells


def test_truncation_at_max_steps():
    env = make_predator_prey(dim=10, n_predators=2, max_steps=3)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[0, 0], [0, 1]]], prey_pos=[[9, 9]])
    for step in range(3):
        _, rew, term, trunc, info = env.step(np.array([[4, 4]]))
    assert trunc[0] and not term[0] and not info["episode_success"][0]
    assert info["episode_length"][0] == 3
    np.testing.assert_allclose(info["episode_return"][0], 3 * 2 * -0.05, rtol=1e-6)


def test_info_reached_is_taken_before_the_row_resets():
    """A capture in the last step of a truncated episode shows in ``info["reached"]`` although
    the row has already been reset (what Fig. 4's first-capture split reads)."""
    env = make_predator_prey(dim=5, n_predators=2, max_steps=3)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[2, 1], [4, 4]]], prey_pos=[[2, 2]], t=[2])
    _, _, term, trunc, info = env.step(np.array([[1, 4]]))  # predator 0 steps onto the prey
    assert trunc[0] and not term[0] and not info["episode_success"][0]
    assert info["reached"][0].tolist() == [True, False] and not env.reached.any()
    _, _, _, _, info = env.step(np.array([[4, 4]]))
    assert info["reached"].tolist() == env.reached.tolist()  # mid-episode: the env's own state


@pytest.mark.parametrize("mode,expected", [("cooperative", [0.1, 0.1, -0.05]), ("competitive", [0.025, 0.025, -0.05])])
def test_cooperative_and_competitive_rewards(mode, expected):
    env = make_predator_prey(dim=5, n_predators=3, mode=mode)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[2, 1], [2, 3], [0, 0]]], prey_pos=[[2, 2]])
    _, rew, _, _, _ = env.step(np.array([[1, 3, 4]]))
    np.testing.assert_allclose(rew[0], expected, rtol=1e-6)


def test_start_cells_are_distinct_across_a_batch():
    env = make_predator_prey(num_envs=64, seed=3, dim=3, n_predators=8)  # 9 entities on 9 cells
    env.reset()
    cells = np.concatenate([env.predator_pos, env.prey_pos[:, None]], axis=1)  # [B, 9, 2]
    flat = np.sort(cells[..., 0] * 3 + cells[..., 1], axis=1)
    assert (flat == np.arange(9)).all()
    assert len({tuple(r) for r in env.prey_pos.tolist()}) > 1  # rows differ


def test_bad_config_and_actions():
    with pytest.raises(ValueError, match="unknown PredatorPreyConfig"):
        make_predator_prey(grid=10)
    with pytest.raises(ValueError, match="mode"):
        make_predator_prey(mode="friendly")
    with pytest.raises(ValueError, match="n_predators"):
        make_predator_prey(dim=2, n_predators=4)
    with pytest.raises(ValueError, match="unknown environment"):
        make("predator_prey_7")
    env = make_predator_prey(num_envs=2)
    env.reset(seed=0)
    for bad in (np.zeros((2, 4), int), np.zeros((2, 5), np.float64), np.full((2, 5), 5), np.full((2, 5), -1)):
        with pytest.raises(ValueError, match="actions"):
            env.step(bad)


@pytest.mark.parametrize("mode,use_table,vision", [
    ("mixed", True, 1), ("mixed", False, 1), ("cooperative", True, 1), ("competitive", False, 1),
    ("mixed", True, 0), ("mixed", False, 2),
])
def test_matches_the_loop_reference(mode, use_table, vision):
    """Same state and actions -> the same step as the plain per-agent loop implementation, for
    both ways of building observations (table gather on small grids, scatter on large ones)."""
    B = 6
    env = make_predator_prey(num_envs=B, seed=1, dim=6, n_predators=3, vision=vision, max_steps=15, mode=mode)
    assert env.use_table
    env.use_table = use_table
    ref = LoopBatch([LoopPredatorPrey(env.config) for _ in range(B)])
    obs, _ = env.reset()
    ref.reset()

    def sync():
        state = env.get_state()
        for b, e in enumerate(ref.envs):
            e.set_state(state["predator_pos"][b], state["prey_pos"][b], state["reached"][b], state["t"][b])

    sync()
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(60):
        actions = rng.integers(0, 5, size=(B, 3))
        obs, rew, term, trunc, info = env.step(actions)
        r_obs, r_rew, r_term, r_trunc, r_info = ref.step(actions)
        np.testing.assert_array_equal(info["final_obs"], r_info["final_obs"])
        np.testing.assert_allclose(rew, r_rew, rtol=1e-6)
        np.testing.assert_array_equal(term, r_term)
        np.testing.assert_array_equal(trunc, r_trunc)
        for key in ("episode_done", "episode_success", "episode_length"):
            np.testing.assert_array_equal(info[key], r_info[key])
        episodes += int(info["episode_done"].sum())
        sync()  # the two draw different start cells after a reset
        done = info["episode_done"]
        np.testing.assert_array_equal(obs[~done], r_obs[~done])
    assert episodes > 0


def test_render_text_and_rgb():
    env = make_predator_prey(dim=5, n_predators=2)
    env.reset(seed=0)
    env.set_state(predator_pos=[[[0, 0], [2, 2]]], prey_pos=[[2, 2]])
    text = env.render("ansi")
    assert text.splitlines()[0].split()[0] == "X" and "XP" in text.splitlines()[2]
    img = env.render("rgb_array")
    assert img.shape == (80, 80, 3) and img.dtype == np.uint8
    with pytest.raises(ValueError, match="mode"):
        env.render("human")


def test_config_is_frozen():
    cfg = PredatorPreyConfig()
    with pytest.raises(Exception):
        cfg.dim = 3


def _coordinates_from_one_hot(env, obs):
    """The ``observation="coordinates"`` form, decoded from one-hot observations [B, N, D]."""
    dim, K = env.config.dim, env.window ** 2
    cells = obs.reshape(*obs.shape[:2], K, env.vocab)
    own = cells[:, :, K // 2, : dim * dim].argmax(-1)  # the centre cell is the predator's own
    own_rc = np.stack(np.divmod(own, dim), axis=-1) / (dim - 1)
    return np.concatenate([own_rc, cells[..., env.outside_index], cells[..., env.prey_index],
                           cells[..., env.predator_index]], axis=-1).astype(np.float32)


@pytest.mark.parametrize("vision", [0, 1, 2])
def test_coordinates_observation_holds_what_the_one_hot_form_holds(vision):
    """Same seed and actions: the same trajectory, and at every step (the final observations of
    finished episodes included) the coordinates form is the one-hot form decoded."""
    kw = dict(num_envs=5, seed=3, dim=5, n_predators=3, vision=vision, max_steps=12)
    one_hot, coords = make_predator_prey(**kw), make_predator_prey(observation="coordinates", **kw)
    K = (2 * vision + 1) ** 2
    assert coords.obs_dim == 2 + 3 * K
    a, _ = one_hot.reset()
    b, _ = coords.reset()
    np.testing.assert_allclose(b, _coordinates_from_one_hot(one_hot, a))
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(40):
        actions = rng.integers(0, 5, size=(5, 3))
        a, ra, ta, ua, ia = one_hot.step(actions)
        b, rb, tb, ub, ib = coords.step(actions)
        assert b.dtype == np.float32 and b.shape == (5, 3, 2 + 3 * K)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(ua, ub)
        np.testing.assert_allclose(b, _coordinates_from_one_hot(one_hot, a))
        np.testing.assert_allclose(ib["final_obs"], _coordinates_from_one_hot(one_hot, ia["final_obs"]))
        finished += int(ib["episode_done"].sum())
    assert finished > 0
    with pytest.raises(ValueError, match="observation: expected one of"):
        make_predator_prey(observation="pixels")
