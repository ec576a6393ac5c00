"""The clock: sort and de-duplicate stamps, find the shared range, check gaps, resample.

Times are int64 nanoseconds on input (MCAP log time or header stamps; CSV seconds are converted).
The output grid is ``t_k = k / rate_hz`` seconds after the start of the range all mapped signals
share, ``k = 0 .. floor(duration * rate_hz)``.

- ``linear``: linear interpolation between the samples either side of ``t_k``;
- ``hold``: the last sample at or before ``t_k`` (zero-order hold; never a later sample);
- labels: like ``hold``, ``-1`` before the first label message.

Gaps: consecutive samples of a ``linear`` signal further apart than ``max_gap_s`` (default 0.5 s;
the entry's own, else the clock's) where the interval overlaps the shared range are an error, since
interpolating across them would invent data. ``hold`` signals are held across gaps (a command topic
that publishes only on change) unless their entry sets ``max_gap_s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEFAULT_MAX_GAP_S = 0.5


@dataclass(frozen=True)
class Signal:
    """Samples of one topic / column: ``t_ns (N,)`` int64 sorted unique, ``values (N, k)`` float."""

    t_ns: np.ndarray
    values: np.ndarray
    duplicates: int = 0  # stamps dropped because a later sample had the same stamp
    reordered: bool = False  # the input was not in time order


@dataclass
class SourceData:
    """What one source gives the resampler: ``signals[name]`` = (topic label, Signal of one column),
    ``label`` = (t_ns, strings) or None, provenance ``info``, ``warnings``."""

    signals: dict[str, tuple[str, Signal]]
    label: tuple[np.ndarray, list[str]] | None
    info: dict
    warnings: list[str] = field(default_factory=list)


class GapError(ValueError):
    """A gap longer than the limit: ``start_ns``, ``length_s``."""

    def __init__(self, start_ns: int, length_s: float):
        self.start_ns, self.length_s = start_ns, length_s
        super().__init__(f"gap of {length_s:.3f} s")


def sort_dedupe(t_ns: np.ndarray, values: np.ndarray) -> Signal:
    """Stable-sort by time and keep the last of samples with equal stamps (``values`` first axis N)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    values = np.asarray(values)
    reordered = bool(t_ns.size > 1 and np.any(t_ns[1:] < t_ns[:-1]))
    if reordered:
        order = np.argsort(t_ns, kind="stable")
        t_ns, values = t_ns[order], values[order]
    keep = np.ones(t_ns.shape, dtype=bool)
    if t_ns.size > 1:
        keep[:-1] = t_ns[1:] != t_ns[:-1]
    dup = int(t_ns.size - keep.sum())
    if dup:
        t_ns, values = t_ns[keep], values[keep]
    return Signal(t_ns, values, dup, reordered)


def shared_range(ranges: dict[str, tuple[int, int]]) -> tuple[int, int]:
    """``(max of starts, min of ends)`` in ns; raises ValueError naming the topics if empty."""
    lo = max(r[0] for r in ranges.values())
    hi = min(r[1] for r in ranges.values())
    if hi <= lo:
        late = max(ranges, key=lambda k: ranges[k][0])
        early = min(ranges, key=lambda k: ranges[k][1])
        raise ValueError(f"the mapped signals share no time range ({early} ends before {late} starts)")
    return lo, hi


def grid(lo_ns: int, hi_ns: int, rate_hz: float) -> np.ndarray:
    """Grid times in ns: ``lo + k / rate`` for k = 0 .. floor((hi - lo) * rate) (1 ns tolerance)."""
    period_ns = 1e9 / rate_hz
    n = int(np.floor((hi_ns - lo_ns + 1) / period_ns)) + 1
    return lo_ns + np.round(np.arange(n) * period_ns).astype(np.int64)


def find_gap(t_ns: np.ndarray, lo_ns: int, hi_ns: int, max_gap_s: float) -> GapError | None:
    """The first gap longer than ``max_gap_s`` between samples whose interval overlaps [lo, hi]."""
    if t_ns.size < 2:
        return None
    d = np.diff(t_ns)
    overlap = (t_ns[1:] > lo_ns) & (t_ns[:-1] < hi_ns)
    bad = np.flatnonzero(overlap & (d > max_gap_s * 1e9))
    if bad.size == 0:
        return None
    i = int(bad[0])
    return GapError(int(t_ns[i]), float(d[i]) / 1e9)


def linear(sig: Signal, at_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column at ``at_ns`` (inside the signal's time span): (len(at), k)."""
    t0 = sig.t_ns[0]
    x = (sig.t_ns - t0).astype(np.float64)
    q = (at_ns - t0).astype(np.float64)
    vals = sig.values.reshape(len(sig.t_ns), -1)
    return np.column_stack([np.interp(q, x, vals[:, j]) for j in range(vals.shape[1])])


def hold_index(t_ns: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    """Index of the last sample at or before each ``at_ns`` (-1 before the first)."""
    return np.searchsorted(t_ns, at_ns, side="right") - 1


def hold(sig: Signal, at_ns: np.ndarray) -> np.ndarray:
    """Zero-order hold of each column at ``at_ns`` (all at or after the first sample): (len(at), k)."""
    idx = hold_index(sig.t_ns, at_ns)
    if np.any(idx < 0):
        raise ValueError("hold queried before the first sample")
    return sig.values.reshape(len(sig.t_ns), -1)[idx]
