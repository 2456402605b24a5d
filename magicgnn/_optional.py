"""Optional dependencies: one line that names the install step when one is missing.

The core install (``pip install magicgnn``) covers training, evaluation and every built-in
simulator but the highway junction's highway-env physics; the rest comes in extras
(``pyproject.toml``). Code that needs an extra calls :func:`require` first, so that a missing
package gives :class:`MissingExtra`, an ``ImportError`` whose message is one sentence the
command line prints as it is (exit code 2), instead of a traceback ending in
``No module named ...``.

Standard library only: the simulators (``magicgnn.envs``, numpy only) use it too.
"""
from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType
from typing import Optional

#: extra -> the command that installs it (what the messages print)
INSTALL = {
    "viz": "pip install 'magicgnn[viz]'",
    "highway": "pip install 'magicgnn[highway]'",
    "benchmarl": "pip install 'magicgnn[benchmarl]'",
    "vmas": "pip install 'magicgnn[vmas]'",
    "pettingzoo-sisl": "pip install 'magicgnn[pettingzoo-sisl]'",
    # not an extra: MPE2 needs pygame-ce, which overwrites highway-env's pygame (docs/extending.md)
    "mpe2": "pip install mpe2, in a venv of its own (docs/extending.md)",
    # not an extra: gfootball builds a C++ engine (docs/envs/soccer.md)
    "gfootball": ("bash scripts/install_gfootball.sh with the venv active (SDL2/Boost, gym==0.25.2, "
                  "then gfootball's C++ build; docs/envs/soccer.md), or use the numpy stand-in "
                  "soccer_3v2"),
}


class MissingExtra(ImportError):
    """An optional package is not installed; the message says what needs it and how to add it."""


def message(what: str, package: str, extra: str) -> str:
    """``"WHAT needs PACKAGE, which is not installed: INSTALL"``, one line."""
    return f"{what} needs {package!r}, which is not installed: {INSTALL[extra]}"


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import and return ``module``; if it (or its top-level package) is missing, raise
    :class:`MissingExtra` naming ``what`` needs it and the install step of ``extra``.

    A module that is installed but fails inside (a missing dependency of its own, a bug)
    raises as it does: that traceback is the one to read."""
    if extra not in INSTALL:
        raise ValueError(f"extra: expected one of {sorted(INSTALL)}, got {extra!r}")
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if not _is_missing(err, module):
            raise
        raise MissingExtra(message(what, (err.name or module).split(".")[0], extra)) from err


def require_all(modules, extra: str, what: str, as_script: bool = False) -> None:
    """:func:`require` each of ``modules`` (a module's optional imports, at its top). With
    ``as_script`` (the module run as ``python -m``), a missing one prints its line on stderr
    and exits with status 2, as the command line does, instead of raising."""
    try:
        for module in modules:
            require(module, extra, what)
    except MissingExtra as err:
        if not as_script:
            raise
        import sys

        print(f"{what}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


def available(module: str) -> bool:
    """Whether ``module`` can be imported (found, and not blocked by a ``None`` in
    ``sys.modules``), without importing it."""
    import sys

    top = module.split(".")[0]
    if sys.modules.get(top, False) is None or sys.modules.get(module, False) is None:
        return False
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _is_missing(err: ModuleNotFoundError, module: str) -> bool:
    name: Optional[str] = err.name
    return bool(name) and (module == name or module.startswith(name + "."))
