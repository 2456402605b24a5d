"""The run folder: what it holds, and the checks made before anything is built.

A run folder (``RUN_DIR``) holds ``run.json`` (what to rebuild: env, policy, their options, the
``TrainConfig``, user imports), ``checkpoint.pt``, ``metrics.csv`` and ``tb/`` (TensorBoard), and
after ``magicgnn eval`` also ``eval.json``, ``graphs.png`` and ``episode.gif``.

Why check first: building an environment and a policy, or evaluating for minutes, before finding
out that the folder is a file, is read-only, or already holds a run that would be overwritten
wastes the user's time and, in the last case, their run. So :func:`prepare_train` runs before the
trainer builds anything, and ``magicgnn eval`` calls :func:`check_writable` before evaluating.

Why ``run.json`` is validated: it is the one file of a run folder that steers what gets built,
and run folders are shared (downloaded, copied); a hand-edited or foreign one must fail with the
file and the field named, not with a ``KeyError`` deep inside.

Why a lock: two trainings writing one folder (a second ``--resume`` while the first still runs,
two ``reproduce.py`` calls over the same runs) interleave their checkpoints and metrics rows, and
``--force`` would delete the files of a run in progress. :func:`training_lock` holds an OS file
lock on ``RUN_DIR/.train.lock`` for as long as a training runs; the OS drops it when the process
ends, however it ends (``kill -9`` included), so a lock is never left stale.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
from typing import Iterator, Optional

try:  # POSIX; where it is missing (Windows) trainings are not locked
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

from ..rl.checkpoint import CHECKPOINT

RUN_SPEC = "run.json"
# what a fresh run (train --force) replaces; anything else in the folder is left alone
RUN_FILES = (CHECKPOINT, RUN_SPEC, "metrics.csv", "eval.json", "graphs.png", "episode.gif",
             "learning_curves.png")
RUN_FOLDERS = ("tb",)
LOCK_FILE = ".train.lock"


class RunExistsError(FileExistsError):
    """A fresh run was asked for in a folder that already holds one."""


class RunBusyError(OSError):
    """Another process is training in the run folder."""


_held: set = set()  # realpaths of the run folders this process holds the lock of (re-entrancy)


def remove_if_unused(run_dir: str) -> bool:
    """Delete ``run_dir`` if it holds nothing but the training lock (a fresh run that failed
    before writing anything); returns whether it did."""
    try:
        names = os.listdir(run_dir)
    except OSError:
        return False
    if set(names) - {LOCK_FILE}:
        return False
    try:
        for name in names:
            os.remove(os.path.join(run_dir, name))
        os.rmdir(run_dir)
    except OSError:
        return False
    return True


@contextlib.contextmanager
def training_lock(run_dir: str, create: bool = True) -> Iterator[None]:
    """Hold ``RUN_DIR/.train.lock`` while the block runs; raise :class:`RunBusyError` (naming the
    folder and the other process's pid) if another process holds it.

    ``create=False`` (a resume): a missing ``run_dir`` is not created, and nothing is locked (the
    resume's own checks then refuse it). Re-entrant within a process: the OS lock belongs to an
    open file, so a second ``flock`` from the same process on a new one would refuse it as
    "in use" by itself; code holding the lock may call code that takes it. The file stays behind when the lock is let go: it is the OS
    lock on it, not the file, that counts.
    """
    key = os.path.realpath(run_dir)
    if not create and not os.path.isdir(run_dir):
        yield
        return
    if key in _held:
        yield
        return
    check_writable(run_dir)
    f = open(os.path.join(run_dir, LOCK_FILE), "a+")
    if fcntl is not None:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # held by another process
            f.seek(0)
            pid = f.read().strip() or "unknown"
            f.close()
            raise RunBusyError(f"run_dir {run_dir!r} is in use: another process (pid {pid}) is "
                               f"training in it; wait for it to end, or stop it first") from None
        except OSError as err:  # a file system without locks (some network mounts): go on
            print(f"note: run_dir {run_dir!r}: cannot lock {LOCK_FILE} ({err.strerror or err}); "
                  f"training without the one-training-per-folder check", file=sys.stderr)
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    _held.add(key)
    try:
        yield
    finally:
        _held.discard(key)
        f.close()  # closing the file drops the OS lock


def check_folder(path: str, what: str = "run_dir") -> None:
    """``path`` must be a folder or not exist yet."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise NotADirectoryError(f"{what}: {path!r} is a file; expected a folder (or a path that "
                                 f"does not exist yet)")


def check_writable(path: str, what: str = "run_dir") -> None:
    """Create ``path`` if needed and prove that a file can be written in it (a real write: on a
    read-only mount, or as root, ``os.access`` says yes where a write fails)."""
    check_folder(path, what)
    try:
        os.makedirs(path, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".magicgnn-write-test-", dir=path)
        os.close(fd)
        os.remove(probe)
    except OSError as err:
        raise PermissionError(err.errno, f"{what}: cannot write in {path!r}: "
                                         f"{err.strerror or err}") from err


def prepare_train(run_dir: Optional[str], resume: bool, force: bool = False,
                  require_spec: bool = True) -> None:
    """The checks of a training run, before the env and policy are built (call it inside
    :func:`training_lock`, so that ``force`` cannot delete the files of a run in progress).

    * ``run_dir`` must be a folder (or not exist) and be writable.
    * ``resume``: it must hold ``checkpoint.pt`` and (``require_spec``: runs built by name)
      ``run.json``.
    * a fresh run: a folder that holds a checkpoint is refused (:class:`RunExistsError`, naming
      ``--resume`` and ``--force``) unless ``force``, which deletes the run's files
      (:data:`RUN_FILES`, ``tb/``) first. A folder without a checkpoint (a run killed before its
      first save, or one with only other files) is used as it is.
    """
    if run_dir is None:
        if resume:
            raise ValueError("resume: expected a run_dir")
        return
    check_folder(run_dir)
    if resume:
        for name in (RUN_SPEC, CHECKPOINT) if require_spec else (CHECKPOINT,):
            if not os.path.isfile(os.path.join(run_dir, name)):
                raise FileNotFoundError(f"resume: no {name} in {run_dir!r} (not a magicgnn run "
                                        f"folder, or one that never saved a checkpoint)")
    elif os.path.isfile(os.path.join(run_dir, CHECKPOINT)):
        if not force:
            raise RunExistsError(f"run_dir {run_dir!r} already holds a run ({CHECKPOINT}); "
                                 f"continue it with --resume, or replace it with --force "
                                 f"(train_run(..., force=True))")
        print(f"replacing the run in {run_dir} (force)", file=sys.stderr, flush=True)
        for name in RUN_FILES:
            path = os.path.join(run_dir, name)
            if os.path.isfile(path):
                os.remove(path)
        for name in RUN_FOLDERS:
            path = os.path.join(run_dir, name)
            if os.path.islink(path):  # a link to a folder elsewhere: drop the link, not its files
                os.unlink(path)
            else:
                shutil.rmtree(path, ignore_errors=True)
    check_writable(run_dir)


_SPEC_FIELDS = {"env": str, "policy": str, "env_options": dict, "policy_options": dict,
                "train": dict}


def load_run_spec(run_dir: str) -> dict:
    """``RUN_DIR/run.json``, checked: a missing folder or file, invalid JSON or a missing or
    mistyped field raise ``FileNotFoundError`` / ``ValueError`` naming the file and field."""
    if not os.path.isdir(run_dir):
        raise FileNotFoundError(f"run folder {run_dir!r} does not exist"
                                if not os.path.exists(run_dir) else
                                f"{run_dir!r} is a file; expected a run folder")
    path = os.path.join(run_dir, RUN_SPEC)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no {RUN_SPEC} in {run_dir!r} (not a magicgnn run folder?)")
    try:
        with open(path) as f:
            spec = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(spec).__name__}")
    for name, kind in _SPEC_FIELDS.items():
        if name not in spec:
            raise ValueError(f"{path}: missing field {name!r}; expected {sorted(_SPEC_FIELDS)}")
        if not isinstance(spec[name], kind):
            raise ValueError(f"{path}: field {name!r} must be a JSON "
                             f"{'string' if kind is str else 'object'}, got {spec[name]!r:.80}")
    imports = spec.setdefault("imports", [])
    if not (isinstance(imports, list) and all(isinstance(i, str) for i in imports)):
        raise ValueError(f"{path}: field 'imports' must be a list of strings, got {imports!r:.80}")
    return spec
