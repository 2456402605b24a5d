"""Communication policies over one interface (``magicgnn.policies.base``) and their registry.

``make(name, obs_dim, num_actions, **options)`` builds a registered policy; ``register(name)``
adds your own (see docs/extending.md).
"""
from __future__ import annotations

import importlib
from typing import Callable, Dict

from .base import CommPolicy, PolicyOutput

_BUILTIN = {
    "magic": "magic",
    "commnet": "commnet",
    "ic3net": "ic3net",
    "tarmac_ic3net": "tarmac_ic3net",
    "gacomm": "gacomm",
    "no_comm": "no_comm",
}
_REGISTRY: Dict[str, Callable[..., CommPolicy]] = {}


def register(name: str):
    """Class decorator: ``@register("my_policy")`` makes ``make("my_policy", ...)`` build it."""

    def deco(cls):
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"policy name {name!r} is already registered to {_REGISTRY[name]}")
        _REGISTRY[name] = cls
        return cls

    return deco


def _load_builtins() -> None:
    for module in _BUILTIN.values():
        importlib.import_module(f"{__name__}.{module}")


def available() -> list[str]:
    _load_builtins()
    return sorted(_REGISTRY)


def make(name: str, obs_dim: int, num_actions: int, **options) -> CommPolicy:
    """Build policy ``name``; unknown names or options raise ``ValueError``."""
    if name not in _REGISTRY:
        if name in _BUILTIN:
            importlib.import_module(f"{__name__}.{_BUILTIN[name]}")
        else:
            _load_builtins()
    if name not in _REGISTRY:
        raise ValueError(f"unknown policy {name!r}; expected one of {available()}")
    try:
        return _REGISTRY[name](obs_dim, num_actions, **options)
    except TypeError as err:  # an unknown keyword: say which policy rejected it
        raise ValueError(f"policy {name!r}: {err}") from err


__all__ = ["CommPolicy", "PolicyOutput", "make", "register", "available"]
