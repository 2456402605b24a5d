"""magicgnn.integrations.benchmarl: MagicConfig as a BenchMARL model (MAPPO / IPPO on VMAS)."""
import csv
import glob
import os

import pytest

pytest.importorskip("benchmarl")
pytest.importorskip("vmas")
torch = pytest.importorskip("torch")

from benchmarl.algorithms import IppoConfig, MappoConfig  # noqa: E402
from benchmarl.environments import VmasTask  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models import model_config_registry  # noqa: E402
from torchrl.data import Composite, Unbounded  # noqa: E402

from magicgnn.integrations import benchmarl as magic_bm  # noqa: E402
from magicgnn.integrations.benchmarl import MagicConfig, MagicGraphLogger, MagicModel  # noqa: E402

N = 4  # agents of BenchMARL's vmas/balance


def small(config: MagicConfig, recurrent=False) -> MagicConfig:
    config.hidden_size, config.recurrent = 16, recurrent
    config.scheduler_encoder_heads = 2
    return config


def experiment(tmp_path, algorithm, actor, critic, share=True, iters=1, callbacks=()):
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = iters, None
    cfg.on_policy_collected_frames_per_batch = 16
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 8
    cfg.evaluation, cfg.render, cfg.create_json = False, False, False
    cfg.loggers = ["csv"]
    cfg.checkpoint_interval = 0
    cfg.share_policy_params = share
    cfg.save_folder = str(tmp_path)
    task = VmasTask.BALANCE.get_from_yaml()
    task.config["max_steps"] = 5  # episodes end inside the 8 steps of a batch
    algorithm.share_param_critic = share
    return Experiment(task=task, algorithm_config=algorithm, model_config=actor,
                      critic_model_config=critic, seed=0, config=cfg, callbacks=list(callbacks))


def test_yaml_is_shipped_with_the_paper_defaults():
    assert os.path.isfile(magic_bm.YAML_PATH)
    assert magic_bm.YAML_PATH.startswith(os.path.dirname(magic_bm.__file__))
    c = MagicConfig.get_from_yaml()
    assert (c.hidden_size, c.rounds, c.gat_hidden_size, tuple(c.heads), tuple(c.graphs),
            c.directed, c.recurrent) == (128, 2, 32, (4, 1), ("learned", "learned"), True, False)
    assert model_config_registry["magic"] is MagicConfig  # what BenchMARL's hydra loader reads


def test_hydra_selects_the_model_by_name():
    """What ``python -m magicgnn.integrations.benchmarl ... model=layers/magic`` composes."""
    import benchmarl
    from benchmarl.hydra_config import load_model_config_from_hydra
    from hydra import compose, initialize_config_dir

    conf = os.path.join(os.path.dirname(benchmarl.__file__), "conf")
    with initialize_config_dir(config_dir=conf, version_base=None):
        cfg = compose(config_name="config", overrides=[
            "algorithm=mappo", "task=vmas/balance", "model=layers/magic",
            "model@critic_model=layers/magic", "model.hidden_size=64",
            f"hydra.searchpath=[file://{magic_bm.CONF_DIR}]"])
    actor = load_model_config_from_hydra(cfg.model)
    assert isinstance(actor, MagicConfig) and actor.hidden_size == 64
    assert load_model_config_from_hydra(cfg.critic_model) == MagicConfig.get_from_yaml()


def test_hydra_flags_go_anywhere_on_the_command_line(tmp_path):
    """hydra's overrides are one positional list: our search path joins them, its flags (here
    ``--cfg job`` in the middle, ``-m``) keep their values, wherever the user put them."""
    sp = "hydra.searchpath=[x]"
    assert magic_bm.hydra_argv(["a=1", "--cfg", "job", "b=2", "-m", "--info", "c=3"], sp) == [
        "a=1", "b=2", "c=3", sp, "--cfg", "job", "-m", "--info"]
    assert magic_bm.hydra_argv(["--info", "plugins", "-cn=config", "a=1"], sp) == [
        "a=1", sp, "--info", "plugins", "-cn=config"]
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "magicgnn.integrations.benchmarl", "algorithm=mappo",
                        "task=vmas/balance", "--cfg", "job", "model=layers/magic",
                        "model.hidden_size=64"], capture_output=True, text=True, cwd=tmp_path,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "hidden_size: 64" in r.stdout and "scheduler_encoder" in r.stdout  # MAGIC's config


def test_mappo_two_iterations_on_balance_log_the_graph(tmp_path):
    logger = MagicGraphLogger()
    exp = experiment(tmp_path, MappoConfig.get_from_yaml(), small(MagicConfig.get_from_yaml()),
                     small(MagicConfig.get_from_yaml()), iters=2, callbacks=[logger])
    actor = exp.group_policies["agents"]
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    exp.run()
    assert exp.n_iters_performed == 2 and exp.total_frames == 32
    changed = [k for k, v in actor.state_dict().items() if not torch.equal(v, before[k])]
    assert any("schedulers" in k for k in changed)  # the scheduler was trained
    density = logger.last
    assert set(density) == {f"collection/agents/comm_graph_density_round{l}" for l in (0, 1)}
    assert all(0.0 <= d <= 1.0 for d in density.values())
    # and it reached the experiment's CSV logger
    files = glob.glob(str(tmp_path / "**" / "*comm_graph_density_round0*"), recursive=True)
    assert files, os.listdir(tmp_path)
    with open(files[0]) as f:
        assert len(list(csv.reader(f))) == 2  # one row per iteration


def test_a_budgeted_actor_logs_and_keeps_lambda(tmp_path):
    logger = MagicGraphLogger()
    actor = small(MagicConfig.get_from_yaml())
    actor.target_density, actor.comm_cost_lr = 0.1, 1.0
    exp = experiment(tmp_path, MappoConfig.get_from_yaml(), actor,
                     small(MagicConfig.get_from_yaml()), iters=2, callbacks=[logger])
    exp.run()
    nets = [m.net for m in exp.group_policies["agents"].modules() if isinstance(m, MagicModel)]
    assert nets and all(n.budget.active for n in nets)
    lam = logger.last_train["train/agents/comm_lambda"]
    assert lam > 1e-3  # the density (~0.5) was above the target: lambda grew
    assert 0 < logger.last_train["train/agents/comm_edge_prob"] < 1
    assert "train/agents/critic_comm_lambda" not in logger.last_train  # the critic has none
    # the buffer is in the actor's state dict, which BenchMARL checkpoints
    state = exp.group_policies["agents"].state_dict()
    assert any(k.endswith("comm_lambda") and float(v) == pytest.approx(lam) for k, v in state.items())


@pytest.mark.parametrize("algo,share,recurrent", [
    ("mappo", False, True),   # centralised critic, own parameters per agent, LSTM actor
    ("ippo", True, True),     # decentralised critic
    ("ippo", False, False),
])
def test_actor_and_critic_with_sharing_on_and_off(tmp_path, algo, share, recurrent):
    algorithm = (MappoConfig if algo == "mappo" else IppoConfig).get_from_yaml()
    exp = experiment(tmp_path, algorithm, small(MagicConfig.get_from_yaml(), recurrent),
                     small(MagicConfig.get_from_yaml(), recurrent), share=share)
    exp.run()
    assert exp.n_iters_performed == 1
    critics = [m for m in exp.losses["agents"].critic_network.modules() if isinstance(m, MagicModel)]
    assert len(critics) == 1
    assert critics[0].centralised == (algo == "mappo") and critics[0].share_params == share
    assert critics[0].graph_key == ("agents", "critic_comm_graph")


def spec(shape):
    return Composite({"agents": Composite({"observation": Unbounded(shape=shape)}, shape=(N,))})


def build(input_spec, input_has_agent_dim=True, centralised=False, share=True):
    out = Composite({"agents": Composite({"logits": Unbounded(shape=(N, 3))}, shape=(N,))})
    return MagicConfig(hidden_size=8).get_model(
        input_spec=input_spec, output_spec=out, agent_group="agents",
        input_has_agent_dim=input_has_agent_dim, n_agents=N, centralised=centralised,
        share_params=share, device="cpu", action_spec=Composite())


def test_unsupported_inputs_are_one_line_errors():
    state = Composite({"state": Unbounded(shape=(10,))})
    with pytest.raises(ValueError, match="no agent dimension.*critic_model_config"):
        build(state, input_has_agent_dim=False, centralised=True)
    with pytest.raises(ValueError, match="must have shape \\[n_agents=4, features\\].*CNN"):
        build(spec((N, 8, 8, 3)))  # images
    model = build(spec((N, 6)))
    assert isinstance(model, MagicModel) and model.graph_key == ("agents", "comm_graph")


@pytest.mark.parametrize("recurrent", [False, True])
def test_the_loss_pass_replays_the_collection_noise(recurrent):
    """PPO's new policy equals the collection's before any update: same graphs, same output."""
    from tensordict import TensorDict

    torch.manual_seed(0)
    config = MagicConfig(hidden_size=8, recurrent=recurrent)
    model = config.get_model(
        input_spec=spec((N, 6)),
        output_spec=Composite({"agents": Composite({"logits": Unbounded(shape=(N, 3))}, shape=(N,))}),
        agent_group="agents", input_has_agent_dim=True, n_agents=N, centralised=False,
        share_params=True, device="cpu", action_spec=Composite())
    B, T = 16, 3
    steps = []
    h = c = torch.zeros(B, N, 8)
    with torch.no_grad():  # collection: one step at a time, the state carried
        for t in range(T):
            td = TensorDict({"agents": TensorDict({"observation": torch.randn(B, N, 6)}, [B, N]),
                             "is_init": torch.full((B, 1), t == 0)}, [B])
            if recurrent:
                td["agents", "_magic_h_0"], td["agents", "_magic_c_0"] = h, c
            td = model(td)
            if recurrent:
                h, c = td["next", "agents", "_magic_h_0"], td["next", "agents", "_magic_c_0"]
            steps.append(td.exclude(("agents", "_magic_h_0"), ("agents", "_magic_c_0"), "next"))
    batch = torch.stack(steps, dim=1)  # [B, T], as BenchMARL's buffer stores it (no "_" keys)
    assert batch["agents", "magic_noise"].shape == (B, T, N, 2, N, 2)
    replayed = model(batch.exclude(("agents", "logits"), ("agents", "comm_graph")))
    assert torch.equal(replayed["agents", "comm_graph"], batch["agents", "comm_graph"])
    assert torch.allclose(replayed["agents", "logits"], batch["agents", "logits"], atol=1e-6)
    fresh = model(batch.exclude(("agents", "logits"), ("agents", "comm_graph"), ("agents", "magic_noise")))
    assert not torch.equal(fresh["agents", "comm_graph"], batch["agents", "comm_graph"])


def pos_spec(features=6):
    return Composite({"agents": Composite({"observation": Unbounded(shape=(N, features)),
                                           "pos": Unbounded(shape=(N, 2))}, shape=(N,))})


def topology_model(**fields):
    out = Composite({"agents": Composite({"logits": Unbounded(shape=(N, 3))}, shape=(N,))})
    return MagicConfig(hidden_size=8, scheduler_encoder_heads=2, **fields).get_model(
        input_spec=pos_spec(), output_spec=out, agent_group="agents", input_has_agent_dim=True,
        n_agents=N, centralised=False, share_params=True, device="cpu", action_spec=Composite())


def test_topology_from_pos_keeps_the_graphs_within_the_radius():
    """BenchMARL's GnnConfig fields: ``from_pos`` builds the graph from ``position_key`` at
    every step; no edge leaves the radius, and an agent outside everyone's range changes no
    other agent's output (the schedulers' encoder included)."""
    from tensordict import TensorDict

    torch.manual_seed(0)
    model = topology_model(topology="from_pos", edge_radius=1.0, position_key="pos",
                           exclude_pos_from_node_features=True)
    assert model.net.in_features == 6  # the positions are not node features
    B = 8
    pos = torch.rand(B, N, 2) * 2
    pos[:, N - 1] = 50.0  # the last agent is out of everyone's range
    obs = torch.randn(B, N, 6)

    def run(o):
        td = TensorDict({"agents": TensorDict({"observation": o, "pos": pos}, [B, N])}, [B])
        torch.manual_seed(1)
        return model(td)

    td = run(obs)
    g = td["agents", "comm_graph"]  # [B, N(i), L, N(j)]
    far = torch.cdist(pos, pos) > 1.0  # [B, i, j]
    assert torch.all(g.transpose(1, 2)[far.unsqueeze(1).expand(B, 2, N, N)] == 0)
    moved = obs.clone()
    moved[:, N - 1] += 5.0
    diff = (run(moved)["agents", "logits"] - td["agents", "logits"]).abs().amax(-1)  # [B, N]
    assert torch.all(diff[:, : N - 1] < 1e-6) and torch.all(diff[:, N - 1] > 1e-6)
    # the same model with topology "full" hears the far agent
    torch.manual_seed(0)
    full = topology_model(position_key="pos", exclude_pos_from_node_features=True)
    full.load_state_dict(model.state_dict())
    a = full(TensorDict({"agents": TensorDict({"observation": obs, "pos": pos}, [B, N])}, [B]))
    b = full(TensorDict({"agents": TensorDict({"observation": moved, "pos": pos}, [B, N])}, [B]))
    assert (a["agents", "logits"][:, : N - 1] - b["agents", "logits"][:, : N - 1]).abs().max() > 1e-6


def test_topology_empty_and_positions_as_features():
    from tensordict import TensorDict

    model = topology_model(topology="empty", position_key="pos")
    assert model.net.in_features == 8  # observation and positions
    td = TensorDict({"agents": TensorDict({"observation": torch.randn(3, N, 6),
                                           "pos": torch.randn(3, N, 2)}, [3, N])}, [3])
    g = model(td)["agents", "comm_graph"]
    off = ~torch.eye(N, dtype=torch.bool).unsqueeze(1).expand(N, 2, N)
    assert torch.all(g[:, off] == 0)


@pytest.mark.parametrize("fields,match", [
    (dict(topology="ring"), "topology must be one of"),
    (dict(topology="from_pos", edge_radius=1.0), "needs position_key"),
    (dict(topology="from_pos", position_key="pos"), "needs edge_radius > 0"),
    (dict(topology="from_pos", edge_radius=1.0, position_key="where"), "none of the model's input keys"),
    (dict(exclude_pos_from_node_features=True), "needs position_key"),
])
def test_bad_topology_fields(fields, match):
    with pytest.raises(ValueError, match=match):
        topology_model(**fields)
