"""Vehicle model: exact double integrator with dead time; PX4 SITL step-response fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.sim.vehicle import (
    DOUBLE_INTEGRATOR,
    PX4_SITL,
    Vehicle,
    VehicleParams,
    effective_lag_s,
    time_to_displace_s,
)


def _step_marks(params: VehicleParams, accel: float, seconds: float = 0.6) -> dict[str, float]:
    v = Vehicle(params)
    v.command((0.0, accel, 0.0))
    marks: dict[str, float] = {}
    for k in range(1, int(seconds / params.step_s) + 1):
        v.advance(params.step_s)
        t = k * params.step_s
        for name, hit in (("a>0.5", v.acc[1] > 0.5), ("a>2.5", v.acc[1] > 2.5),
                          ("tilt>20deg", v.tilt_rad > math.radians(20.0))):
            if hit and name not in marks:
                marks[name] = t
    return marks


def test_px4_sitl_fit_reproduces_the_measured_step_response() -> None:
    # notes/px4-offboard.md, +5 m/s^2 lateral step from hover: > 0.5 m/s^2 after about
    # 100 ms, > 2.5 m/s^2 after about 250 ms, > 20 deg tilt after about 330 ms
    marks = _step_marks(PX4_SITL, 5.0)
    assert marks["a>0.5"] == pytest.approx(0.100, abs=0.015)
    assert marks["a>2.5"] == pytest.approx(0.250, abs=0.015)
    assert marks["tilt>20deg"] == pytest.approx(0.330, abs=0.015)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 0.12), st.floats(1.0, 15.0), st.floats(0.0, 0.5))
def test_double_integrator_is_exact_after_the_dead_time(dead: float, accel: float,
                                                         t_after: float) -> None:
    p = DOUBLE_INTEGRATOR.with_dead_time(dead)
    v = Vehicle(p, vel_ned_mps=(1.0, 0.0, 0.0))
    v.command((0.0, accel, -accel))
    n_dead = round(dead / p.step_s)
    v.advance((n_dead + round(t_after / p.step_s)) * p.step_s)
    t_total = (n_dead + round(t_after / p.step_s)) * p.step_s
    t_acc = t_total - n_dead * p.step_s
    assert v.pos[0] == pytest.approx(t_total)
    assert v.pos[1] == pytest.approx(0.5 * accel * t_acc ** 2, abs=1e-9)
    assert v.pos[2] == pytest.approx(-0.5 * accel * t_acc ** 2, abs=1e-9)
    assert v.vel[1] == pytest.approx(accel * t_acc, abs=1e-9)


def test_horizontal_acceleration_is_limited_to_a_max() -> None:
    v = Vehicle(VehicleParams(dead_time_s=0.0))
    v.command((30.0, 40.0, 0.0))
    v.advance(0.01)
    assert np.hypot(v.acc[0], v.acc[1]) == pytest.approx(15.0)
    assert v.acc[0] / v.acc[1] == pytest.approx(0.75)


def test_the_lag_costs_evasion_time() -> None:
    di = DOUBLE_INTEGRATOR.with_dead_time(0.1)
    assert time_to_displace_s(di, 15.0, 0.8) == pytest.approx(0.1 + math.sqrt(2 * 0.8 / 15),
                                                              abs=0.002)
    assert effective_lag_s(di, 15.0, 0.8) == pytest.approx(0.0, abs=0.002)
    # PX4 SITL: a 15 m/s^2 dodge of 0.8 m takes ~0.76 s, 0.37 s more than the ideal
    assert time_to_displace_s(PX4_SITL, 15.0, 0.8) == pytest.approx(0.756, abs=0.01)
    assert effective_lag_s(PX4_SITL, 15.0, 0.8) == pytest.approx(0.367, abs=0.01)


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="step_s"):
        VehicleParams(step_s=0.0)
    with pytest.raises(ValueError, match="dead_time_s"):
        VehicleParams(dead_time_s=-0.01)
