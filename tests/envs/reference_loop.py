"""Straightforward one-environment-at-a-time implementations of Predator-Prey and Traffic
Junction, written the way the original code is (Python loops over agents and environments).

They are the test oracle of the batched envs (``tests/envs``: same state and actions give the
same observations and rewards) and the baseline of ``benchmarks/bench_envs.py``. They are not
meant for training; their step semantics follow ``predator_prey.py`` and ``traffic_junction.py``
(the random draws differ, except where a test passes the batched env's draws in).

``LoopBatch(envs)`` steps a list of them in a Python loop and returns the batched contract's
tuple (with same-step autoreset), so both forms do the same work per step.
"""
from __future__ import annotations

import random

import numpy as np

from magicgnn.envs.predator_prey import PredatorPreyConfig
from magicgnn.envs.traffic_junction import TrafficJunctionConfig, build_routes

_MOVES = [(-1, 0), (0, 1), (1, 0), (0, -1), (0, 0)]


class LoopPredatorPrey:
    """One Predator-Prey game with per-agent Python loops (state: lists of ``[row, col]``)."""

    def __init__(self, config: PredatorPreyConfig, seed: int | None = None):
        if config.observation != "one_hot":
            raise ValueError(f"observation: the reference builds 'one_hot' only, got {config.observation!r}")
        self.cfg = config
        dim, v = config.dim, config.vision
        self.n = config.n_predators
        self.vocab = dim * dim + 4
        self.w = 2 * v + 1
        side = dim + 2 * v
        self.base = np.zeros((side, side, self.vocab), dtype=np.float32)
        for r in range(side):
            for c in range(side):
                if v <= r < v + dim and v <= c < v + dim:
                    self.base[r, c, (r - v) * dim + (c - v)] = 1.0
                else:
                    self.base[r, c, dim * dim + 1] = 1.0
        self.rng = random.Random(seed)

    def reset(self):
        dim = self.cfg.dim
        cells = self.rng.sample(range(dim * dim), self.n + 1)
        self.pred = [[c // dim, c % dim] for c in cells[: self.n]]
        self.prey = [cells[self.n] // dim, cells[self.n] % dim]
        self.reached = [False] * self.n
        self.t = 0
        self.ret = 0.0
        return self.observe()

    def set_state(self, predator_pos, prey_pos, reached, t):
        self.pred = [list(map(int, p)) for p in predator_pos]
        self.prey = list(map(int, prey_pos))
        self.reached = [bool(x) for x in reached]
        self.t = int(t)
        self.ret = 0.0

    def observe(self):
        v, dim = self.cfg.vision, self.cfg.dim
        grid = self.base.copy()
        for r, c in self.pred:
            grid[r + v, c + v, dim * dim + 3] += 1
        grid[self.prey[0] + v, self.prey[1] + v, dim * dim + 2] += 1
        return np.stack([grid[r:r + self.w, c:c + self.w].ravel() for r, c in self.pred])

    def step(self, actions):
        cfg = self.cfg
        for i, a in enumerate(actions):
            if self.reached[i]:
                continue
            dr, dc = _MOVES[int(a)]
            self.pred[i][0] = min(max(self.pred[i][0] + dr, 0), cfg.dim - 1)
            self.pred[i][1] = min(max(self.pred[i][1] + dc, 0), cfg.dim - 1)
        on = [p == self.prey for p in self.pred]
        n_on = sum(on)
        rewards = []
        for i in range(self.n):
            if not on[i]:
                rewards.append(cfg.time_penalty)
            elif cfg.mode == "mixed":
                rewards.append(0.0)
            elif cfg.mode == "cooperative":
                rewards.append(cfg.prey_reward * n_on)
            else:
                rewards.append(cfg.prey_reward / n_on)
            if on[i]:
                self.reached[i] = True
        self.t += 1
        self.ret += sum(np.float32(r) for r in rewards)
        terminated = all(self.reached)
        truncated = not terminated and self.t >= cfg.max_steps
        alive = [True] * self.n
        return self.observe(), np.array(rewards, np.float32), terminated, truncated, terminated, alive


class LoopTrafficJunction:
    """One Traffic Junction game with per-car Python loops.

    ``step(actions, u_arrive=None, u_route=None)``: the uniforms of the arrival draws may be
    given (one per arrival point) so that a test can replay the batched env's draws."""

    def __init__(self, config: TrafficJunctionConfig, seed: int | None = None):
        self.cfg = config
        dim, v = config.dim, config.vision
        self.routes, self.arrival_routes, road = build_routes(config.difficulty, dim)
        self.n = config.max_cars
        n_loc = {"easy": 2 * dim - 1, "medium": 4 * dim + 1, "hard": 8 * dim + 1}[config.difficulty]
        self.vocab = n_loc + 2
        self.car_class = n_loc + 1
        self.w = 2 * v + 1
        side = dim + 2 * v
        self.base = np.zeros((side, side, self.vocab), dtype=np.float32)
        k = 0
        for r in range(side):
            for c in range(side):
                if v <= r < v + dim and v <= c < v + dim and road[r - v, c - v]:
                    self.base[r, c, k] = 1.0
                    k += 1
                else:
                    self.base[r, c, n_loc] = 1.0
        self.rng = random.Random(seed)

    def reset(self):
        n = self.n
        self.alive = [False] * n
        self.route = [0] * n
        self.pos = [0] * n
        self.wait = [0] * n
        self.last = [0] * n
        self.t = 0
        self.failed = False
        self.ret = 0.0
        return self.observe()

    def set_state(self, alive, route, route_pos, wait, last_act, t, failed):
        self.alive = [bool(x) for x in alive]
        self.route = [int(x) for x in route]
        self.pos = [int(x) for x in route_pos]
        self.wait = [int(x) for x in wait]
        self.last = [int(x) for x in last_act]
        self.t, self.failed, self.ret = int(t), bool(failed), 0.0

    def cell(self, i):
        return tuple(self.routes[self.route[i]][self.pos[i]])

    def observe(self):
        v = self.cfg.vision
        grid = self.base.copy()
        for i in range(self.n):
            if self.alive[i]:
                r, c = self.cell(i)
                grid[r + v, c + v, self.car_class] += 1
        obs = np.zeros((self.n, 2 + self.w * self.w * self.vocab), dtype=np.float32)
        for i in range(self.n):
            if self.alive[i]:
                r, c = self.cell(i)
                obs[i, 0] = self.last[i]
                obs[i, 1] = self.route[i] / max(len(self.routes) - 1, 1)
                obs[i, 2:] = grid[r:r + self.w, c:c + self.w].ravel()
        return obs

    def step(self, actions, u_arrive=None, u_route=None):
        cfg = self.cfg
        self.arrived = [False] * self.n  # slots a car entered in this step
        for i, a in enumerate(actions):
            if not self.alive[i]:
                continue
            self.wait[i] += 1
            self.last[i] = int(a)
            if a == 0:
                if self.pos[i] + 1 == len(self.routes[self.route[i]]):
                    self.alive[i] = False
                    self.wait[i] = 0
                else:
                    self.pos[i] += 1
        for p, ids in enumerate(self.arrival_routes):
            if sum(self.alive) >= self.n:
                break
            ua = self.rng.random() if u_arrive is None else u_arrive[p]
            ur = self.rng.random() if u_route is None else u_route[p]
            if ua < cfg.p_arrive:
                i = self.alive.index(False)
                self.alive[i] = True
                self.arrived[i] = True
                self.route[i] = ids[min(int(ur * len(ids)), len(ids) - 1)]
                self.pos[i], self.wait[i], self.last[i] = 0, 0, 0
        rewards = np.zeros(self.n, dtype=np.float32)
        cells = [self.cell(i) if self.alive[i] else None for i in range(self.n)]
        for i in range(self.n):
            if self.alive[i]:
                rewards[i] = cfg.time_penalty * self.wait[i]
                if any(j != i and cells[j] == cells[i] for j in range(self.n)):
                    rewards[i] += cfg.collision_penalty
                    self.failed = True
        self.t += 1
        self.ret += float(rewards.sum())
        truncated = self.t >= cfg.max_steps
        return self.observe(), rewards, False, truncated, truncated and not self.failed, list(self.alive)


class LoopBatch:
    """Step a list of one-game envs in a Python loop, with same-step autoreset, returning
    ``(obs [B, N, D], rewards [B, N], terminated [B], truncated [B], info)`` as the batched
    contract does."""

    def __init__(self, envs):
        self.envs = list(envs)

    def reset(self):
        return np.stack([e.reset() for e in self.envs])

    def step(self, actions, **per_env_kwargs):
        obs, rews, terms, truncs, finals, success, length, ret, alive, arrived = [], [], [], [], [], [], [], [], [], []
        for b, env in enumerate(self.envs):
            kwargs = {k: v[b] for k, v in per_env_kwargs.items()}
            o, r, te, tr, ok, al = env.step(actions[b], **kwargs)
            finals.append(o)
            done = te or tr
            success.append(ok if done else False)
            length.append(env.t if done else 0)
            ret.append(env.ret if done else 0.0)
            new = list(getattr(env, "arrived", [False] * len(al)))  # Predator-Prey: none
            if done:
                o = env.reset()
                al = [bool(x) for x in getattr(env, "alive", al)]
                new = [False] * len(al)  # a new episode, marked by the done flags
            arrived.append(new)
            obs.append(o)
            rews.append(r)
            terms.append(te)
            truncs.append(tr)
            alive.append(al)
        obs = np.stack(obs)
        info = {
            # like the batched envs: no separate final_obs array when no episode finished
            "final_obs": np.stack(finals) if any(te or tr for te, tr in zip(terms, truncs)) else obs,
            "alive": np.array(alive, dtype=bool),
            "arrived": np.array(arrived, dtype=bool),
            "episode_done": np.array(terms) | np.array(truncs),
            "episode_success": np.array(success, dtype=bool),
            "episode_length": np.array(length, dtype=np.int64),
            "episode_return": np.array(ret, dtype=np.float32),
        }
        return obs, np.stack(rews), np.array(terms), np.array(truncs), info
