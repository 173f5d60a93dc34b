"""Align stage: asynchronous decoded samples → a uniform grid (100 Hz) by zero-order hold.

The grid is driven by the frames' timestamps only: tick ``k`` is at ``t = k / rate_hz`` in the
frames' own time base. A tick takes, per source, the newest sample with ``ts <= t`` (zero-order
hold); a source whose newest sample is older than its timeout is *stale* at that tick.
Samples that arrive late (their timestamp at or before an already aligned tick, or before an
earlier sample of the same source) are applied at the next tick instead of rewriting the past;
they are counted. Large jumps (backwards or forwards) are the pipeline's business: it calls
``reset`` and starts a new segment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class AlignState:
    """Per-source hold values and the samples not aligned yet (state passed between calls)."""

    rate_hz: float
    timeouts_s: np.ndarray  #: per source
    last_value: np.ndarray = field(init=False)
    last_ts: np.ndarray = field(init=False)
    t_done: float = -np.inf  #: time of the last aligned tick
    pend_ts: list[list[np.ndarray]] = field(init=False)
    pend_val: list[list[np.ndarray]] = field(init=False)
    late: int = 0

    def __post_init__(self) -> None:
        n = len(self.timeouts_s)
        self.last_value = np.full(n, np.nan)
        self.last_ts = np.full(n, -np.inf)
        self.pend_ts = [[] for _ in range(n)]
        self.pend_val = [[] for _ in range(n)]

    @property
    def width(self) -> int:
        return len(self.timeouts_s)

    def reset(self) -> None:
        """Forget held values and pending samples (a new segment of data)."""
        self.__post_init__()
        self.t_done = -np.inf

    def newest_ts(self) -> np.ndarray:
        """Per source, the newest timestamp seen (aligned or pending)."""
        out = self.last_ts.copy()
        for j, lst in enumerate(self.pend_ts):
            for a in lst:
                if len(a):
                    out[j] = max(out[j], float(a.max()))
        return out


def add_samples(state: AlignState, col: int, ts: np.ndarray, values: np.ndarray) -> None:
    """Queue samples of source ``col`` (any order; late ones are clamped when aligned)."""
    if len(ts):
        state.pend_ts[col].append(ts)
        state.pend_val[col].append(values)


@dataclass
class AlignedBlock:
    """Ticks ``k`` (absolute index), their times, held values and freshness per source."""

    k: np.ndarray
    t: np.ndarray
    values: np.ndarray  #: (n, width), NaN before a source's first sample
    fresh: np.ndarray  #: (n, width) bool


def align(state: AlignState, k0: int, k1: int) -> AlignedBlock:
    """Zero-order-hold every source onto ticks ``k0 .. k1-1``; consume the samples used."""
    k = np.arange(k0, k1, dtype=np.int64)
    t = k / state.rate_hz
    n, w = len(k), state.width
    values = np.empty((n, w))
    fresh = np.empty((n, w), dtype=bool)
    t_last = t[-1] if n else state.t_done
    floor = np.nextafter(state.t_done, np.inf) if np.isfinite(state.t_done) else -np.inf
    for j in range(w):
        if state.pend_ts[j]:
            ts = np.concatenate(state.pend_ts[j])
            val = np.concatenate(state.pend_val[j])
            eff = np.maximum.accumulate(np.maximum(ts, floor))
            state.late += int(np.count_nonzero(eff != ts))
        else:
            ts = eff = val = np.empty(0)
        if n:
            idx = np.searchsorted(eff, t, side="right") - 1
            have = idx >= 0
            ic = np.maximum(idx, 0)
            if len(eff):
                v = np.where(have, val[ic], state.last_value[j])
                lts = np.where(have, eff[ic], state.last_ts[j])
            else:
                v = np.full(n, state.last_value[j])
                lts = np.full(n, state.last_ts[j])
            values[:, j] = v
            fresh[:, j] = (t - lts) <= state.timeouts_s[j] + 1e-9
        used = int(np.searchsorted(eff, t_last, side="right")) if len(eff) else 0
        if used:
            state.last_value[j] = val[used - 1]
            state.last_ts[j] = eff[used - 1]
        if used < len(eff):
            # keep the unaligned rest; store the clamped times so ordering stays monotone
            state.pend_ts[j] = [eff[used:].copy()]
            state.pend_val[j] = [val[used:].copy()]
        else:
            state.pend_ts[j] = []
            state.pend_val[j] = []
    if n:
        state.t_done = float(t_last)
    return AlignedBlock(k, t, values, fresh)
