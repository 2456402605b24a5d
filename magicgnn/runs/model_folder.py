"""Model folders: the trained weights of a run, small enough to commit and share.

A run folder's ``checkpoint.pt`` holds everything a resume needs (optimiser state, RNG states of
every process, the metrics logged so far), several times the size of the weights. A *model
folder* holds what an evaluation needs and nothing else::

    models/tj_easy_magic/
        run.json     # the run's description: env, policy, their options, TrainConfig
        model.pt     # {"model": state dict (float32), "update", "global_step", "wall_time", ...}
        eval.json    # the run's own `magicgnn eval` figures, when it had them

``magicgnn export RUN_DIR OUT_DIR`` writes one; ``magicgnn eval OUT_DIR`` evaluates it like a run
folder (``--resume`` needs a checkpoint and refuses it). ``model.pt`` is written atomically with
the checkpoint's checksum and read with the safe loader (``torch.load(weights_only=True)``), so a
downloaded model folder cannot run code (and ``run.json`` imports need ``--trust-imports``).
"""
from __future__ import annotations

import json
import os
from typing import Optional

import torch

from ..rl.checkpoint import load_checkpoint, save_checkpoint, write_atomic
from .run_dir import CHECKPOINT, RUN_SPEC, load_run_spec

WEIGHTS = "model.pt"
FORMAT = "magicgnn-model-1"
_COPIED = ("eval.json",)  # measured figures travel with the weights


def weights_path(run_dir: str, checkpoint: Optional[str] = None) -> str:
    """The file to load a policy from: ``checkpoint`` if given, else the folder's
    ``checkpoint.pt``, else its ``model.pt``."""
    if checkpoint:
        return checkpoint
    for name in (CHECKPOINT, WEIGHTS):
        path = os.path.join(run_dir, name)
        if os.path.isfile(path):
            return path
    raise FileNotFoundError(f"{run_dir!r} holds neither {CHECKPOINT} (a run folder) nor "
                            f"{WEIGHTS} (a model folder)")


def portable_paths(value, root: str):
    """``value`` (parsed JSON) with every absolute path under ``root`` made relative to it, so a
    shipped file names ``pp5/magic_seed0/graphs.png`` instead of this machine's folders."""
    if isinstance(value, dict):
        return {k: portable_paths(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [portable_paths(v, root) for v in value]
    if isinstance(value, str) and os.path.isabs(value) and \
            os.path.commonpath([os.path.abspath(value), root]) == root:
        return os.path.relpath(value, root)
    return value


def export_model(run_dir: str, out_dir: str, force: bool = False) -> str:
    """Write the model folder of the run in ``run_dir`` to ``out_dir`` (see the module
    docstring) and return the path of its ``model.pt``.

    Floating-point weights are stored as float32. ``out_dir`` must not hold a model already
    unless ``force``."""
    spec = load_run_spec(run_dir)  # validated: a broken run.json fails here, not at eval time
    ck = load_checkpoint(os.path.join(run_dir, CHECKPOINT))
    target = os.path.join(out_dir, WEIGHTS)
    if os.path.exists(target) and not force:
        raise FileExistsError(f"out_dir: {out_dir!r} already holds {WEIGHTS}; pass force=True "
                              f"(--force) to replace it")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise NotADirectoryError(f"out_dir: {out_dir!r} is a file; expected a folder")
    os.makedirs(out_dir, exist_ok=True)
    weights = {k: (v.float() if v.is_floating_point() else v).contiguous()
               for k, v in ck["model"].items()}
    payload = {"format": FORMAT, "model": weights,
               **{k: ck[k] for k in ("update", "global_step", "wall_time", "episodes") if k in ck}}
    save_checkpoint(target, payload)
    # the folder holding the run's experiment folder: paths under it are written relative to it
    root = os.path.dirname(os.path.dirname(os.path.abspath(run_dir)))
    write_atomic(os.path.join(out_dir, RUN_SPEC),
                 (json.dumps(portable_paths(spec, root), indent=2) + "\n").encode())
    for name in _COPIED:
        src = os.path.join(run_dir, name)
        if os.path.isfile(src):
            with open(src) as f:
                figures = portable_paths(json.load(f), root)
            write_atomic(os.path.join(out_dir, name), (json.dumps(figures, indent=2) + "\n").encode())
    return target


def load_model_payload(path: str) -> dict:
    """A ``model.pt`` or ``checkpoint.pt`` as a dict with at least ``model``, ``update`` and
    ``global_step`` (0 where a model file does not say)."""
    ck = load_checkpoint(path)
    if "model" not in ck or not isinstance(ck["model"], dict):
        raise ValueError(f"{path!r}: expected a checkpoint or model file with a 'model' state dict")
    ck.setdefault("update", 0)
    ck.setdefault("global_step", 0)
    return ck


def state_dict_bytes(state: dict) -> int:
    """Bytes of the tensors of a state dict (for size checks of shipped models)."""
    return sum(v.numel() * v.element_size() for v in state.values() if isinstance(v, torch.Tensor))


def export_command(run_dir: str, out_dir: str, force: bool = False) -> str:
    """``magicgnn export``: :func:`export_model`, and a line saying what was written."""
    if not os.path.isdir(run_dir):
        raise ValueError(f"export: no run folder {run_dir!r}")
    path = export_model(run_dir, out_dir, force=force)
    size = state_dict_bytes(load_checkpoint(path)["model"])
    print(f"wrote {path} ({size / 1e6:.2f} MB of float32 weights) and run.json; evaluate with "
          f"magicgnn eval {out_dir}")
    return path
