"""Simulators for multi-agent communication (numpy only; no torch, no magicgnn learning code).

``make(name, num_envs=B, seed=s, **overrides)`` returns a batched environment (see
``magicgnn.envs.base`` for the contract); ``make_parallel(name, **overrides)`` a PettingZoo
``ParallelEnv`` over the same implementation. ``PRESETS`` lists the names.
"""
from __future__ import annotations

import importlib
from typing import Any

from .base import MultiAgentVectorEnv, check_actions, check_count, check_seed, configure

# preset name -> (module, factory function, fixed overrides). The factory is called as
# factory(num_envs=..., seed=..., **overrides) and imported lazily, so that an optional
# dependency (highway-env, gfootball) is needed only by the env that uses it.
_REGISTRY: dict[str, tuple[str, str, dict[str, Any]]] = {
    "predator_prey_5": ("predator_prey", "make_predator_prey", dict(dim=10, n_predators=5, vision=1, max_steps=40)),
    "predator_prey_10": ("predator_prey", "make_predator_prey", dict(dim=20, n_predators=10, vision=1, max_steps=80)),
    "predator_prey": ("predator_prey", "make_predator_prey", {}),
    "traffic_junction_easy": ("traffic_junction", "make_traffic_junction", dict(difficulty="easy")),
    "traffic_junction_medium": ("traffic_junction", "make_traffic_junction", dict(difficulty="medium")),
    "traffic_junction_hard": ("traffic_junction", "make_traffic_junction", dict(difficulty="hard")),
    "highway_junction": ("highway_junction", "make_highway_junction", {}),
    "soccer_3v2": ("soccer", "make_soccer", {}),
    "grf_3v2": ("grf_adapter", "make_grf", {}),
}

PRESETS = tuple(_REGISTRY)


def _factory(name: str):
    if name not in _REGISTRY:
        raise ValueError(f"unknown environment {name!r}; expected one of {sorted(_REGISTRY)}")
    module, func, fixed = _REGISTRY[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), func), fixed


def make(name: str, num_envs: int = 1, seed: int | None = None, **overrides) -> MultiAgentVectorEnv:
    """Build the batched environment ``name`` with ``num_envs`` copies; ``overrides`` replace
    fields of the preset's config (an unknown field raises ``ValueError``)."""
    num_envs, seed = check_count("num_envs", num_envs), check_seed(seed)
    factory, fixed = _factory(name)
    return factory(num_envs=num_envs, seed=seed, **{**fixed, **overrides})


def make_parallel(name: str, seed: int | None = None, **overrides):
    """A PettingZoo ``ParallelEnv`` of one environment ``name`` (same implementation)."""
    from .parallel import ParallelEnvAdapter

    return ParallelEnvAdapter(make(name, num_envs=1, seed=seed, **overrides))


__all__ = ["make", "make_parallel", "PRESETS", "MultiAgentVectorEnv", "configure", "check_actions"]
