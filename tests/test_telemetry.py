"""Latency statistics: the quantities, MAVLink names, the replay table."""

from __future__ import annotations

from doa_daemon.pipeline.latency import STAGES, StageTimes
from doa_daemon.telemetry import MAVLINK_KEYS, QUANTITIES, LatencyStats


def test_every_quantity_has_a_short_mavlink_name() -> None:
    assert set(MAVLINK_KEYS) == set(QUANTITIES)
    assert all(len(f"{k}_p99") <= 10 for k in MAVLINK_KEYS.values())


def test_window_and_total() -> None:
    stats = LatencyStats()
    st = StageTimes()
    for i, name in enumerate(STAGES):
        st.set(name, 1000 * (i + 1))
    for _ in range(10):
        stats.record_frame(st, frame_age_ns=2000)
    stats.record_command(500_000)
    stats.start_publication()
    assert stats.summary(window=True) == {}            # a new window started
    published = dict(stats.published_row(i) for i in range(len(QUANTITIES)))
    values = dict(v for name, fig in published.items() if fig
                  for v in stats.mavlink_values(name, fig))
    assert values["tend_max"] == 28_000 / 1e6
    assert values["tcm_p50"] >= 0.5 and values["age_p99"] >= 0.002
    summary = stats.summary(window=False)
    assert summary["t_det"]["n"] == 10 and summary["t_cm"]["n"] == 1
    table = stats.table()
    assert "clustering" in table and "t_end" in table


def test_stages_not_run_are_not_recorded() -> None:
    stats = LatencyStats()
    st = StageTimes()
    st.set("tracker", 5000)
    stats.record_frame(st, frame_age_ns=-1)
    summary = stats.summary()
    assert "clustering" not in summary and "frame_age" not in summary
    assert summary["t_det"]["max_ms"] == 0.005
