"""A progress bar over the episodes of an evaluation (``magicgnn eval``).

Why a wrapper around the environment: an evaluation of a few hundred episodes takes minutes, and
silence meanwhile looks like a hang. :class:`EpisodeProgress` is a batched environment that forwards
everything to the one it wraps and counts the episodes that finish in each ``step`` on a tqdm
bar, so :func:`~magicgnn.rl.evaluate.evaluate` needs no progress code of its own. It counts what
``evaluate`` counts: the first ``ceil(episodes / num_envs)`` episodes of every environment, per
run (a ``reset`` starts a run).
"""
from __future__ import annotations

from typing import Optional

import numpy as np


class EpisodeProgress:
    """Args:
        env: the batched environment to wrap.
        episodes: episodes per evaluation run (as passed to ``evaluate``).
        enabled: ``None`` (default): a bar only when stderr is a terminal; ``True`` / ``False``.
        file: where the bar goes (default: stderr).
    """

    def __init__(self, env, episodes: int, enabled: Optional[bool] = None, file=None):
        self.env = env
        self.quota = -(-int(episodes) // env.num_envs)
        self.enabled, self.file = enabled, file
        self.bar = None
        self._done = np.zeros(env.num_envs, dtype=np.int64)
        self._base = 0

    def __getattr__(self, name):  # everything else is the wrapped env's
        return getattr(self.env, name)

    def phase(self, name: str, runs: int = 1) -> None:
        """Start a new bar ``name`` for the next ``runs`` evaluation runs."""
        from tqdm.auto import tqdm

        self.finish()
        self.bar = tqdm(total=runs * self.quota * self.env.num_envs, desc=name, unit="ep",
                        disable=(None if self.enabled is None else not self.enabled),
                        file=self.file, dynamic_ncols=True, leave=True)
        self._base, self._done[:] = 0, 0

    def reset(self, seed=None):
        if self.bar is not None:
            self._base = self.bar.n
        self._done[:] = 0
        return self.env.reset(seed=seed)

    def step(self, actions):
        out = self.env.step(actions)
        if self.bar is not None:
            finished = np.asarray(out[-1]["episode_done"], dtype=bool)
            if finished.any():
                self._done += finished
                n = self._base + int(np.minimum(self._done, self.quota).sum())
                if n > self.bar.n:
                    self.bar.update(n - self.bar.n)
        return out

    def finish(self) -> None:
        """Close the current bar (the wrapped env stays open)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
