"""Simulators for multi-agent communication (numpy only; no torch, no magicgnn learning code).

``make(name, num_envs=B, seed=s, **overrides)`` returns a batched environment (see
``magicgnn.envs.base`` for the contract); ``make_parallel(name, **overrides)`` a PettingZoo
``ParallelEnv`` over the same implementation. ``PRESETS`` lists the names.

Environments of other libraries: ``from_pettingzoo(env_fn, num_envs)`` wraps any PettingZoo
``ParallelEnv`` (``pettingzoo_adapter.py``), and ``from_vmas(scenario, num_envs)`` a VMAS scenario
(torch tensors: it lives in ``magicgnn.integrations.vmas``, imported on first call, so that this
package stays numpy-only). By name: ``make("pettingzoo:MODULE", **options)`` and
``make("vmas:SCENARIO", **options)``, which is what the command line's ``train`` / ``eval`` /
``--resume`` call.
"""
from __future__ import annotations

import importlib
from typing import Any

from .base import MultiAgentVectorEnv, check_actions, check_count, check_seed, configure
from .pettingzoo_adapter import from_pettingzoo, make_pettingzoo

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

#: the names of the built-in environments (:func:`make` accepts them)
PRESETS = tuple(_REGISTRY)

# name -> factory(num_envs=..., seed=..., **options): batched environments of the user's own,
# added by register() (for example in a module given to the command line's --import)
_USER: dict[str, Any] = {}


def register(name: str, factory) -> None:
    """Make ``make(name, num_envs=B, seed=s, **options)`` call ``factory(num_envs=B, seed=s,
    **options)``, which must return a :class:`MultiAgentVectorEnv`.

    Put the call in a module and give it to the command line as ``--import MODULE`` (or
    ``path/to/file.py``): ``train``, ``eval`` and ``--resume`` then find the environment by
    name, and ``run.json`` records the import (``eval`` of that run folder imports it again
    only with ``--trust-imports`` or the same ``--import``). Registering a name again with the
    same factory is a no-op; a built-in name or one taken by another factory raises."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"name: expected a non-empty str without ':', got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory: expected a callable (num_envs=..., seed=..., **options) -> "
                         f"MultiAgentVectorEnv, got {factory!r}")
    if name in _REGISTRY:
        raise ValueError(f"name: {name!r} is a built-in environment; choose another name")
    if _USER.get(name, factory) is not factory:
        raise ValueError(f"name: {name!r} is already registered to {_USER[name]!r}")
    _USER[name] = factory


def available() -> list[str]:
    """Every environment name :func:`make` accepts now (built-in and registered), sorted."""
    return sorted((*_REGISTRY, *_USER))


def from_vmas(scenario, num_envs: int, seed: int | None = None, device="cpu", **scenario_kwargs):
    """A VMAS scenario with discrete actions as a batched env whose observations and rewards are
    torch tensors on ``device`` (``magicgnn.integrations.vmas.from_vmas``; needs ``torch`` and
    ``pip install 'magicgnn[vmas]'``)."""
    from ..integrations.vmas import from_vmas as build  # lazy: the one torch path out of envs/

    return build(scenario, num_envs, seed=seed, device=device, **scenario_kwargs)


def _make_vmas(scenario: str, num_envs: int = 1, seed: int | None = None, **options):
    from ..integrations.vmas import make_vmas  # lazy, as in from_vmas

    return make_vmas(scenario, num_envs=num_envs, seed=seed, **options)


# "PREFIX:TARGET" names: environments of other libraries, built by the adapter of the prefix
_PREFIXES = {"pettingzoo": make_pettingzoo, "vmas": _make_vmas}


def _factory(name: str):
    if name in _USER:
        return _USER[name], {}
    if name not in _REGISTRY:
        raise ValueError(f"unknown environment {name!r}; expected one of {available()}, "
                         f"pettingzoo:MODULE, vmas:SCENARIO, or a name given to "
                         f"magicgnn.envs.register() in a module you --import")
    module, func, fixed = _REGISTRY[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), func), fixed


def make(name: str, num_envs: int = 1, seed: int | None = None, **overrides) -> MultiAgentVectorEnv:
    """Build the batched environment ``name`` with ``num_envs`` copies; ``overrides`` replace
    fields of the preset's config (an unknown field raises ``ValueError``). ``name`` may also be
    ``"pettingzoo:MODULE"`` (``overrides``: ``MODULE.parallel_env``'s options and
    ``max_agents``) or ``"vmas:SCENARIO"`` (the scenario's options and ``device``,
    ``max_steps``, ``output``, ``success``)."""
    num_envs, seed = check_count("num_envs", num_envs), check_seed(seed)
    prefix, colon, target = name.partition(":") if isinstance(name, str) else ("", "", "")
    if colon and prefix in _PREFIXES:  # pettingzoo:MODULE, vmas:SCENARIO
        return _PREFIXES[prefix](target, num_envs=num_envs, seed=seed, **overrides)
    factory, fixed = _factory(name)
    return factory(num_envs=num_envs, seed=seed, **{**fixed, **overrides})


def make_parallel(name: str, seed: int | None = None, **overrides):
    """A PettingZoo ``ParallelEnv`` of one environment ``name`` (same implementation)."""
    from .parallel import ParallelEnvAdapter

    return ParallelEnvAdapter(make(name, num_envs=1, seed=seed, **overrides))


__all__ = ["make", "make_parallel", "register", "available", "PRESETS", "MultiAgentVectorEnv", "configure", "check_actions",
           "from_pettingzoo", "from_vmas"]
