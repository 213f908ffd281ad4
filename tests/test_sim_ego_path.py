"""PX4's ego streams as the simulations deliver them (sim/ego_path.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from doa_daemon.sim.ego_path import (
    PERFECT_EGO_PATH,
    PX4_EGO_PATH,
    EgoFault,
    EgoPath,
    EgoPathParams,
)

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _fly(params: EgoPathParams, seconds: float = 2.0, speed=(0.0, 2.0, 0.0), seed=1):
    """A vehicle flying east at 2 m/s: every delivered sample, in delivery order."""
    path = EgoPath(params, seed=seed)
    v = np.asarray(speed, dtype=float)
    out = []
    for k in range(int(seconds / 0.001)):
        t = k * 0.001
        path.record(t, v * t, v, LEVEL)
        out += path.due(t)
    return out


def test_the_streams_come_at_px4s_rates_stamped_and_late_by_the_link() -> None:
    samples = _fly(PX4_EGO_PATH)
    pos = [s for s in samples if s.kind == "position"]
    att = [s for s in samples if s.kind == "attitude"]
    assert len(pos) / 2.0 == pytest.approx(88.0, abs=2)
    assert len(att) / 2.0 == pytest.approx(199.0, abs=2)
    delays = np.array([s.t_deliver_s - s.t_stamp_s for s in samples])
    p = PX4_EGO_PATH
    assert delays.min() >= p.link_delay_s - 1e-9
    assert delays.max() <= p.link_delay_s + p.link_jitter_s + 0.0011    # 1 ms grid
    for stream in (pos, att):                       # a serial link does not reorder
        t = [s.t_deliver_s for s in stream]
        assert t == sorted(t)
    err = np.array([s.pos - np.array([0.0, 2.0, 0.0]) * s.t_stamp_s for s in pos])
    assert err.std() == pytest.approx(p.position_noise_m, rel=0.2)


def test_the_perfect_path_is_the_truth_at_once() -> None:
    samples = _fly(PERFECT_EGO_PATH, seconds=0.1)
    for s in samples:
        assert 0.0 <= s.t_deliver_s - s.t_stamp_s < 0.001    # within the physics step
        if s.kind == "position":
            np.testing.assert_allclose(s.pos, np.array([0.0, 2.0, 0.0]) * s.t_stamp_s,
                                       atol=1e-12)


def test_a_lag_fault_reports_the_past_as_now() -> None:
    params = EgoPathParams(position_noise_m=0.0, velocity_noise_mps=0.0,
                           faults=(EgoFault("lag", 0.5, 1.5, lag_s=0.4),))
    pos = [s for s in _fly(params) if s.kind == "position"]
    for s in pos:
        lag = 0.4 if 0.5 <= s.t_stamp_s < 1.5 else 0.0
        assert s.pos[1] == pytest.approx(2.0 * (s.t_stamp_s - lag), abs=1e-9)


def test_a_frozen_fault_repeats_its_first_values_and_a_bias_adds_to_the_velocity() -> None:
    params = EgoPathParams(position_noise_m=0.0, velocity_noise_mps=0.0,
                           faults=(EgoFault("frozen", 0.5, 1.0),
                                   EgoFault("velocity_bias", 1.2, 1.4,
                                            bias_mps=(0.5, 0.0, 0.0))))
    pos = [s for s in _fly(params) if s.kind == "position"]
    frozen = [s for s in pos if 0.5 <= s.t_stamp_s < 1.0]
    assert len({float(s.pos[1]) for s in frozen}) == 1
    assert frozen[0].pos[1] == pytest.approx(2.0 * frozen[0].t_stamp_s, abs=1e-9)
    biased = [s for s in pos if 1.2 <= s.t_stamp_s < 1.4]
    assert all(s.vel[0] == pytest.approx(0.5) for s in biased)
    after = [s for s in pos if s.t_stamp_s >= 1.0]
    assert after[0].pos[1] == pytest.approx(2.0 * after[0].t_stamp_s, abs=1e-9)


def test_a_fault_must_name_its_kind_and_last() -> None:
    with pytest.raises(ValueError, match="one of lag"):
        EgoFault("stale", 0.0, 1.0)
    with pytest.raises(ValueError, match="after start_s"):
        EgoFault("lag", 1.0, 1.0)
    assert PX4_EGO_PATH.lagging(0.1).longest_lag_s == pytest.approx(0.1)
    assert math.isinf(PX4_EGO_PATH.lagging(0.1).faults[0].end_s)
