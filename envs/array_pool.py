"""Recycling of the large observation arrays the batched envs return every step.

A fresh multi-megabyte array per step costs more than filling it: the allocator hands such
blocks back to the operating system when they are freed, so every step page-faults its memory in
again (measured: 4.5 ms of a 4.8 MB Predator-Prey step at B = 256, 0.8 ms without). The pool
keeps a few arrays and hands one out again only when nothing outside the pool refers to it any
more (its reference count is back to the pool's own), so an array (or a view of it, or a tensor
made with ``torch.from_numpy``) that a caller still holds is never overwritten.

The grid-world observations are sparse (a few dozen nonzeros in rows of thousands), so clearing
a recycled array costs more than filling it (zeroing 27 MB: 2 ms of a 3.6 ms Traffic Junction
hard step at B = 256). :meth:`ArrayPool.zeros` therefore zeroes only the entries recorded with
:meth:`ArrayPool.record` since the array was last handed out. This relies on callers not writing
into returned arrays (the envs' contract: copy before writing).
"""
from __future__ import annotations

import sys

import numpy as np


class ArrayPool:
    """Arrays of one shape and dtype, reused once their callers have dropped them.

    Args:
        shape (tuple): shape of the arrays.
        dtype: their dtype. (default: :obj:`np.float32`)
        max_arrays (int): most arrays kept; beyond that, plain new arrays. (default: :obj:`6`)
    """

    def __init__(self, shape, dtype=np.float32, max_arrays: int = 6):
        self.shape, self.dtype, self.max_arrays = tuple(shape), np.dtype(dtype), max_arrays
        self._arrays: list[np.ndarray] = []
        # per kept array: the flat-index arrays written since it was handed out by zeros(), or
        # None when its contents are unknown (handed out by empty())
        self._written: list[list[np.ndarray] | None] = []
        probe = [np.empty(0)]
        self._free_refs = sys.getrefcount(probe[0])  # count of an array held only by the list

    def _free_index(self) -> int | None:
        for i in range(len(self._arrays)):
            if sys.getrefcount(self._arrays[i]) <= self._free_refs:
                return i
        return None

    def _take(self, fresh, written):
        i = self._free_index()
        if i is not None:
            return i, self._arrays[i]
        out = fresh(self.shape, dtype=self.dtype)
        if len(self._arrays) < self.max_arrays:
            self._arrays.append(out)
            self._written.append(written)
            return len(self._arrays) - 1, out
        return None, out

    def empty(self) -> np.ndarray:
        """An uninitialised array (contents arbitrary) that no one else references."""
        i, out = self._take(np.empty, None)
        if i is not None:
            self._written[i] = None
        return out

    def zeros(self) -> np.ndarray:
        """An all-zero array that no one else references. A recycled one is cleared only at the
        entries :meth:`record` noted (all of it when it was handed out by :meth:`empty`)."""
        i, out = self._take(np.zeros, [])
        if i is not None:
            written = self._written[i]
            if written is None:
                out.fill(0)
            else:
                flat = out.reshape(-1)  # a view: pool arrays are contiguous
                for index in written:
                    flat[index] = 0
            self._written[i] = []
        return out

    def record(self, array: np.ndarray, flat_index: np.ndarray) -> None:
        """Note that ``array`` (from :meth:`zeros`) got nonzeros only at ``flat_index`` (indices
        into ``array.reshape(-1)``; more calls add to the set). Arrays not kept are ignored."""
        for i, kept in enumerate(self._arrays):
            if kept is array:
                if self._written[i] is not None:
                    self._written[i].append(flat_index)
                return
