"""The ego state's history: the pose at a radar frame's measurement time (pipeline/ego.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.pipeline.ego import EgoHistory, EgoState


def _q(yaw: float, roll: float = 0.0) -> np.ndarray:
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    return np.array([cy * cr, cy * sr, sy * sr, sy * cr])   # yaw after roll (ZYX, no pitch)


def _fill(hist: EgoHistory, pos_times_s, att_times_s, vel=(2.0, -1.0, 0.0), yaw_rate=1.0):
    """A vehicle at constant velocity turning at constant yaw rate; samples of each
    stream at their own times (each stamped with its validity time)."""
    ego = EgoState()
    events = sorted([(t, "pos") for t in pos_times_s] + [(t, "att") for t in att_times_s])
    for t, kind in events:
        ns = int(round(t * 1e9))
        if kind == "pos":
            p = np.asarray(vel) * t
            ego.set_position(*p, *vel, ns + 5_000_000, valid_ns=ns)   # arrives 5 ms late
        else:
            ego.set_attitude(*_q(yaw_rate * t), ns + 3_000_000, valid_ns=ns)
        hist.push(ego)


def test_the_pose_between_samples_is_interpolated() -> None:
    hist = EgoHistory(16)
    _fill(hist, np.arange(0.0, 0.1, 1 / 90), np.arange(0.0, 0.1, 1 / 200))
    out = EgoState()
    t = 0.0537
    assert hist.at(int(t * 1e9), out)
    assert out.pos_ned_m == pytest.approx([2.0 * t, -1.0 * t, 0.0], abs=1e-9)
    assert out.vel_ned_mps == pytest.approx([2.0, -1.0, 0.0])
    q = out.q_ned_from_body
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert abs(abs(q @ _q(1.0 * t)) - 1.0) < 1e-6       # nlerp at 200 Hz: within 1e-6
    assert hist.extrapolated == 0


def test_after_the_newest_sample_the_position_moves_on_for_at_most_the_limit() -> None:
    hist = EgoHistory(16, max_extrapolation_s=0.05)
    _fill(hist, [0.0, 0.01], [0.0, 0.01])
    out = EgoState()
    hist.at(int(0.03 * 1e9), out)
    assert out.pos_ned_m == pytest.approx([0.06, -0.03, 0.0])
    hist.at(int(1.0 * 1e9), out)                         # long after: capped at 50 ms
    assert out.pos_ned_m == pytest.approx([2.0 * 0.06, -0.06, 0.0])
    assert hist.extrapolated == 2
    assert abs(out.q_ned_from_body @ _q(0.01)) == pytest.approx(1.0)   # attitude held


def test_before_the_oldest_sample_and_out_of_order_samples() -> None:
    hist = EgoHistory(4)
    _fill(hist, np.arange(0.0, 0.1, 0.01), np.arange(0.0, 0.1, 0.01))
    out = EgoState()
    hist.at(0, out)                                   # the ring holds 0.06..0.09 only
    assert out.pos_ned_m == pytest.approx([0.12, -0.06, 0.0])
    ego = EgoState()
    ego.set_position(9.0, 9.0, 9.0, 0, 0, 0, 1, valid_ns=int(0.05e9))   # older: ignored
    hist.push(ego)
    hist.at(int(0.09e9), out)
    assert out.pos_ned_m == pytest.approx([0.18, -0.09, 0.0])


def test_without_a_sample_of_each_stream_there_is_no_pose() -> None:
    hist = EgoHistory(4)
    out = EgoState()
    assert not hist.at(0, out)
    _fill(hist, [0.0], [])
    assert not hist.at(0, out)


def test_the_attitude_takes_the_shorter_arc() -> None:
    """q and -q are the same attitude: a sign flip between samples must not swing the
    interpolation through the long way round."""
    hist = EgoHistory(4)
    ego = EgoState()
    ego.set_position(0, 0, 0, 0, 0, 0, 1, valid_ns=0)
    ego.set_attitude(*_q(0.1), 1, valid_ns=0)
    hist.push(ego)
    ego.set_attitude(*(-_q(0.2)), 2, valid_ns=10_000_000)
    hist.push(ego)
    out = EgoState()
    hist.at(5_000_000, out)
    assert abs(out.q_ned_from_body @ _q(0.15)) == pytest.approx(1.0, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(yaw0=st.floats(-3.0, 3.0), rate=st.floats(-8.0, 8.0), roll=st.floats(-0.6, 0.6),
       w=st.floats(0.0, 1.0))
def test_property_nlerp_is_within_a_microradian_of_slerp_at_200_hz(yaw0, rate, roll, w) -> None:
    """Cross-check against SciPy's spherical interpolation (Rotation, Slerp): between
    200 Hz samples of a vehicle turning at up to 8 rad/s, the two agree to 1e-6 rad."""
    from scipy.spatial.transform import Rotation, Slerp

    q0, q1 = _q(yaw0, roll), _q(yaw0 + rate * 0.005, roll)
    hist = EgoHistory(4)
    ego = EgoState()
    ego.set_position(0, 0, 0, 0, 0, 0, 1, valid_ns=0)
    ego.set_attitude(*q0, 1, valid_ns=0)
    hist.push(ego)
    ego.set_attitude(*q1, 2, valid_ns=5_000_000)
    hist.push(ego)
    out = EgoState()
    hist.at(int(round(w * 5_000_000)), out)
    rots = Rotation.from_quat(np.array([q0, q1])[:, [1, 2, 3, 0]])      # scipy: x, y, z, w
    ref = Slerp([0.0, 1.0], rots)(int(round(w * 5_000_000)) / 5_000_000)
    got = Rotation.from_quat(out.q_ned_from_body[[1, 2, 3, 0]])
    assert (ref.inv() * got).magnitude() < 1e-6
