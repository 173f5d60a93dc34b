"""A fixed-size numpy ring buffer of rows, addressed by absolute row index.

It holds the aligned 100 Hz samples between the align stage and the block-wise stages, so the
memory of the chain is bounded however long the bus runs: ``push`` refuses to overwrite rows that
have not been consumed (``OverflowError``), the caller consumes in blocks with ``pop``.
"""

from __future__ import annotations

import numpy as np


class RingBuffer:
    """``capacity`` rows of ``width`` values; rows ``start .. end-1`` (absolute) are held."""

    def __init__(self, capacity: int, width: int, dtype: type = np.float64) -> None:
        if capacity <= 0 or width <= 0:
            raise ValueError("capacity and width must be positive")
        self.capacity = int(capacity)
        self.width = int(width)
        self._buf = np.zeros((self.capacity, self.width), dtype=dtype)
        self.start = 0
        self.end = 0

    def __len__(self) -> int:
        return self.end - self.start

    @property
    def free(self) -> int:
        return self.capacity - len(self)

    def clear(self) -> None:
        self.start = self.end = 0

    def push(self, rows: np.ndarray) -> None:
        """Append rows (n, width); raise ``OverflowError`` if they do not fit."""
        rows = np.asarray(rows)
        n = len(rows)
        if n > self.free:
            raise OverflowError(f"ring buffer full ({len(self)}/{self.capacity}, pushing {n})")
        i = self.end % self.capacity
        first = min(n, self.capacity - i)
        self._buf[i : i + first] = rows[:first]
        if first < n:
            self._buf[: n - first] = rows[first:]
        self.end += n

    def get(self, i0: int, i1: int) -> np.ndarray:
        """A copy of absolute rows ``i0 .. i1-1`` (must be held)."""
        if not self.start <= i0 <= i1 <= self.end:
            raise IndexError(f"rows {i0}..{i1} not held ({self.start}..{self.end})")
        n = i1 - i0
        j = i0 % self.capacity
        first = min(n, self.capacity - j)
        if first == n:
            return self._buf[j : j + n].copy()
        return np.concatenate([self._buf[j:], self._buf[: n - first]])

    def pop(self, n: int | None = None) -> np.ndarray:
        """Remove and return up to ``n`` oldest rows (all when None)."""
        n = len(self) if n is None else min(n, len(self))
        out = self.get(self.start, self.start + n)
        self.start += n
        return out
