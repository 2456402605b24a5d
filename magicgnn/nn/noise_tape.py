"""Record the Gumbel noise of a forward pass and play it back, sliced to a subset of the batch.

PPO re-evaluates a batch after collecting it. A learned scheduler's graph depends on Gumbel
noise, so the re-evaluation must use the noise of the collection, or the "old" and "new"
policies differ before any update. With the whole batch this is done by restoring the torch RNG
(:func:`magicgnn.rl.rollout.replay`); a minibatch of environments draws noise of another shape,
so instead every draw of :func:`magicgnn.nn.sample_gumbel` is recorded during collection and
the minibatch's rows of each draw are played back in the same order.

Usage::

    with NoiseTape() as tape:          # record: every draw is appended to tape.draws
        policy(obs, state, alive)
    with NoiseTape.playback([d[rows] for d in tape.draws]):
        policy(obs[rows], ...)         # the same draws, rows only

Draws must have the batch as their first dimension (the schedulers' ``[B, N, N, 2]`` do).
"""
from __future__ import annotations

from typing import List, Optional

from torch import Tensor

_ACTIVE: Optional["NoiseTape"] = None


class NoiseTape:
    """A context that records (``draws=None``) or plays back (``draws`` given) Gumbel draws."""

    def __init__(self, draws: Optional[List[Tensor]] = None):
        self.recording = draws is None
        self.draws: List[Tensor] = [] if draws is None else list(draws)
        self._next = 0
        self._outer: Optional[NoiseTape] = None

    @classmethod
    def playback(cls, draws: List[Tensor]) -> "NoiseTape":
        return cls(draws)

    def __enter__(self) -> "NoiseTape":
        global _ACTIVE
        self._outer, _ACTIVE = _ACTIVE, self
        return self

    def __exit__(self, *exc) -> None:
        global _ACTIVE
        _ACTIVE = self._outer
        if exc[0] is None and not self.recording and self._next != len(self.draws):
            raise RuntimeError(f"NoiseTape: the forward pass used {self._next} of the "
                               f"{len(self.draws)} recorded Gumbel draws (a different computation "
                               f"than the recorded one)")

    def take(self, shape) -> Tensor:
        """The next recorded draw, which must have ``shape``."""
        if self._next >= len(self.draws):
            raise RuntimeError(f"NoiseTape: the forward pass asked for more Gumbel draws than "
                               f"the {len(self.draws)} recorded")
        draw = self.draws[self._next]
        if tuple(draw.shape) != tuple(shape):
            raise RuntimeError(f"NoiseTape: draw {self._next} was recorded with shape "
                               f"{tuple(draw.shape)}, the forward pass asks for {tuple(shape)}")
        self._next += 1
        return draw


def active() -> Optional[NoiseTape]:
    """The innermost open tape, if any (read by :func:`magicgnn.nn.sample_gumbel`)."""
    return _ACTIVE
