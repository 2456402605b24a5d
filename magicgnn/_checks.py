"""Argument checks for plain values (sizes, counts, switches), the one place they are written.

Every layer, policy, trainer setting and simulator checks its sizes here, so that ``4``, a
numpy integer such as ``np.int64(4)`` and ``True`` are treated alike everywhere: the first two
are accepted (and returned as ``int``), a bool never counts as a number, and a float such as
``4.0`` is refused. Each check raises ``ValueError`` naming the argument, what was expected and
what it got, in one of two wordings:

* :data:`EXPECTED`, ``"NAME: expected WHAT, got VALUE"``, the wording of the policies, the
  trainer's settings and the simulators (the default);
* :data:`MUST_BE`, ``"NAME must be WHAT, got VALUE"``, the wording of the layers
  (``magicgnn.nn``) and their TorchRL module, whose other messages read that way.

Why here, a module of the standard library only, and not in ``magicgnn.nn._validation`` (which
holds the tensor checks: masks, shapes, features): the simulators (``magicgnn.envs``) import no
torch and no learning code, and ``magicgnn.nn`` imports nothing from ``magicgnn.envs``
(``tests/test_layering.py``), so the one module both sides use must sit below both and load
nothing (``import magicgnn`` itself loads no subpackage).
"""
from __future__ import annotations

import numbers
from typing import Any, Optional

#: ``"NAME: expected WHAT, got VALUE"`` (policies, trainer settings, simulators)
EXPECTED = "{name}: expected {what}, got {value!r}"
#: ``"NAME must be WHAT, got VALUE"`` (layers)
MUST_BE = "{name} must be {what}, got {value!r}"


def is_positive_int(value: Any) -> bool:
    """Whether ``value`` is a whole number >= 1: an ``int`` or a numpy integer, not a bool."""
    return (not isinstance(value, bool) and isinstance(value, numbers.Integral)
            and value >= 1)


def positive_int(name: str, value: Any, *, optional: bool = False,
                 message: str = EXPECTED) -> Optional[int]:
    """``value`` as an ``int`` if it is a positive whole number (:func:`is_positive_int`), else
    ``ValueError`` (``message`` names ``name``). With ``optional``, ``None`` is accepted too and
    returned as it is."""
    if optional and value is None:
        return None
    if not is_positive_int(value):
        what = "None or a positive int" if optional else "a positive int"
        raise ValueError(message.format(name=name, what=what, value=value))
    return int(value)


def check_bool(name: str, value: Any, *, message: str = EXPECTED) -> bool:
    """``value`` if it is ``True`` or ``False`` (not ``0`` / ``1``, not ``None``), else
    ``ValueError``: a switch given as a number or a string is a mistake to report."""
    if not isinstance(value, bool):
        raise ValueError(message.format(name=name, what="a bool", value=value))
    return value
