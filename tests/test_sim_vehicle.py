"""Vehicle model: exact double integrator with dead time; PX4 SITL step-response fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.sim.vehicle import (
    DOUBLE_INTEGRATOR,
    GRAVITY_MPS2,
    PX4_SITL,
    Vehicle,
    VehicleParams,
    time_to_displace_s,
)


def _step_marks(params: VehicleParams, accel: float, seconds: float = 1.2) -> dict[str, float]:
    v = Vehicle(params)
    v.command((0.0, accel, 0.0))
    marks: dict[str, float] = {"peak": 0.0}
    for k in range(1, int(seconds / params.step_s) + 1):
        v.advance(params.step_s)
        t = k * params.step_s
        marks["peak"] = max(marks["peak"], float(v.acc[1]))
        tilt_equivalent = GRAVITY_MPS2 * math.tan(v.tilt_rad)
        for name, hit in (("tilt_eq>0.5", tilt_equivalent > 0.5), ("y>0.8", v.pos[1] >= 0.8)):
            if hit and name not in marks:
                marks[name] = t
    return marks


def test_px4_sitl_fit_reproduces_the_measured_response() -> None:
    # notes/px4-offboard.md (2026-12-14), the daemon's 15 m/s^2 lateral command from
    # hover: first response (tilt-equivalent 0.5 m/s^2) after 85-92 ms, peak lateral
    # acceleration about 6 m/s^2, 0.8 m sideways after 0.72 s (p10-p90 0.67-0.75 s);
    # a 5 m/s^2 command peaks at about 3.5 m/s^2
    marks = _step_marks(PX4_SITL, 15.0)
    assert 0.080 <= marks["tilt_eq>0.5"] <= 0.095
    assert marks["peak"] == pytest.approx(6.0, abs=0.5)
    assert 0.67 <= marks["y>0.8"] <= 0.75
    assert _step_marks(PX4_SITL, 5.0)["peak"] == pytest.approx(3.5, abs=0.3)


def test_drag_limits_the_speed() -> None:
    p = VehicleParams(dead_time_s=0.0, a_max_mps2=8.0, drag_per_s=2.0)
    v = Vehicle(p)
    v.command((0.0, 8.0, 0.0))
    v.advance(5.0)
    assert v.vel[1] == pytest.approx(4.0, rel=1e-3)     # terminal speed a_max / c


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
    # PX4 SITL: a 15 m/s^2 dodge of 0.8 m takes ~0.73 s, 0.34 s more than the ideal
    assert time_to_displace_s(PX4_SITL, 15.0, 0.8) == pytest.approx(0.73, abs=0.01)


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="step_s"):
        VehicleParams(step_s=0.0)
    with pytest.raises(ValueError, match="dead_time_s"):
        VehicleParams(dead_time_s=-0.01)
