"""Deprecated names: what moved out of :mod:`magicgnn.rl` (to :mod:`magicgnn.runs`, or the
examples' private helpers) still answers at its old path for one release, with a
``DeprecationWarning`` naming the new one (CHANGELOG.md lists them).

Why a module ``__getattr__`` and not an import: the old path must not load the new package
until someone asks for an old name, so ``magicgnn.rl`` keeps depending on nothing above it.
"""
from __future__ import annotations

import importlib
import warnings
from typing import Callable, Mapping


def deprecated_getattr(module: str, moved: Mapping[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` for ``module``: each old name in ``moved`` maps to
    ``"new.module:NEW_NAME"``; reading it warns and returns the new object."""

    def __getattr__(name: str):
        if name not in moved:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        where, _, new = moved[name].partition(":")
        warnings.warn(f"{module}.{name} is deprecated and goes in the next release; use "
                      f"{where}.{new}", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(where), new)

    return __getattr__


def same_names(where: str, names) -> dict:
    """``moved`` for names kept as they were in their new module ``where``."""
    return {n: f"{where}:{n}" for n in names}
