"""The trip's primitives in a bounded, numpy-backed ring buffer.

Capacity defaults to 100 km of 50 m points plus a 10 % margin (2200 points, ~150 kB).
Points are kept in arrival order with their end distance, time, valid flag and flags;
``arrays()`` returns chronological copies for the samplers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.features import DS, SAMPLE_MAX_BACK_M, M
from gateway.plan.accumulate import Primitive, PrimitiveArrays

DEFAULT_CAPACITY = round(SAMPLE_MAX_BACK_M / DS * 1.1)


@dataclass(frozen=True, slots=True)
class History:
    """Chronological primitives: (n, 6) FEATURES matrix, end distances, validity."""

    data: np.ndarray  # (n, 6) float64
    s_end: np.ndarray  # (n,) float64
    valid: np.ndarray  # (n,) bool

    def __len__(self) -> int:
        return int(self.s_end.shape[0])

    @staticmethod
    def from_arrays(p: PrimitiveArrays) -> History:
        return History(p.matrix(), np.asarray(p.s_end, np.float64), np.asarray(p.valid, bool))


class PrimitiveStore:
    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError("PrimitiveStore capacity must be >= 1")
        self.capacity = int(capacity)
        self._data = np.zeros((self.capacity, M), dtype=np.float64)
        self._s = np.zeros(self.capacity, dtype=np.float64)
        self._t = np.zeros(self.capacity, dtype=np.float64)
        self._valid = np.zeros(self.capacity, dtype=bool)
        self._flags = np.zeros(self.capacity, dtype=np.int64)
        self._next = 0  # slot of the next write
        self._len = 0
        self.total_appended = 0
        self.version = 0  # increments on every change (cheap cache key)

    def __len__(self) -> int:
        return self._len

    @property
    def s_last(self) -> float | None:
        """End distance of the newest point (None when empty)."""
        if self._len == 0:
            return None
        return float(self._s[(self._next - 1) % self.capacity])

    def append(self, p: Primitive) -> None:
        i = self._next
        self._data[i] = p.features()
        self._s[i] = p.s_end
        self._t[i] = p.t_end
        self._valid[i] = p.valid
        self._flags[i] = p.flags
        self._advance(1)

    def extend(self, arrays: PrimitiveArrays) -> None:
        n = len(arrays)
        if n == 0:
            return
        mat = arrays.matrix()
        start = 0
        if n > self.capacity:  # only the newest `capacity` points survive anyway
            self.total_appended += n - self.capacity
            start = n - self.capacity
        for k in range(start, n, self.capacity):
            chunk = slice(k, min(n, k + self.capacity))
            m = chunk.stop - chunk.start
            idx = (self._next + np.arange(m)) % self.capacity
            self._data[idx] = mat[chunk]
            self._s[idx] = arrays.s_end[chunk]
            self._t[idx] = arrays.t_end[chunk]
            self._valid[idx] = arrays.valid[chunk]
            self._flags[idx] = arrays.flags[chunk]
            self._advance(m)

    def _advance(self, m: int) -> None:
        self._next = (self._next + m) % self.capacity
        self._len = min(self.capacity, self._len + m)
        self.total_appended += m
        self.version += 1

    def _order(self, last: int | None = None) -> np.ndarray:
        n = self._len if last is None else min(last, self._len)
        return (self._next - n + np.arange(n)) % self.capacity

    def arrays(self, last: int | None = None) -> History:
        """The newest ``last`` points (all when None), oldest first (copies)."""
        idx = self._order(last)
        return History(self._data[idx], self._s[idx], self._valid[idx])

    def times(self, last: int | None = None) -> np.ndarray:
        return self._t[self._order(last)]

    def flags(self, last: int | None = None) -> np.ndarray:
        return self._flags[self._order(last)]

    def clear(self) -> None:
        self._next = self._len = 0
        self.version += 1
