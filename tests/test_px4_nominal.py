"""Nominal path: hold and waypoints as closed-form functions of time, bounded a_nom."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from doa_daemon.config import Px4Config
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.px4.nominal import NominalController, yaw_from_quaternion


def _ego(pos=(0.0, 0.0, -1.5), vel=(0.0, 0.0, 0.0), yaw=0.3) -> EgoState:
    e = EgoState()
    e.assign(pos, vel, (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)), 1)
    return e


def test_hold_pulls_back_to_the_anchor_and_keeps_heading() -> None:
    nc = NominalController(Px4Config())
    ego = _ego()
    nc.anchor(ego, 10.0)
    assert math.isclose(nc.yaw_sp_rad, 0.3)
    ego.pos_ned_m[:] = (0.0, 0.5, -1.0)  # pushed right and 0.5 m down... up (NED)
    nc.update(ego, 11.0)
    a = nc.accel_nominal_ned_mps2
    assert a[1] < 0 and a[2] < 0 and math.isclose(a[0], 0.0, abs_tol=1e-12)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (0, 0, -1.5))


def test_waypoints_at_cruise_speed_then_hold_last() -> None:
    cfg = dataclasses.replace(Px4Config(), nominal="waypoints", cruise_speed_mps=1.0,
                              waypoints_ned_m=((2.0, 0.0, -1.5), (2.0, 2.0, -1.5)))
    nc = NominalController(cfg)
    nc.anchor(_ego(), 0.0)
    nc.setpoint_at(1.0)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (1.0, 0.0, -1.5))
    np.testing.assert_allclose(nc.vel_sp_ned_mps, (1.0, 0.0, 0.0))
    nc.setpoint_at(3.0)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (2.0, 1.0, -1.5))
    nc.setpoint_at(100.0)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (2.0, 2.0, -1.5))
    np.testing.assert_allclose(nc.vel_sp_ned_mps, 0.0)


@given(st.lists(st.floats(0, 50), min_size=2, max_size=20))
def test_setpoint_is_a_function_of_time_only(times) -> None:
    """Property: evaluation order does not change the setpoint (replay determinism)."""
    cfg = dataclasses.replace(Px4Config(), nominal="waypoints",
                              waypoints_ned_m=((3.0, 1.0, -2.0), (-1.0, 4.0, -1.0)))
    a, b = NominalController(cfg), NominalController(cfg)
    a.anchor(_ego(), 0.0)
    b.anchor(_ego(), 0.0)
    for t in times:
        a.setpoint_at(t)
    b.setpoint_at(times[-1])
    assert a.pos_sp_ned_m.tobytes() == b.pos_sp_ned_m.tobytes()


@given(st.tuples(*[st.floats(-1e6, 1e6)] * 3), st.tuples(*[st.floats(-1e3, 1e3)] * 3))
def test_nominal_acceleration_is_bounded(pos, vel) -> None:
    cfg = Px4Config()
    nc = NominalController(cfg)
    nc.anchor(_ego(), 0.0)
    nc.update(_ego(pos, vel), 1.0)
    assert np.linalg.norm(nc.accel_nominal_ned_mps2) <= cfg.nominal_accel_limit_mps2 + 1e-9


def test_yaw_from_quaternion() -> None:
    for yaw in (-3.0, -1.0, 0.0, 0.7, 3.1):
        q = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
        assert math.isclose(yaw_from_quaternion(q), yaw, abs_tol=1e-12)


def _path(nc: NominalController, t0: float, t1: float, dt: float = 0.01) -> np.ndarray:
    out = []
    for t in np.arange(t0, t1, dt):
        nc.setpoint_at(float(t))
        out.append(nc.pos_sp_ned_m.copy())
    return np.array(out)


def test_after_a_manoeuvre_the_hold_resumes_from_rest_at_cruise_speed() -> None:
    """Resume: the target stays where the vehicle came to rest for resume_hold_s, then
    leads back to the hold point at the cruise speed: it never jumps across the room."""
    cfg = dataclasses.replace(Px4Config(), cruise_speed_mps=1.0, resume_hold_s=0.5)
    nc = NominalController(cfg)
    nc.anchor(_ego(), 0.0)
    rest = (0.5, -2.0, -1.5)
    nc.resume(_ego(pos=rest), 3.0)
    path = _path(nc, 3.0, 8.0)
    np.testing.assert_allclose(path[0], rest)
    np.testing.assert_allclose(path[49], rest)                    # held for 0.5 s
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert step.max() <= cfg.cruise_speed_mps * 0.01 + 1e-9        # at most cruise speed
    np.testing.assert_allclose(path[-1], (0.0, 0.0, -1.5))        # back at the hold point
    back = 3.0 + 0.5 + math.hypot(0.5, 2.0) / cfg.cruise_speed_mps
    nc.setpoint_at(back + 0.01)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (0.0, 0.0, -1.5))
    assert math.isclose(nc.yaw_sp_rad, 0.3)                       # heading kept


def test_a_resumed_waypoint_path_rejoins_where_its_setpoint_had_got_to() -> None:
    cfg = dataclasses.replace(Px4Config(), nominal="waypoints", cruise_speed_mps=1.0,
                              resume_hold_s=0.0,
                              waypoints_ned_m=((4.0, 0.0, -1.5), (4.0, 4.0, -1.5)))
    nc = NominalController(cfg)
    nc.anchor(_ego(), 0.0)
    # dodged at t = 2 s (setpoint at (2, 0)); came to rest at (2.5, 1.0) at t = 3 s, when
    # the setpoint had reached (3, 0)
    nc.resume(_ego(pos=(2.5, 1.0, -1.5)), 3.0)
    nc.setpoint_at(3.0)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (2.5, 1.0, -1.5))
    leg = math.hypot(0.5, 1.0)
    nc.setpoint_at(3.0 + leg)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (3.0, 0.0, -1.5), atol=1e-9)
    nc.setpoint_at(3.0 + leg + 1.0)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (4.0, 0.0, -1.5), atol=1e-9)
    nc.setpoint_at(100.0)
    np.testing.assert_allclose(nc.pos_sp_ned_m, (4.0, 4.0, -1.5))
    # and a fresh anchor forgets the resumed path: from (1, 1) 3 m along the first leg
    nc.anchor(_ego(pos=(1.0, 1.0, -1.5)), 200.0)
    nc.setpoint_at(200.0 + math.hypot(3.0, 1.0))
    np.testing.assert_allclose(nc.pos_sp_ned_m, (4.0, 0.0, -1.5), atol=1e-9)


@given(rest=st.tuples(st.floats(-5, 5), st.floats(-5, 5)), t=st.floats(0, 20),
       hold=st.floats(0, 2), speed=st.floats(0.2, 3.0))
def test_property_a_resumed_target_moves_at_most_at_cruise_speed(rest, t, hold, speed):
    cfg = dataclasses.replace(Px4Config(), cruise_speed_mps=speed, resume_hold_s=hold,
                              nominal="waypoints",
                              waypoints_ned_m=((3.0, 1.0, -2.0), (-1.0, 4.0, -1.0)))
    nc = NominalController(cfg)
    nc.anchor(_ego(), 0.0)
    nc.resume(_ego(pos=(*rest, -1.5)), t)
    path = _path(nc, t, t + 15.0, 0.05)
    assert np.all(np.isfinite(path))
    np.testing.assert_allclose(path[0], (*rest, -1.5))
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).max() <= speed * 0.05 + 1e-9


@given(times=st.lists(st.floats(0.0, 3.0), min_size=1, max_size=12),
       spots=st.lists(st.tuples(st.floats(-4, 4), st.floats(-4, 4)), min_size=12,
                      max_size=12),
       waypoints=st.sampled_from([(), ((3.0, 1.0, -2.0),),
                                  ((3.0, 1.0, -2.0), (-1.0, 4.0, -1.0))]))
def test_property_resumes_upon_resumes_keep_to_the_path(times, spots, waypoints) -> None:
    """A dodge during the way back from a dodge, and again: the path never grows beyond
    its buffer, the target never moves faster than the cruise speed, and it ends where
    the path ends."""
    cfg = dataclasses.replace(Px4Config(), nominal="waypoints" if waypoints else "hold",
                              waypoints_ned_m=waypoints, cruise_speed_mps=1.0)
    nc = NominalController(cfg)
    nc.anchor(_ego(), 0.0)
    t = 0.0
    for dt, (n, e) in zip(times, spots, strict=False):
        t += dt
        nc.resume(_ego(pos=(n, e, -1.5)), t)
        path = _path(nc, t, t + dt + 0.05, 0.05)
        assert np.linalg.norm(np.diff(path, axis=0), axis=1).max(initial=0.0) <= 0.05 + 1e-9
    nc.setpoint_at(t + 100.0)
    end = waypoints[-1] if waypoints else (0.0, 0.0, -1.5)
    np.testing.assert_allclose(nc.pos_sp_ned_m, end, atol=1e-9)
