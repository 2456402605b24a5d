"""Speed of ``highway_junction`` against highway-env's own ``intersection-v0``, and what the
speed settings change in the dynamics.

Usage::

    python -m benchmarks.bench_highway_junction            # about 2 minutes on one core
    python -m benchmarks.bench_highway_junction --seconds 1 --repeats 3 --skip-dynamics

Table 1 (speed): env steps per second (median of ``--repeats`` runs of ``--seconds`` each),
car-steps per second (cars present x steps), simulated seconds per second, mean cars present.
Random actions everywhere. Every row is measured in the same process, one after another, on one
core (torch and BLAS at one thread), in this process's CPU time (``time.process_time``), so
other jobs on a shared machine slow the wall clock but not the figures. The rows ``physics=...``
compare the library's vectorised step (``physics=vectorized``) with highway-env's car objects
stepped one by one (``physics=highway_env``: the tests' reference,
``tests/envs/highway_reference.py``) at the same B and settings, and the ratio of their medians
is printed (with the per-repeat ratios).

Table 2 (dynamics, on the reference's car objects): one car alone, gas all the way, sampled
every 0.2 s. For each physics rate:
largest position error against the 15 Hz run at the same instants, largest distance from the
lane centre, time until it leaves; and the stopping distance when braking from 9 m/s.
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")


class StockRunner:
    """highway-env's own env (``gym.make(env_id)``), random actions."""

    def __init__(self, env_id: str, **config):
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers the ids)

        gym.logger.min_level = gym.logger.ERROR  # intersection-v0 is "out of date": we want v0
        self.env = gym.make(env_id, config=config or None)
        self.env.reset(seed=0)
        self.cars = self.env.unwrapped.config["controlled_vehicles"]
        self.sim_per_step = 1.0 / self.env.unwrapped.config["policy_frequency"]  # [s]

    def run(self, seconds: float) -> tuple[float, float]:
        """Return (env steps/s, mean cars present) over ``seconds`` of CPU time."""
        steps, start = 0, time.process_time()
        while time.process_time() - start < seconds:
            _, _, term, trunc, _ = self.env.step(self.env.action_space.sample())
            steps += 1
            if np.any(term) or np.any(trunc):
                self.env.reset()
        return steps / (time.process_time() - start), float(self.cars)


class OursRunner:
    """``highway_junction`` with config ``overrides``, B = ``num_envs``, random actions; with
    ``reference=True`` the tests' per-object reference, which also takes its two speed-ups
    (``fast_collision_check``, ``fast_lane_lookup``) in ``overrides``."""

    def __init__(self, num_envs: int = 1, reference: bool = False, **overrides):
        from magicgnn.envs import make

        if reference:
            from tests.envs.highway_reference import make_reference

            self.env = make_reference(num_envs=num_envs, seed=0, **overrides)
        else:
            self.env = make("highway_junction", num_envs=num_envs, seed=0, **overrides)
        _, self.info = self.env.reset()
        self.rng = np.random.default_rng(0)
        self.sim_per_step = 1.0 / self.env.config.policy_frequency  # [s]

    def run(self, seconds: float) -> tuple[float, float]:
        env = self.env
        steps, alive, start = 0, 0, time.process_time()
        while time.process_time() - start < seconds:
            alive += int(self.info["alive"].sum())
            a = self.rng.integers(0, env.num_actions, (env.num_envs, env.num_agents))
            _, _, _, _, self.info = env.step(a)
            steps += env.num_envs
        return steps / (time.process_time() - start), alive / steps


def speed_table(seconds: float, repeats: int) -> None:
    stock_timing = dict(simulation_frequency=15, policy_frequency=1)
    obj = dict(reference=True)
    no_levers = dict(fast_collision_check=False, fast_lane_lookup=False, **obj)
    rows = [
        ("intersection-v0 defaults (1 car + IDM traffic, 15/1 Hz)",
         lambda: StockRunner("intersection-v0")),
        ("intersection-multi-agent-v0, 4 cars (15/1 Hz)",
         lambda: StockRunner("intersection-multi-agent-v0", controlled_vehicles=4)),
        ("physics=highway_env n_max=10, 15/1 Hz, speed-ups off",
         lambda: OursRunner(**stock_timing, **no_levers)),
        ("physics=highway_env n_max=10, 15/1 Hz, speed-ups on",
         lambda: OursRunner(**stock_timing, **obj)),
        ("physics=highway_env n_max=10, 10/2 Hz (B=1)",
         lambda: OursRunner(**obj)),
        ("physics=vectorized n_max=10, 10/2 Hz (B=1)",
         lambda: OursRunner()),
        ("physics=highway_env n_max=10, 10/2 Hz, B=64",
         lambda: OursRunner(num_envs=64, **obj)),
        ("physics=vectorized n_max=10, 10/2 Hz, B=64 (defaults)",
         lambda: OursRunner(num_envs=64)),
        ("physics=vectorized n_max=10, 10/2 Hz, B=16",
         lambda: OursRunner(num_envs=16)),
        ("physics=vectorized n_max=10, 10/2 Hz, B=256",
         lambda: OursRunner(num_envs=256)),
        ("physics=vectorized n_max=20, p_arrive=0.3, B=64",
         lambda: OursRunner(num_envs=64, n_max=20, p_arrive=0.3)),
    ]
    runners = [make() for _, make in rows]
    samples = [[] for _ in rows]
    # Interleaved repeats: a change of machine load hits every row alike.
    for _ in range(repeats):
        for runner, out in zip(runners, samples):
            out.append(runner.run(seconds))
    print(f"\nTable 1: speed (median of {repeats} interleaved x {seconds:g} s, random actions)")
    print(f"{'configuration':<56} {'steps/s':>8} {'car-steps/s':>12} {'sim s/s':>8} {'cars':>5}")
    results = []
    for (name, _), runner, out in zip(rows, runners, samples):
        rate = statistics.median(r for r, _ in out)
        cars = statistics.mean(c for _, c in out)
        results.append((rate, rate * cars))
        print(f"{name:<56} {rate:8.1f} {rate * cars:12.1f} {rate * runner.sim_per_step:8.1f} "
              f"{cars:5.1f}")
    for fast, slow, what in ((7, 6, "B=64"), (5, 4, "B=1")):
        per_repeat = ", ".join(f"{o[0] / b[0]:.1f}" for o, b in zip(samples[fast], samples[slow]))
        print(f"physics=vectorized / physics=highway_env at {what}: "
              f"{results[fast][0] / results[slow][0]:.1f}x env steps/s (per-repeat {per_repeat})")
    per_repeat = ", ".join(f"{o[0] / b[0]:.1f}" for o, b in zip(samples[7], samples[0]))
    print(f"defaults (vectorized, B=64) / intersection-v0 defaults: "
          f"{results[7][0] / results[0][0]:.1f}x env steps/s (per-repeat {per_repeat}), "
          f"{results[7][1] / results[0][1]:.1f}x car-steps/s")


SPAWN_POSITION = np.array([2.0, 30.0 + 11.0])  # [m] arm 0, 30 m before the junction


def drive_alone(sim_hz: int, route: int, action: int, speed: float = 9.0):
    """Positions and lateral offsets of one car every 0.2 s until it leaves (or 60 samples, 12 s)."""
    from tests.envs.highway_reference import make_reference

    env = make_reference(seed=0, n_max=1, p_arrive=0.0, max_steps=400,
                         simulation_frequency=sim_hz, policy_frequency=5)
    env.reset()
    env.place_car(0, arm=0, route=route, distance=30.0, speed=speed)
    positions, lateral, exit_time = [], [], None
    for k in range(1, 61):
        car = env.vehicles[0][0]
        env.step(np.full((1, 1), action))
        if not env.alive[0, 0]:
            exit_time = k * 0.2
            break
        positions.append(car.position.copy())
        lateral.append(abs(car.lane.local_coordinates(car.position)[1]))
    return np.array(positions), np.array(lateral), exit_time


def dynamics_table() -> None:
    print("\nTable 2: dynamics vs physics rate (one car, decisions sampled every 0.2 s)")
    print(f"{'physics':>8} {'route':>8} {'max |pos - 15 Hz| [m]':>22} {'max |lateral| [m]':>18} "
          f"{'exit [s]':>8} {'stop dist [m]':>13}")
    for route, name in enumerate(("left", "straight", "right")):
        ref, _, _ = drive_alone(15, route, 0)
        for hz in (15, 10, 5):
            pos, lat, exit_t = drive_alone(hz, route, 0)
            n = min(len(pos), len(ref))
            err = np.linalg.norm(pos[:n] - ref[:n], axis=1).max()
            stop, _, _ = drive_alone(hz, route, 1)  # brake from 9 m/s at the spawn point
            stop_dist = np.linalg.norm(stop[-1] - SPAWN_POSITION)
            print(f"{hz:>6}Hz {name:>8} {err:22.3f} {lat.max():18.3f} "
                  f"{exit_t if exit_t else float('nan'):8.1f} {stop_dist:13.2f}")


def main() -> None:
    import torch

    from benchmarks._timing import pin_to_core

    torch.set_num_threads(1)
    print(f"one core ({pin_to_core()}), CPU time of this process")
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per repeat [s]")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-dynamics", action="store_true")
    args = parser.parse_args()
    speed_table(args.seconds, args.repeats)
    if not args.skip_dynamics:
        dynamics_table()


if __name__ == "__main__":
    main()
