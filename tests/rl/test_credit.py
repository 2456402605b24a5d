"""Credit per agent, not per slot: returns, advantages, bootstraps and recurrent state stop where a
new agent takes a slot (``info["arrived"]``), for every algorithm, in training and evaluation."""
import numpy as np
import pytest
import torch

from magicgnn.envs import make as make_env
from magicgnn.envs.base import MultiAgentVectorEnv, check_actions
from magicgnn.rl import losses as L
from magicgnn.rl.config import TrainConfig
from magicgnn.rl.evaluate import evaluate
from magicgnn.rl.rollout import Collector, replay
from magicgnn.rl.trainer import Trainer

from .fakes import TinyPolicy

T_EP = 6  # steps per episode of the handover env


class HandoverEnv(MultiAgentVectorEnv):
    """Two slots, episodes of 6 steps, a scripted handover in slot 0 of environment 0.

    Slot 0 of env 0: agent A acts at steps 0-2 (reward -1 at 0 and 1) and leaves in step 2,
    where agent B takes the slot (``arrived``); the step's reward there is B's entry reward -5.
    B acts at steps 3-5 with reward -10 each. Slot 1, and both slots of env 1: one agent all
    episode, reward +1 per step. Per-agent Monte-Carlo returns (gamma 1): A -2, -1, 0;
    B -30, -20, -10; the others 6, 5, ..., 1.
    """

    name = "handover"
    num_agents, obs_dim, num_actions = 2, 3, 2

    def __init__(self, num_envs=2):
        self.num_envs = num_envs
        self.t = 0

    def _obs(self):
        o = np.zeros((self.num_envs, 2, 3), np.float32)
        o[..., 0] = self.t / T_EP
        o[..., 1] = np.arange(2) + 1.0
        o[0, 0, 2] = 1.0 if self.t >= 3 else 0.0  # agent B sees a flag
        return o

    def reset(self, seed=None):
        self.t = 0
        return self._obs(), {"alive": np.ones((self.num_envs, 2), bool)}

    def step(self, actions):
        check_actions(actions, self.num_envs, 2, 2)
        t = self.t
        rew = np.ones((self.num_envs, 2), np.float32)
        rew[0, 0] = {0: -1.0, 1: -1.0, 2: -5.0}.get(t, -10.0)
        arrived = np.zeros((self.num_envs, 2), bool)
        arrived[0, 0] = t == 2
        self.t += 1
        done = np.full(self.num_envs, self.t >= T_EP)
        alive = np.ones((self.num_envs, 2), bool)
        info = {"alive": alive, "arrived": arrived & ~done[:, None], "final_obs": self._obs(),
                "final_alive": alive.copy(), "episode_done": done.copy(),
                "episode_success": done.copy(), "episode_length": np.where(done, self.t, 0),
                "episode_return": np.where(done, 0.0, 0.0).astype(np.float32)}
        if done.any():
            self.t = 0
        return self._obs(), rew, np.zeros_like(done), done, info


def hand_rewards():
    """Own reward per (t, env, slot) and the agent segments, written out by hand."""
    own = np.ones((T_EP, 2, 2))
    own[:, 0, 0] = [-1, -1, 0, -10, -10, -10]  # A's leaving step earns nothing; B's entry -5 goes to no one
    segments = {(0, 0): [(0, 3), (3, 6)]}  # env 0, slot 0: A then B
    return own, segments


def hand_returns(gamma, lam=1.0):
    """Discounted (GAE with zero values: (gamma * lam)-discounted) sums of each agent's own rewards."""
    own, segments = hand_rewards()
    out = np.zeros_like(own)
    for b in range(2):
        for i in range(2):
            for start, stop in segments.get((b, i), [(0, T_EP)]):
                running = 0.0
                for t in range(stop - 1, start - 1, -1):
                    running = own[t, b, i] + gamma * lam * running
                    out[t, b, i] = running
    return out


def zero_value_policy(seed=0):
    torch.manual_seed(seed)
    pol = TinyPolicy(3, 2)
    with torch.no_grad():  # V == 0 everywhere: GAE's advantages are then discounted own rewards
        pol.v.weight.zero_()
        pol.v.bias.zero_()
    return pol


def trainer_for(algo, **overrides):
    cfg = TrainConfig.for_algo(algo, num_envs=2, rollout_steps=T_EP, tbptt=T_EP, **overrides)
    return Trainer(HandoverEnv(2), zero_value_policy(), cfg)


def collect(trainer, grad):
    trainer.collector.reset(seed=0)
    return trainer.collector.collect(T_EP, trainer.cfg.tbptt, grad=grad)


def test_paper_returns_are_each_agents_own_rewards():
    tr = trainer_for("paper")
    batch = collect(tr, grad=True)
    assert batch.arrived[2, 0, 0] and int(batch.arrived.sum()) == 1
    _, returns = tr._advantages(batch)
    expected = hand_returns(gamma=1.0)
    np.testing.assert_allclose(returns.numpy(), expected, atol=1e-6)
    # the per-slot returns of the leak (cut at episode ends only) are off by B's whole return
    leaky = L.discounted_returns(batch.rewards, batch.dones, torch.zeros(2, 2), 1.0)
    assert float((leaky - returns).abs().max()) == pytest.approx(35.0)


@pytest.mark.parametrize("algo", ["a2c", "ppo"])
def test_gae_advantages_stop_at_the_handover(algo):
    tr = trainer_for(algo)
    batch = collect(tr, grad=algo != "ppo")
    adv, returns = tr._advantages(batch)
    expected = hand_returns(gamma=tr.cfg.gamma, lam=tr.cfg.gae_lambda)
    np.testing.assert_allclose(returns.numpy(), expected, atol=1e-5)  # A + V with V = 0
    np.testing.assert_allclose(adv.numpy(), L.masked_normalize(torch.as_tensor(expected, dtype=torch.float32),
                                                               batch.alive).numpy(), atol=1e-5)


def test_bootstrap_is_cut_at_an_arrival_in_the_last_step():
    rewards = torch.tensor([[[1.0]], [[2.0]]])  # [T=2, B=1, N=1]
    dones = torch.zeros(2, 1, dtype=torch.bool)
    arrived = torch.tensor([[[False]], [[True]]])
    next_value = torch.tensor([[100.0]])  # V of the *new* agent: never the old one's
    R = L.discounted_returns(rewards, dones, next_value, 1.0, arrived=arrived)
    assert R.flatten().tolist() == [1.0, 0.0]
    A = L.gae_advantages(rewards, torch.zeros(2, 1, 1), dones, torch.ones(2, 1, 1, dtype=torch.bool),
                         next_value, torch.ones(1, 1, dtype=torch.bool), 1.0, 1.0, arrived=arrived)
    assert A.flatten().tolist() == [1.0, 0.0]


class RecordingPolicy(TinyPolicy):
    """TinyPolicy that keeps a copy of the recurrent state it was given at each call."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen = []

    def forward(self, obs, state, alive=None, aux_actions=None):
        self.seen.append(state[0].detach().clone())
        return super().forward(obs, state, alive, aux_actions)


def test_new_agent_starts_from_the_initial_state_in_collect_replay_and_eval():
    torch.manual_seed(0)
    pol = RecordingPolicy(3, 2)
    col = Collector(HandoverEnv(2), pol, action_seed=0)
    col.reset(seed=0)
    batch = col.collect(T_EP, tbptt=T_EP, grad=False)
    init = pol.initial_state(2, 2)[0]
    s3 = pol.seen[3]  # the state B acts with first
    assert torch.equal(s3[0, 0], init[0, 0])  # restarted, only there:
    assert torch.all(s3[0, 1] != 0) and torch.all(s3[1] != 0)
    # PPO's replay restarts the same slots, so it reproduces the collected log-probabilities
    pol.seen.clear()
    lp, _, _, _ = replay(pol, batch, tbptt=T_EP)
    assert torch.equal(pol.seen[3][0, 0], init[0, 0])
    torch.testing.assert_close(lp, batch.log_prob, rtol=0, atol=1e-6)
    # evaluation, too
    pol.seen.clear()
    evaluate(pol, HandoverEnv(2), episodes=2, seed=0)
    assert torch.equal(pol.seen[3][0, 0], init[0, 0]) and torch.all(pol.seen[3][0, 1] != 0)


def test_an_env_without_arrived_is_refused_with_a_clear_error():
    class Old(HandoverEnv):
        def step(self, actions):
            out = super().step(actions)
            del out[-1]["arrived"]
            return out

    col = Collector(Old(2), TinyPolicy(3, 2), action_seed=0)
    col.reset(seed=0)
    with pytest.raises(ValueError, match="arrived"):
        col.collect(2, tbptt=2)


def per_car_returns(batch, next_value):
    """Independent oracle: walk each slot through time, split it into cars at ``arrived`` and
    episode ends, and sum each car's own rewards (gamma 1); a car still driving at the batch end
    adds the bootstrap value."""
    rew, done, arr, alive = (batch.rewards.numpy(), batch.dones.numpy(), batch.arrived.numpy(),
                             batch.alive.numpy())
    T, B, N = rew.shape
    out = np.zeros_like(rew)
    for b in range(B):
        for i in range(N):
            running = float(next_value[b, i])
            for t in range(T - 1, -1, -1):
                if done[t, b] or arr[t, b, i]:
                    running = 0.0  # the agent that acted at t stopped here
                own = 0.0 if arr[t, b, i] else rew[t, b, i]
                running = own + running
                out[t, b, i] = running if alive[t, b, i] else out[t, b, i]
    return out


def test_traffic_junction_returns_match_the_per_car_oracle_with_forced_handovers():
    """Real TJ easy, slots full and cars driving out every step: many same-step handovers."""
    B = 16
    env = make_env("traffic_junction_easy", num_envs=B, seed=0, p_arrive=1.0)
    torch.manual_seed(0)
    pol = TinyPolicy(env.obs_dim, env.num_actions)
    cfg = TrainConfig(num_envs=B, rollout_steps=20)
    tr = Trainer(env, pol, cfg)
    tr.collector.reset(seed=0)
    worst_leak = 0.0
    for _ in range(3):
        batch = tr.collector.collect(20, tbptt=10, grad=False)
        handovers = int((batch.arrived & batch.alive).sum())  # alive before and after: a new car
        assert handovers > 20
        _, returns = tr._advantages(batch)
        next_value = (batch.next_value * batch.next_alive).numpy()
        oracle = per_car_returns(batch, next_value)
        alive = batch.alive.numpy()
        np.testing.assert_allclose(returns.numpy()[alive], oracle[alive], rtol=1e-5, atol=1e-4)
        leaky = L.discounted_returns(batch.rewards, batch.dones, batch.next_value * batch.next_alive, 1.0)
        worst_leak = max(worst_leak, float(np.abs(leaky.numpy() - oracle)[alive].max()))
    assert worst_leak > 5.0  # the check would have caught the leak (a -10 collision at least)
    env.close()
