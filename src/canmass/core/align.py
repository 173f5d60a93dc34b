"""Align stage: asynchronous decoded samples → a uniform grid (100 Hz) by zero-order hold.

The grid is driven by the frames' timestamps only: tick ``k`` is at ``t = k / rate_hz`` in the
frames' own time base. A tick takes, per source, the newest sample with ``ts <= t`` (zero-order
hold); a source whose newest sample is older than its timeout is *stale* at that tick.
Samples that arrive late (their timestamp at or before an already aligned tick, or before an
earlier sample of the same message) are applied at the next tick instead of rewriting the past;
they are counted. Large jumps (backwards or forwards) are the pipeline's business: it calls
``reset`` and starts a new segment.

Sources decoded from the same message share their timestamps: they form a *group* that is
searched once. A value marked not-ok (out of range) does not update its source: the source
keeps its previous value and age.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass
class AlignState:
    """Per-source hold values and the samples not aligned yet (state passed between calls).

    ``groups`` lists the source columns of each group (default: one group per source).
    """

    rate_hz: float
    timeouts_s: np.ndarray  #: per source
    groups: Sequence[Sequence[int]] | None = None
    last_value: np.ndarray = field(init=False)
    last_ts: np.ndarray = field(init=False)
    t_done: float = -np.inf  #: time of the last aligned tick
    pend_ts: list[list[np.ndarray]] = field(init=False)
    pend_val: list[list[np.ndarray]] = field(init=False)
    late: int = 0

    def __post_init__(self) -> None:
        n = len(self.timeouts_s)
        if self.groups is None:
            self.groups = [[j] for j in range(n)]
        self.groups = [list(g) for g in self.groups]
        self._cols = [_index(g) for g in self.groups]
        self.last_value = np.full(n, np.nan)
        self.last_ts = np.full(n, -np.inf)
        self.pend_ts = [[] for _ in self.groups]
        self.pend_val = [[] for _ in self.groups]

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
        for g, lst in enumerate(self.pend_ts):
            for a in lst:
                if len(a):
                    out[self._cols[g]] = np.maximum(out[self._cols[g]], float(a.max()))
        return out


def _index(cols: Sequence[int]) -> slice | np.ndarray:
    """A slice for contiguous columns (cheap numpy views), else an index array."""
    c = list(cols)
    if c and c == list(range(c[0], c[0] + len(c))):
        return slice(c[0], c[0] + len(c))
    return np.array(c, dtype=np.int64)


def add_group_samples(state: AlignState, group: int, ts: np.ndarray, values: np.ndarray) -> None:
    """Queue samples of a group: ``values`` (n, len(group)), NaN where a value is not to be used."""
    if len(ts):
        state.pend_ts[group].append(np.asarray(ts, dtype=np.float64))
        state.pend_val[group].append(np.asarray(values, dtype=np.float64).reshape(len(ts), -1))


def add_samples(state: AlignState, col: int, ts: np.ndarray, values: np.ndarray) -> None:
    """Queue samples of source ``col`` (which must be a group of its own)."""
    assert state.groups is not None
    g = next(i for i, grp in enumerate(state.groups) if list(grp) == [col])
    add_group_samples(state, g, ts, np.asarray(values).reshape(-1, 1))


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
    ages = np.empty((n, w))
    t_last = t[-1] if n else state.t_done
    floor = np.nextafter(state.t_done, np.inf) if np.isfinite(state.t_done) else -np.inf
    for g, cols in enumerate(state._cols):
        pend = state.pend_ts[g]
        if not pend:
            if n:
                values[:, cols] = state.last_value[cols]
                ages[:, cols] = t[:, None] - state.last_ts[cols]
            continue
        if len(pend) == 1:
            ts, val = pend[0], state.pend_val[g][0]
        else:
            ts = np.concatenate(pend)
            val = np.concatenate(state.pend_val[g])
        m = len(ts)
        if ts[0] >= floor and (m == 1 or bool((ts[1:] >= ts[:-1]).all())):
            eff = ts
        else:
            eff = np.maximum.accumulate(np.maximum(ts, floor))
            state.late += int(np.count_nonzero(eff != ts))
        # per column: the index of the newest usable sample at or before each sample
        nan = np.isnan(val)
        if not nan.any():
            src_i = None
        else:
            pos = np.where(nan, -1, np.arange(m)[:, None])
            src_i = np.maximum.accumulate(pos, axis=0)
        used = int(np.searchsorted(eff, t_last, side="right"))
        if n:
            idx = np.searchsorted(eff, t, side="right") - 1
            if src_i is None:
                if idx[0] >= 0:  # idx ascends: every tick has a sample of this batch
                    values[:, cols] = val[idx]
                    ages[:, cols] = (t - eff[idx])[:, None]
                else:
                    have = (idx >= 0)[:, None]
                    ic = np.maximum(idx, 0)
                    values[:, cols] = np.where(have, val[ic], state.last_value[cols])
                    ages[:, cols] = t[:, None] - np.where(
                        have, eff[ic][:, None], state.last_ts[cols]
                    )
            else:
                ic = np.maximum(idx, 0)
                si = src_i[ic]  # (n, k): sample index per column, -1 = none in this batch
                ok = (idx >= 0)[:, None] & (si >= 0)
                sic = np.maximum(si, 0)
                v = np.where(ok, np.take_along_axis(val, sic, axis=0), state.last_value[cols])
                values[:, cols] = v
                ages[:, cols] = t[:, None] - np.where(ok, eff[sic], state.last_ts[cols])
        if used:
            last = used - 1
            if src_i is None:
                state.last_value[cols] = val[last]
                state.last_ts[cols] = eff[last]
            else:
                si = src_i[last]
                okc = si >= 0
                ci = np.arange(w)[cols][okc]
                state.last_value[ci] = val[si[okc], np.flatnonzero(okc)]
                state.last_ts[ci] = eff[si[okc]]
        if used < m:
            # keep the unaligned rest; store the clamped times so ordering stays monotone
            state.pend_ts[g] = [eff[used:]]
            state.pend_val[g] = [val[used:]]
        else:
            state.pend_ts[g] = []
            state.pend_val[g] = []
    fresh = ages <= state.timeouts_s + 1e-9
    if n:
        state.t_done = float(t_last)
    return AlignedBlock(k, t, values, fresh)
