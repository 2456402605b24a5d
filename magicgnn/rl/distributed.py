"""Data-parallel training over ``torch.distributed`` (gloo on CPU), launched with ``torchrun``.

Each process (rank) steps its own batch of environments (seed offset ``1000 * rank``) and
computes the gradient of its summed loss divided by the *global* normaliser (env steps of the
update over all ranks); :meth:`DistContext.all_reduce_grads` then sums the gradients, which is the
paper's "gradients summed, divided by total steps, one synchronous update". Parameters start
identical (broadcast from rank 0) and stay identical because every rank applies the same update.

``torchrun --nproc_per_node=2 -m magicgnn train ...`` (or ``python -m torch.distributed.run``)
sets ``WORLD_SIZE``/``RANK``; :func:`init` then joins the group. Without them it returns a
single-process context whose collectives are no-ops.
"""
from __future__ import annotations

import os
from typing import Any, Iterable, List

import torch
import torch.distributed as dist


class LostRankError(ValueError):
    """A collective failed because another process of the group is gone (one line on the CLI)."""


class DistContext:
    def __init__(self, rank: int = 0, world_size: int = 1, initialized_here: bool = False):
        self.rank = rank
        self.world_size = world_size
        self.initialized_here = initialized_here

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    def _collective(self, what: str, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``; a failure of the group (gloo's "connection closed by peer"
        when a rank was killed) becomes one :class:`LostRankError` line naming the lost rank."""
        try:
            return fn(*args, **kwargs)
        except RuntimeError as err:  # (torch.distributed.DistBackendError is one)
            others = [r for r in range(self.world_size) if r != self.rank]
            lost = f"rank {others[0]}" if len(others) == 1 else f"one of ranks {others}"
            raise LostRankError(
                f"rank {self.rank} of {self.world_size}: {what} failed: {lost} is gone (killed or "
                f"crashed); stopping. The run folder keeps its last checkpoint: continue with the "
                f"same torchrun command and --resume (--debug: the backend's error)") from err

    def all_reduce_sum(self, x: torch.Tensor) -> torch.Tensor:
        if self.active:
            self._collective("all_reduce", dist.all_reduce, x, op=dist.ReduceOp.SUM)
        return x

    def all_reduce_grads(self, params: Iterable[torch.nn.Parameter]) -> None:
        """Sum the gradients of ``params`` over ranks in one flat all-reduce (missing = zero)."""
        if not self.active:
            return
        params = [p for p in params if p.requires_grad]
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        self._collective("the gradients' all_reduce", dist.all_reduce, flat, op=dist.ReduceOp.SUM)
        offset = 0
        for p in params:
            n = p.numel()
            p.grad = flat[offset:offset + n].view_as(p).clone()
            offset += n

    def broadcast_module(self, module: torch.nn.Module) -> None:
        if not self.active:
            return
        for t in list(module.parameters()) + list(module.buffers()):
            self._collective("broadcast", dist.broadcast, t.data, src=0)

    def all_gather_object(self, obj: Any) -> List[Any]:
        if not self.active:
            return [obj]
        out = [None] * self.world_size
        self._collective("all_gather", dist.all_gather_object, out, obj)
        return out

    def any(self, flag: bool) -> bool:
        """True on every rank if ``flag`` is true on any (used to stop together on a signal)."""
        if not self.active:
            return bool(flag)
        t = torch.tensor([1.0 if flag else 0.0])
        self._collective("all_reduce", dist.all_reduce, t, op=dist.ReduceOp.SUM)
        return bool(t.item() > 0)

    def barrier(self) -> None:
        if self.active:
            self._collective("barrier", dist.barrier)

    def close(self) -> None:
        if self.initialized_here and dist.is_initialized():
            try:
                dist.destroy_process_group()
            except RuntimeError:  # the group already broke (a lost rank): nothing left to close
                pass


def init(backend: str = "gloo") -> DistContext:
    """Join the process group described by torchrun's environment variables, if any."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
        return DistContext(dist.get_rank(), dist.get_world_size(), initialized_here=True)
    return DistContext(dist.get_rank(), dist.get_world_size())
