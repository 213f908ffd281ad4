"""Per-stage latency statistics: what the daemon publishes and what replay prints.

Twelve quantities, in the letter's words (Table IV) plus two of the daemon's own:

- the seven stages clustering, candidates, boxes, tracker, trigger, ACBF, projection;
- t_det, t_avoid, t_end = t_det + t_avoid (section III);
- ``frame_age``: from the frame's last byte read off the UART to the start of its
  processing (time spent queued in the event loop);
- ``t_cm``: command latency, from the frame's last byte to its setpoint written to
  the MAVLink link (the paper's t_cm, measured inside the companion computer).

Each has a rolling histogram (reset at every publication, once a second by
default) and a cumulative one (the end-of-replay table), kept in two
:class:`~doa_daemon.pipeline.latency.HistogramBank` s: a frame's twelve values are
recorded in one Numba call, with no allocation. On MAVLink each rolling
histogram becomes three NAMED_VALUE_FLOAT messages ``<key>_p50``, ``<key>_p99``,
``<key>_max`` in milliseconds: QGroundControl shows them in its MAVLink Inspector
(Analyze Tools) and can plot them; ``mavlink_shell``/pymavlink read them as usual.
"""

from __future__ import annotations

import numpy as np

from doa_daemon.pipeline.latency import DETECTION_STAGES, STAGES, HistogramBank, StageTimes

__all__ = ["MAVLINK_KEYS", "QUANTITIES", "LatencyStats"]

QUANTITIES = (*STAGES, "t_det", "t_avoid", "t_end", "frame_age", "t_cm")
MAVLINK_KEYS = {
    "clustering": "clus", "candidates": "cand", "boxes": "box", "tracker": "trk",
    "trigger": "trig", "acbf": "acbf", "projection": "proj", "t_det": "tdet",
    "t_avoid": "tavd", "t_end": "tend", "frame_age": "age", "t_cm": "tcm",
}


class LatencyStats:
    """A rolling and a cumulative :class:`HistogramBank` over :data:`QUANTITIES`."""

    def __init__(self) -> None:
        self.window = HistogramBank(len(QUANTITIES))
        self.total = HistogramBank(len(QUANTITIES))
        self.published = HistogramBank(len(QUANTITIES))  # the window being published
        self._values = np.full(len(QUANTITIES), -1, dtype=np.int64)
        self._stages = len(STAGES)
        self._det = len(DETECTION_STAGES)

    def warm_up(self) -> None:
        """Compile (or load) the histogram kernel on a scratch bank: not on the first frame."""
        HistogramBank(len(QUANTITIES)).record(self._values)

    def record_frame(self, stages: StageTimes, frame_age_ns: int) -> None:
        """The frame's seven stages, t_det, t_avoid, t_end and its age (-1: unknown)."""
        v = self._values
        ns = stages.ns
        v[:self._stages] = ns
        t_det = t_avoid = 0
        for i in range(self._stages):
            if ns[i] > 0:
                if i < self._det:
                    t_det += int(ns[i])
                else:
                    t_avoid += int(ns[i])
        v[_T_DET], v[_T_AVOID], v[_T_END] = t_det, t_avoid, t_det + t_avoid
        v[_AGE], v[_T_CM] = frame_age_ns, -1
        self.window.record(v)
        self.total.record(v)

    def record_command(self, t_cm_ns: int) -> None:
        v = self._values
        v.fill(-1)
        v[_T_CM] = t_cm_ns
        self.window.record(v)
        self.total.record(v)

    @staticmethod
    def _row(bank: HistogramBank, row: int) -> dict[str, float] | None:
        n = bank.count(row)
        if not n:
            return None
        return {"n": n, "p50_ms": bank.quantile_ns(row, 0.5) / 1e6,
                "p99_ms": bank.quantile_ns(row, 0.99) / 1e6,
                "max_ms": bank.max_ns(row) / 1e6, "mean_ms": bank.mean_ns(row) / 1e6}

    def summary(self, window: bool = True) -> dict[str, dict[str, float]]:
        """{quantity: {n, p50_ms, p99_ms, max_ms, mean_ms}} of the window or the total."""
        bank = self.window if window else self.total
        rows = ((name, self._row(bank, i)) for i, name in enumerate(QUANTITIES))
        return {name: r for name, r in rows if r is not None}

    def start_publication(self) -> None:
        """Freeze the rolling window for publication and start a new one."""
        self.published.copy_from(self.window)
        self.window.reset()

    def published_row(self, row: int) -> tuple[str, dict[str, float] | None]:
        """Quantity ``row`` of the frozen window: its name and figures (None: no data)."""
        return QUANTITIES[row], self._row(self.published, row)

    @staticmethod
    def mavlink_values(name: str, stats: dict[str, float]) -> list[tuple[str, float]]:
        """The three NAMED_VALUE_FLOAT (name, value in ms) of one quantity."""
        key = MAVLINK_KEYS[name]
        return [(f"{key}_p50", stats["p50_ms"]), (f"{key}_p99", stats["p99_ms"]),
                (f"{key}_max", stats["max_ms"])]

    def table(self) -> str:
        """The cumulative latencies as a fixed-width table (ms), in the paper's order."""
        rows = [f"{'stage':<12}{'n':>8}{'mean':>10}{'p50':>10}{'p99':>10}{'max':>10}"]
        for name, s in self.summary(window=False).items():
            rows.append(f"{name:<12}{s['n']:>8}{s['mean_ms']:>10.4f}{s['p50_ms']:>10.4f}"
                        f"{s['p99_ms']:>10.4f}{s['max_ms']:>10.4f}")
        if len(rows) == 1:
            rows.append("(no frames)")
        rows.append("times in ms; quantiles are upper bin edges (log bins, <= 12 % wide)")
        return "\n".join(rows)


_T_DET, _T_AVOID, _T_END, _AGE, _T_CM = (QUANTITIES.index(q) for q in (
    "t_det", "t_avoid", "t_end", "frame_age", "t_cm"))
