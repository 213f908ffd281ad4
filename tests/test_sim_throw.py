"""Throws: aim geometry, exact miss distance, ballistic aiming."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.sim.throw import Throw, random_throw, throw_at

G = 9.80665


@settings(max_examples=200, deadline=None)
@given(st.floats(2.0, 10.0), st.floats(0.0, 1.9), st.floats(0.0, 2 * math.pi),
       st.floats(1.0, 12.0), st.floats(-math.pi, math.pi), st.floats(-0.5, 0.5))
def test_straight_throw_passes_at_the_chosen_miss_distance(dist, miss_frac, angle, speed,
                                                            az, el) -> None:
    start = dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                             -math.sin(el)])
    target = np.array([0.2, -0.1, 0.3])
    miss = miss_frac * dist / 2
    th = throw_at(target, start + target, speed, miss_m=miss, miss_angle_rad=angle)
    t_ca, d_ca = th.closest_approach(target)
    assert d_ca == pytest.approx(miss, abs=1e-9)
    assert th.speed_mps == pytest.approx(speed)
    assert t_ca == pytest.approx(math.sqrt(dist ** 2 - miss ** 2) / speed)


def test_miss_angle_zero_is_the_throwers_right() -> None:
    # thrown from the north towards the origin: its right-hand side is west (-E)
    th = throw_at(np.zeros(3), (5.0, 0.0, 0.0), 5.0, miss_m=1.0, miss_angle_rad=0.0)
    t_ca, _ = th.closest_approach(np.zeros(3))
    p = th.position(t_ca)
    assert np.linalg.norm(p) == pytest.approx(1.0)
    assert p[1] < -0.95 and p[2] == pytest.approx(0.0, abs=1e-12)
    up = throw_at(np.zeros(3), (5.0, 0.0, 0.0), 5.0, miss_m=1.0, miss_angle_rad=math.pi / 2)
    p = up.position(up.closest_approach(np.zeros(3))[0])
    assert p[2] < -0.95 and p[1] == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(7.5, 12.0), st.floats(-0.3, 0.3))
def test_ballistic_throw_reaches_the_target(speed, az) -> None:
    start = np.array([5 * math.cos(az), 5 * math.sin(az), 0.0])
    th = throw_at(np.zeros(3), start, speed, gravity_mps2=G)
    assert th.speed_mps == pytest.approx(speed)
    _, d = th.closest_approach(np.zeros(3))
    assert d < 0.01                      # 1 ms sampling of a ~8 m/s ball


def test_ballistic_throw_that_cannot_reach_raises() -> None:
    with pytest.raises(ValueError, match="cannot reach"):
        throw_at(np.zeros(3), (5.0, 0.0, 0.0), 3.0, gravity_mps2=G)


def test_position_and_velocity_before_and_after_release() -> None:
    th = Throw(np.array([5.0, 0.0, -1.0]), np.array([-4.0, 0.0, -2.0]), G, t0_s=1.0)
    assert np.array_equal(th.position(0.5), [5.0, 0.0, -1.0])
    assert np.array_equal(th.velocity(0.5), [0.0, 0.0, 0.0])
    p = th.position(1.5)
    assert p == pytest.approx([3.0, 0.0, -1.0 - 1.0 + 0.5 * G * 0.25])
    assert th.velocity(1.5) == pytest.approx([-4.0, 0.0, -2.0 + G * 0.5])


def test_random_throw_is_seeded_and_in_range() -> None:
    a = random_throw(np.random.default_rng(5), np.zeros(3), miss_m=3.0)
    b = random_throw(np.random.default_rng(5), np.zeros(3), miss_m=3.0)
    assert np.array_equal(a.velocity_ned_mps, b.velocity_ned_mps)
    assert np.linalg.norm(a.start_ned_m) == pytest.approx(5.0)
    assert 3.0 <= a.speed_mps <= 8.4
    assert a.closest_approach(np.zeros(3))[1] == pytest.approx(3.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"miss_m": 6.0}, "miss distance"),
    ({"miss_m": -1.0}, "miss distance"),
])
def test_bad_aims_raise(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        throw_at(np.zeros(3), (5.0, 0.0, 0.0), 5.0, **kwargs)
    with pytest.raises(ValueError, match="coincide"):
        throw_at(np.zeros(3), np.zeros(3), 5.0)
