"""Recycling of the large observation arrays the batched envs return every step.

A fresh multi-megabyte array per step costs more than filling it: the allocator hands such
blocks back to the operating system when they are freed, so every step page-faults its memory in
again (measured: 4.5 ms of a 4.8 MB Predator-Prey step at B = 256, 0.8 ms without). The pool
keeps a few arrays and hands one out again only when nothing outside the pool refers to it any
more (its reference count is back to the pool's own), so an array (or a view of it, or a tensor
made with ``torch.from_numpy``) that a caller still holds is never overwritten.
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
        probe = [np.empty(0)]
        self._free_refs = sys.getrefcount(probe[0])  # count of an array held only by the list

    def _free_index(self) -> int | None:
        for i in range(len(self._arrays)):
            if sys.getrefcount(self._arrays[i]) <= self._free_refs:
                return i
        return None

    def empty(self) -> np.ndarray:
        """An uninitialised array (contents arbitrary) that no one else references."""
        i = self._free_index()
        if i is not None:
            return self._arrays[i]
        out = np.empty(self.shape, dtype=self.dtype)
        if len(self._arrays) < self.max_arrays:
            self._arrays.append(out)
        return out
