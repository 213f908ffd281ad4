"""Stage timing and histograms."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from doa_daemon.pipeline.latency import STAGES, HistogramBank, StageTimes


def test_stage_sums_follow_the_paper() -> None:
    st_ = StageTimes()
    for i, name in enumerate(STAGES):
        st_.set(name, (i + 1) * 1000)
    assert st_.t_det_ns == (1 + 2 + 3 + 4) * 1000
    assert st_.t_avoid_ns == (5 + 6 + 7) * 1000
    assert st_.t_end_ns == 28_000
    st_.reset()
    assert st_.t_end_ns == 0 and st_.get("tracker") == -1


@given(st.lists(st.integers(1, 10**9), min_size=1, max_size=300),
       st.floats(0.01, 1.0))
def test_quantile_is_never_optimistic_by_more_than_a_bin(values, q) -> None:
    bank = HistogramBank(3)
    row = np.full(3, -1, dtype=np.int64)
    for v in values:
        row[1] = v
        bank.record(row)
    exact = float(np.quantile(np.array(values), q, method="inverted_cdf"))
    got = bank.quantile_ns(1, q)
    assert got >= exact * (1 - 1e-12)
    assert got <= max(exact * 10 ** (1 / 20) * 1.0001, bank.edges_ns[0])
    assert bank.count(1) == len(values) and bank.max_ns(1) == max(values)
    assert bank.count(0) == bank.count(2) == 0

