"""Seeded white noise drawn in blocks: cheaper per tick than one generator call per sample."""
from __future__ import annotations

import numpy as np


class Noise:
    """Unit normal draws, n per tick, taken from the generator in blocks (the same stream each run)."""

    BLOCK = 1024

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        self.rng, self.n = rng, n
        self._i = self.BLOCK
        self._buf: list[list[float]] = []

    def next(self) -> np.ndarray:
        return np.array(self.next_list())

    def next_list(self) -> list[float]:
        """The next n draws as plain floats (the per-tick path: no numpy row per tick)."""
        if self._i >= self.BLOCK:
            self._buf = self.rng.standard_normal((self.BLOCK, self.n)).tolist()
            self._i = 0
        self._i += 1
        return self._buf[self._i - 1]
