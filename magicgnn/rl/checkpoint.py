"""Checkpoints: written atomically, checksummed, read with ``torch.load(weights_only=True)``.

:func:`save_checkpoint` serialises in memory, writes to a temporary file in the same folder
(``NAME.tmp<PID>``), flushes and fsyncs it, then ``os.replace``-s it over the target (atomic on
POSIX) and fsyncs the folder, so a kill at any moment leaves either the previous checkpoint or
the new one, never a torn file. A kill *during* the write leaves the temporary file behind (up to
the checkpoint's size); the next save removes such files of processes that no longer run.

Why a checksum: a zip container with flipped bytes in a tensor's data still loads, and training
would go on from silently wrong weights. Each payload carries the SHA-256 of its contents
(``"sha256"``: tensors' dtype, shape and bytes, and every plain value, in order), recomputed on
load; a mismatch, a truncated or empty file, or one the safe loader cannot read raise
:class:`CheckpointError` naming the file. Checkpoints written before the checksum load unchecked.

Only tensors and plain Python values (dict, list, tuple, str, int, float, bool, None) are stored,
so the safe loader can read them; numpy arrays (RNG states, env states) are converted by
:func:`to_safe` / :func:`from_safe`.
"""
from __future__ import annotations

import hashlib
import io
import os
import random
import shutil
from typing import Any

import numpy as np
import torch

_ND = "__ndarray__"
CHECKSUM = "sha256"
CHECKPOINT = "checkpoint.pt"  # a checkpoint's file name beside its run's logs


class CheckpointError(ValueError):
    """A checkpoint that cannot be trusted: corrupt, truncated, empty, or not a checkpoint."""


def load_weights(module: torch.nn.Module, state: dict, path: str, payload: dict | None = None,
                 expected: dict | None = None) -> None:
    """``module.load_state_dict(state)``; weights that do not fit (another policy, other options,
    another env's sizes) raise :class:`CheckpointError` in one line: the file, what it was
    written for (``payload["run_spec"]``, where the file has one) against ``expected`` (the
    run's ``env`` / ``policy``), and the first mismatch, instead of torch's 20-30 line list.
    A file written for another policy or env is refused even where the sizes happen to fit."""
    written = (payload or {}).get("run_spec") or {}
    expected = expected or {}

    def what(d):
        return f"{d.get('policy', '?')} on {d.get('env', '?')}" if d else "another policy"

    foreign = [k for k in ("policy", "env") if k in written and k in expected
               and written[k] != expected[k]]
    if foreign:
        raise CheckpointError(f"{path}: written for {what(written)}, this run is "
                              f"{what(expected)}: not this run's file")
    try:
        module.load_state_dict(state)
    except RuntimeError as err:
        own = module.state_dict()
        missing = [k for k in own if k not in state]
        unexpected = [k for k in state if k not in own]
        sizes = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
        parts = []
        if sizes:
            k = sizes[0]
            parts.append(f"{len(sizes)} of other sizes (first {k}: {list(state[k].shape)} in the "
                         f"file, {list(own[k].shape)} here)")
        if missing:
            parts.append(f"{len(missing)} missing (first {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} not in this policy (first {unexpected[0]})")
        source = f"written for {what(written)}, " if written else ""
        raise CheckpointError(
            f"{path}: its weights ({source}{len(state)} tensors) do not fit this run's "
            f"{what(expected)}: " + ("; ".join(parts) or
                                                                  str(err).splitlines()[0])) from None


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


def payload_digest(payload: Any) -> str:
    """SHA-256 (hex) of a payload's contents: every tensor's dtype, shape and bytes, every plain
    value's type and ``repr``, in the order of the (insertion-ordered) dicts and lists."""
    h = hashlib.sha256()

    def walk(obj):
        if isinstance(obj, torch.Tensor):
            t = obj.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().data)
        elif isinstance(obj, dict):
            h.update(f"D{len(obj)}".encode())
            for k, v in obj.items():
                walk(k)
                walk(v)
        elif isinstance(obj, (list, tuple)):
            h.update(f"{type(obj).__name__[0]}{len(obj)}".encode())
            for v in obj:
                walk(v)
        else:
            h.update(f"{type(obj).__name__}:{obj!r};".encode())

    walk(payload)
    return h.hexdigest()


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temps(path: str | os.PathLike) -> list:
    """Delete ``PATH.tmp<PID>`` files next to ``path`` left by killed writers (their process is
    gone; this process's own and a running one's are kept). Returns the removed paths."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    prefix = os.path.basename(path) + ".tmp"
    removed = []
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return removed
    for name in names:
        pid = name[len(prefix):]
        if not (name.startswith(prefix) and pid.isdigit()):
            continue
        if int(pid) == os.getpid() or _pid_running(int(pid)):
            continue
        try:
            os.remove(os.path.join(folder, name))
            removed.append(os.path.join(folder, name))
        except FileNotFoundError:
            pass
    return removed


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: ``PATH.tmp<PID>``, fsync, ``os.replace``, fsync of
    the folder. Stale temporary files of killed writers are removed first. A failed write (a full
    disk) raises ``OSError`` naming the file and the free space, and leaves ``path`` as it was."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    remove_stale_temps(path)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        _write_file(tmp, data)
        os.replace(tmp, path)
    except OSError as err:
        free = shutil.disk_usage(folder).free
        raise OSError(err.errno, f"could not write {path!r} ({len(data):,} bytes; "
                                 f"{free:,} bytes free on its disk): {err.strerror or err}") from err
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_file(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def save_checkpoint(path: str | os.PathLike, payload: dict) -> None:
    """Write ``payload`` plus its checksum to ``path`` atomically (see the module docstring).

    The payload is serialised in memory first, so a full disk fails in a plain file write
    (``OSError``: "No space left on device") rather than inside torch's zip writer."""
    payload = {k: v for k, v in payload.items() if k != CHECKSUM}
    payload[CHECKSUM] = payload_digest(payload)
    buf = io.BytesIO()
    torch.save(payload, buf)
    write_atomic(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read a checkpoint with the safe loader (``weights_only=True``) onto the CPU and verify
    its checksum; :class:`CheckpointError` if it is corrupt, truncated or empty."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no checkpoint at {path!r}")
    size = os.path.getsize(path)
    hint = "use an earlier copy of the run, or start a new one"
    if size == 0:
        raise CheckpointError(f"checkpoint {path!r} is empty (0 bytes); {hint}")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises EOFError, RuntimeError, UnpicklingError, ...
        first = (str(err).strip().splitlines() or [""])[0][:200]
        raise CheckpointError(f"checkpoint {path!r} ({size:,} bytes) cannot be read: truncated, "
                              f"corrupt or not a checkpoint ({type(err).__name__}: {first}); "
                              f"{hint}") from err
    if not isinstance(ck, dict):
        raise CheckpointError(f"checkpoint {path!r}: expected a dict payload, got {type(ck).__name__}")
    stored = ck.pop(CHECKSUM, None)
    if stored is not None and payload_digest(ck) != stored:
        raise CheckpointError(f"checkpoint {path!r} is corrupt: its contents do not match the "
                              f"checksum written with it; {hint}")
    return ck
