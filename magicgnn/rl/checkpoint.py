"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

:func:`save_checkpoint` writes to a temporary file in the same folder, flushes and fsyncs it,
then ``os.replace``-s it over the target (atomic on POSIX) and fsyncs the folder, so a kill at any
moment leaves either the previous checkpoint or the new one, never a torn file.

Only tensors and plain Python values (dict, list, tuple, str, int, float, bool, None) are stored,
so the safe loader can read them; numpy arrays (RNG states, env states) are converted by
:func:`to_safe` / :func:`from_safe`.
"""
from __future__ import annotations

import os
import random
from typing import Any

import numpy as np
import torch

_ND = "__ndarray__"


def to_safe(obj: Any) -> Any:
    """Recursively replace numpy arrays / scalars by tensors / Python scalars (tagged)."""
    if isinstance(obj, np.ndarray):
        dtype = str(obj.dtype)
        # torch has no uint32/uint64 kernels everywhere: store those widened (values fit)
        arr = obj.astype(np.int64) if obj.dtype in (np.uint32, np.uint16) else obj
        return {_ND: torch.from_numpy(np.ascontiguousarray(arr).copy()), "dtype": dtype}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: to_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_safe(v) for v in obj)
    return obj


def from_safe(obj: Any) -> Any:
    """Inverse of :func:`to_safe`."""
    if isinstance(obj, dict):
        if _ND in obj and set(obj) == {_ND, "dtype"}:
            return obj[_ND].numpy().astype(obj["dtype"])
        return {k: from_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(from_safe(v) for v in obj)
    return obj


def rng_states() -> dict:
    """The process's global RNG states: torch (CPU and CUDA), numpy, Python ``random``."""
    state = {
        "torch": torch.get_rng_state(),
        "numpy": to_safe(list(np.random.get_state())),
        "python": to_safe([random.getstate()[0], list(random.getstate()[1]), random.getstate()[2]]),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_states(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np_state = from_safe(state["numpy"])
    np.random.set_state(tuple(np_state))
    py = from_safe(state["python"])
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | os.PathLike, payload: dict) -> None:
    """Write ``payload`` to ``path`` atomically (temp file + fsync + ``os.replace``)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read a checkpoint with the safe loader (``weights_only=True``) onto the CPU."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no checkpoint at {path!r}")
    return torch.load(path, map_location="cpu", weights_only=True)
