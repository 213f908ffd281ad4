"""Stage timing in the paper's words, and fixed-bin latency histograms.

The letter (Table IV) splits the sensing-to-command compute t_end = t_det + t_avoid
into seven stages::

    t_det   = clustering + candidates + boxes + tracker
    t_avoid = trigger + ACBF + projection

Kernels never read a clock (replay must be deterministic); the Python layer around
each kernel call writes the stage's duration, in nanoseconds, into
:class:`StageTimes`. The daemon folds each frame's times into a
:class:`HistogramBank` (one log-binned histogram per quantity, recorded together in
one kernel call, which allocates nothing).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "AVOID_STAGES",
    "DETECTION_STAGES",
    "STAGES",
    "HistogramBank",
    "StageTimes",
]

DETECTION_STAGES = ("clustering", "candidates", "boxes", "tracker")
AVOID_STAGES = ("trigger", "acbf", "projection")
STAGES = DETECTION_STAGES + AVOID_STAGES
_INDEX = {name: i for i, name in enumerate(STAGES)}


class StageTimes:
    """The current frame's duration of each stage, in ns (``-1``: not run)."""

    __slots__ = ("ns",)

    def __init__(self) -> None:
        self.ns = np.full(len(STAGES), -1, dtype=np.int64)

    def reset(self) -> None:
        self.ns.fill(-1)

    def set(self, stage: str, duration_ns: int) -> None:
        self.ns[_INDEX[stage]] = duration_ns

    def get(self, stage: str) -> int:
        return int(self.ns[_INDEX[stage]])

    @property
    def t_det_ns(self) -> int:
        """t_det: clustering + candidates + boxes + tracker (stages not run count 0)."""
        return int(np.maximum(self.ns[:len(DETECTION_STAGES)], 0).sum())

    @property
    def t_avoid_ns(self) -> int:
        """t_avoid: trigger + ACBF + projection."""
        return int(np.maximum(self.ns[len(DETECTION_STAGES):], 0).sum())

    @property
    def t_end_ns(self) -> int:
        """t_end = t_det + t_avoid (paper section III)."""
        return self.t_det_ns + self.t_avoid_ns


@numba.njit(cache=True)
def _bank_record(log_lo: float, bins_per_decade: float, n_bins: int, counts: np.ndarray,
                 stats: np.ndarray, values_ns: np.ndarray) -> None:
    """Add one sample per row of ``values_ns`` (negative: no sample) to the bank.

    Bin of v: 0 below lo, 1 + floor((log10 v - log10 lo) * bins_per_decade) inside,
    n_bins + 1 above hi. ``stats[row]`` = (count, sum_ns, max_ns).
    """
    for q in range(values_ns.shape[0]):
        v = values_ns[q]
        if v < 0:
            continue
        if v <= 0:
            i = 0
        else:
            x = (math.log10(v) - log_lo) * bins_per_decade
            if x < 0.0:
                i = 0
            elif x >= n_bins:
                i = n_bins + 1
            else:
                i = 1 + int(x)
        counts[q, i] += 1
        stats[q, 0] += 1
        stats[q, 1] += v
        if v > stats[q, 2]:
            stats[q, 2] = v


class HistogramBank:
    """Q latency histograms with the same log bins, recorded together in one kernel call.

    The per-frame path records every stage of a frame at once (:meth:`record`,
    no allocation); quantiles and summaries are read off-line (:meth:`quantile_ns`).
    Bin edges run from ``lo_ns`` to ``hi_ns`` with ``bins_per_decade`` bins per factor
    of ten, plus an underflow and an overflow bin. A quantile is read as the upper
    edge of the bin that holds it (capped by the largest sample), so a reported p99
    is never optimistic by more than one bin width (about 12 % at 20 bins a decade).
    """

    def __init__(self, rows: int, lo_ns: int = 100, hi_ns: int = 1_000_000_000,
                 bins_per_decade: int = 20) -> None:
        self.log_lo = math.log10(lo_ns)
        self.bins_per_decade = float(bins_per_decade)
        self.n_bins = int(math.ceil(math.log10(hi_ns / lo_ns) * bins_per_decade))
        self.edges_ns = 10.0 ** (self.log_lo + np.arange(self.n_bins + 1) / bins_per_decade)
        self.counts = np.zeros((rows, self.n_bins + 2), dtype=np.int64)
        self.stats = np.zeros((rows, 3), dtype=np.int64)   # count, sum, max

    def record(self, values_ns: np.ndarray) -> None:
        """One sample per row (int64, negative = none for that row)."""
        _bank_record(self.log_lo, self.bins_per_decade, self.n_bins, self.counts,
                     self.stats, values_ns)

    def reset(self) -> None:
        self.counts.fill(0)
        self.stats.fill(0)

    def copy_from(self, other: HistogramBank) -> None:
        """Take ``other``'s counts (same shape), in place."""
        self.counts[:] = other.counts
        self.stats[:] = other.stats

    def count(self, row: int) -> int:
        return int(self.stats[row, 0])

    def max_ns(self, row: int) -> int:
        return int(self.stats[row, 2])

    def mean_ns(self, row: int) -> float:
        n = self.stats[row, 0]
        return float(self.stats[row, 1]) / n if n else math.nan

    def quantile_ns(self, row: int, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` of ``row`` (NaN when empty)."""
        total = int(self.stats[row, 0])
        if total == 0:
            return math.nan
        rank = max(1, int(math.ceil(q * total)))
        i = int(np.searchsorted(np.cumsum(self.counts[row]), rank))
        top = float(self.stats[row, 2])
        if i == 0:
            return float(min(self.edges_ns[0], top))
        if i > self.n_bins:
            return top
        return float(min(self.edges_ns[i], top))
