"""Downsample stage: 100 Hz filtered ticks → 10 Hz rows (paper IV-C, end).

The low-pass already band-limits every channel far below the 5 Hz Nyquist frequency of the rows,
so decimation is plain selection: a row is every ``rate_hz / rows_hz``-th tick of the absolute
grid (``k % step == 0``), which keeps row times on multiples of 0.1 s whatever the block bounds.
"""

from __future__ import annotations

import numpy as np


def step(rate_hz: float, rows_hz: float) -> int:
    """Ticks per row (``rate_hz`` must be a multiple of ``rows_hz``; the config checks it)."""
    return max(1, round(rate_hz / rows_hz))


def row_mask(k: np.ndarray, every: int) -> np.ndarray:
    """Which ticks of absolute index ``k`` become rows."""
    return (k % every) == 0
