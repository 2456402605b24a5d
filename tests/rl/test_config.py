import dataclasses

import pytest

from magicgnn.rl.config import ALGORITHMS, TrainConfig, field_docs, from_dict
from magicgnn.runs import presets


def test_defaults_are_the_papers():
    c = TrainConfig()
    assert (c.algo, c.gamma, c.gae_lambda, c.lr, c.rmsprop_alpha, c.eps, c.tbptt) == (
        "paper", 1.0, None, 1e-3, 0.97, 1e-6, 10)
    assert c.optimizer == "rmsprop" and c.max_grad_norm is None and c.entropy_coef == 0.0
    assert c.loss_normalizer == "env_steps" and c.steps_per_update == 8000


def test_every_field_has_a_docstring():
    docs = field_docs()
    assert set(docs) == {f.name for f in dataclasses.fields(TrainConfig)}
    assert all(len(d) > 10 for d in docs.values())


@pytest.mark.parametrize("bad", [dict(algo="sac"), dict(gamma=1.5), dict(num_envs=0),
                                 dict(rollout_steps=2.5), dict(loss_normalizer="mean"),
                                 dict(max_grad_norm=-1.0), dict(gae_lambda=2.0)])
def test_bad_values_name_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        TrainConfig(**bad)


def test_unknown_field_is_rejected():
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        from_dict({"learning_rate": 1e-3})


def test_algorithms_only_override_known_fields_and_num_updates_rounds_up():
    for name in ALGORITHMS:
        assert TrainConfig.for_algo(name).algo == name
    assert TrainConfig.for_algo("ppo", lr=1e-4).lr == 1e-4
    assert TrainConfig(num_envs=10, rollout_steps=10, total_steps=101).num_updates == 2


def test_presets_reproduce_the_published_settings():
    paper = {"pp5", "pp10", "tj_easy", "tj_medium", "tj_hard", "soccer", "table4"}
    mappo = {"pp5_mappo", "pp10_mappo", "tj_easy_mappo", "tj_medium_mappo", "table4_mappo"}
    assert set(presets.available()) == paper | mappo | {"highway_junction"}
    pp5, pp10 = presets.get("pp5").config(), presets.get("pp10").config()
    assert pp5.value_coef == 0.015 and pp5.lr == 1e-3 and pp5.total_steps == 40_000_000
    assert pp10.lr == 3e-4 and pp10.total_steps == 80_000_000
    assert presets.get("pp10").policy_options["scheduler_encoder_heads"] == 4
    for name in ("tj_easy", "tj_medium", "tj_hard"):
        p = presets.get(name)
        assert p.policy_options["graphs"] == ["complete", "complete"]
    assert [presets.get(n).config().total_steps for n in ("tj_easy", "tj_medium", "tj_hard")] == [
        120_000_000, 160_000_000, 240_000_000]
    for name in paper:
        c = presets.get(name).config()
        assert c.algo == "paper" and c.steps_per_update == 8000 and c.gamma == 1.0
    for name in mappo:  # the paper run's env and model, MAPPO's algorithm and collection
        p, base = presets.get(name), presets.get(name[: -len("_mappo")])
        assert (p.env, p.env_options, p.policy_options) == (base.env, base.env_options,
                                                            base.policy_options)
        c = p.config()
        assert c.algo == "mappo" and c.value_norm and c.steps_per_update == 64 * 20
    assert presets.get("table4").env_options == dict(dim=5, n_predators=3, vision=0, max_steps=20)
    assert presets.get("table4").policy_options["rounds"] == 1
    with pytest.raises(ValueError, match="unknown preset"):
        presets.get("pp7")


def test_preset_env_names_are_registered():
    from magicgnn import envs

    for name in presets.available():
        assert presets.get(name).env in envs.PRESETS


def test_preset_with_another_algo_takes_that_algos_hyperparameters():
    """Regression: ``--preset pp5 --algo a2c`` used to keep the paper's gamma, lr and value_coef
    (a silent hybrid with a critic 33 times weaker than a2c's)."""
    from magicgnn.runs import presets
    from magicgnn.rl.config import ALGORITHMS

    p = presets.get("pp5")
    cfg = p.config(algo="a2c")
    for key, value in ALGORITHMS["a2c"].items():
        assert getattr(cfg, key) == value, key
    assert cfg.num_envs == p.train["num_envs"] and cfg.total_steps == p.train["total_steps"]
    # the preset's own algorithm keeps its values, and explicit overrides still win
    assert p.config().value_coef == 0.015 and p.config().algo == "paper"
    assert p.config(algo="a2c", lr=1e-2).lr == 1e-2



def test_exploration_floor_decays_linearly_and_is_validated():
    c = TrainConfig(min_action_prob=0.2, min_action_prob_decay_steps=1000)
    assert c.min_action_prob_at(0) == 0.2 and abs(c.min_action_prob_at(500) - 0.1) < 1e-12
    assert c.min_action_prob_at(5000) == 0.0
    assert TrainConfig(min_action_prob=0.2).min_action_prob_at(10**9) == 0.2
    with pytest.raises(ValueError, match="min_action_prob"):
        TrainConfig(min_action_prob=0.5)
    with pytest.raises(ValueError, match="min_action_prob_decay_steps"):
        TrainConfig(min_action_prob=0.1, min_action_prob_decay_steps=0)


def test_entropy_coef_decays_linearly_to_zero():
    c = TrainConfig(entropy_coef=0.01, entropy_coef_decay_steps=1000)
    assert c.entropy_coef_at(0) == 0.01 and abs(c.entropy_coef_at(250) - 0.0075) < 1e-12
    assert c.entropy_coef_at(1000) == 0.0 and c.entropy_coef_at(10**6) == 0.0
    assert TrainConfig(entropy_coef=0.01).entropy_coef_at(10**9) == 0.01
    with pytest.raises(ValueError, match="entropy_coef_decay_steps"):
        TrainConfig(entropy_coef=0.01, entropy_coef_decay_steps=-5)


def test_lr_decays_linearly_to_zero():
    c = TrainConfig(lr=1e-3, lr_decay_steps=1000)
    assert c.lr_at(0) == 1e-3 and abs(c.lr_at(600) - 4e-4) < 1e-15 and c.lr_at(2000) == 0.0
    assert TrainConfig(lr=1e-3).lr_at(10**9) == 1e-3
    with pytest.raises(ValueError, match="lr_decay_steps"):
        TrainConfig(lr_decay_steps=0)


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_a_negative_or_non_int_seed_is_named(seed):
    with pytest.raises(ValueError, match="seed: expected an int >= 0"):
        TrainConfig(seed=seed)
