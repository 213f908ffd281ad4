"""Stage timing in the paper's words, and fixed-bin latency histograms.

The letter (Table IV) splits the sensing-to-command compute t_end = t_det + t_avoid
into seven stages::

    t_det   = clustering + candidates + boxes + tracker
    t_avoid = trigger + ACBF + projection

Kernels never read a clock (replay must be deterministic); the Python layer around
each kernel call writes the stage's duration, in nanoseconds, into
:class:`StageTimes`. The daemon folds each frame's times into one
:class:`LatencyHistogram` per quantity, which allocates nothing per sample.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "AVOID_STAGES",
    "DETECTION_STAGES",
    "STAGES",
    "LatencyHistogram",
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


class LatencyHistogram:
    """Counts of durations in fixed, logarithmically spaced bins.

    Bin edges run from ``lo_ns`` to ``hi_ns`` with ``bins_per_decade`` bins per
    factor of ten; values below ``lo_ns`` land in bin 0, above ``hi_ns`` in the
    last bin. Quantiles are read as the upper edge of the bin that holds them, so
    a reported p99 is never optimistic by more than one bin width (about 12 % at
    20 bins per decade).
    """

    def __init__(self, lo_ns: int = 100, hi_ns: int = 1_000_000_000,
                 bins_per_decade: int = 20) -> None:
        if not 0 < lo_ns < hi_ns:
            raise ValueError("need 0 < lo_ns < hi_ns")
        decades = math.log10(hi_ns / lo_ns)
        n = int(math.ceil(decades * bins_per_decade))
        self.edges_ns = np.logspace(math.log10(lo_ns), math.log10(hi_ns), n + 1)
        self.counts = np.zeros(n + 2, dtype=np.int64)  # [underflow, bins..., overflow]
        self.total = 0
        self.sum_ns = 0
        self.max_ns = 0

    def record(self, duration_ns: int) -> None:
        i = int(np.searchsorted(self.edges_ns, duration_ns, side="right"))
        self.counts[i] += 1
        self.total += 1
        self.sum_ns += duration_ns
        if duration_ns > self.max_ns:
            self.max_ns = duration_ns

    def merge(self, other: LatencyHistogram) -> None:
        if other.counts.shape != self.counts.shape:
            raise ValueError("histograms with different bins")
        self.counts += other.counts
        self.total += other.total
        self.sum_ns += other.sum_ns
        self.max_ns = max(self.max_ns, other.max_ns)

    def reset(self) -> None:
        self.counts.fill(0)
        self.total = 0
        self.sum_ns = 0
        self.max_ns = 0

    def quantile_ns(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (NaN when empty)."""
        if self.total == 0:
            return math.nan
        rank = max(1, int(math.ceil(q * self.total)))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        if i == 0:
            return float(self.edges_ns[0])
        if i >= len(self.edges_ns):
            return float(self.max_ns)
        return float(min(self.edges_ns[i], self.max_ns))

    @property
    def mean_ns(self) -> float:
        return self.sum_ns / self.total if self.total else math.nan
