"""A fast scalar random source for scene generation.

numpy's Generator costs ~1-3 us per scalar call; generating a scene makes hundreds of them.
Dice draws uniforms in blocks and serves scalars from a Python list (deterministic in its seed).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

BLOCK = 256


class Dice:
    def __init__(self, seed: Any) -> None:
        self._gen = np.random.default_rng(seed)
        self._buf: list[float] = []

    def random(self) -> float:
        if not self._buf:
            self._buf = self._gen.random(BLOCK).tolist()
        return self._buf.pop()

    def uniform(self, lo: float = 0.0, hi: float = 1.0, size: int | None = None):
        if size is not None:
            return lo + (hi - lo) * np.array([self.random() for _ in range(size)])
        return lo + (hi - lo) * self.random()

    def integers(self, lo: int, hi: int | None = None) -> int:
        if hi is None:
            lo, hi = 0, lo
        return lo + min(int(self.random() * (hi - lo)), hi - lo - 1)

    def normal(self, mu: float = 0.0, sd: float = 1.0) -> float:
        u1 = max(self.random(), 1e-12)
        return mu + sd * math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * self.random())

    def poisson(self, lam: float) -> int:
        # inversion: count uniforms until their product drops below exp(-lam) (small lam only)
        limit, k, p = math.exp(-lam), 0, self.random()
        while p > limit:
            k += 1
            p *= self.random()
        return k

    def choice(self, items: Sequence, p: Sequence[float] | None = None):
        if p is None:
            return items[self.integers(len(items))]
        u, acc = self.random(), 0.0
        for item, w in zip(items, p):
            acc += w
            if u < acc:
                return item
        return items[-1]

    def seed_int(self) -> int:
        return int(self.random() * (1 << 30))
