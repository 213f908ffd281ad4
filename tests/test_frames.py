"""Frame conventions: PX4 quaternions, radar -> body -> NED, line of sight, ego compensation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import MountingConfig
from doa_daemon.pipeline import frames

finite = st.floats(-1.0, 1.0, allow_nan=False)
quaternions = st.tuples(finite, finite, finite, finite).filter(
    lambda q: sum(c * c for c in q) > 1e-3)
vectors = st.tuples(*[st.floats(-20.0, 20.0, allow_nan=False)] * 3)


def rot(q) -> np.ndarray:
    out = np.zeros((3, 3))
    assert frames.rotation_ned_from_body(np.asarray(q, dtype=np.float64), out)
    return out


def hamilton(p, q) -> np.ndarray:
    out = np.zeros(4)
    frames.quaternion_multiply(np.asarray(p, dtype=np.float64),
                               np.asarray(q, dtype=np.float64), out)
    return out


def axis_angle(axis, angle_rad) -> np.ndarray:
    out = np.zeros(4)
    frames.quaternion_from_axis_angle(np.asarray(axis, dtype=np.float64), angle_rad, out)
    return out


# ------------------------------------------------------------- PX4 quaternion conventions
def test_identity_quaternion_is_no_rotation() -> None:
    np.testing.assert_array_equal(rot([1.0, 0.0, 0.0, 0.0]), np.eye(3))


def test_yaw_90_deg_points_the_nose_east() -> None:
    # PX4: yaw about the down axis, positive clockwise seen from above
    r = rot(axis_angle([0, 0, 1], math.radians(90)))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(r @ [0, 1, 0], [-1, 0, 0], atol=1e-15)


def test_pitch_up_raises_the_nose() -> None:
    r = rot(axis_angle([0, 1, 0], math.radians(30)))
    nose = r @ [1, 0, 0]
    np.testing.assert_allclose(nose, [math.cos(math.radians(30)), 0, -0.5], atol=1e-15)


def test_roll_right_lowers_the_right_wing() -> None:
    r = rot(axis_angle([1, 0, 0], math.radians(90)))
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-15)


@settings(deadline=None)  # the first call may load a kernel
@given(quaternions)
def test_rotation_is_proper_and_ignores_scale_and_sign(q) -> None:
    r = rot(q)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(rot(-3.0 * np.asarray(q)), r, atol=1e-12)


def test_hamilton_product_units() -> None:
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(hamilton(i, j), k)
    np.testing.assert_array_equal(hamilton(j, i), -k)
    np.testing.assert_array_equal(hamilton(i, i), [-1.0, 0.0, 0.0, 0.0])


def test_axis_angle_quaternion() -> None:
    np.testing.assert_allclose(axis_angle([0, 0, 2.0], math.pi), [0, 0, 0, 1], atol=1e-16)
    np.testing.assert_allclose(axis_angle([1, 0, 0], 0.0), [1, 0, 0, 0])


@settings(deadline=None)  # the first call may load a kernel
@given(quaternions, quaternions)
def test_rotation_of_a_product_is_the_product_of_rotations(p, q) -> None:
    np.testing.assert_allclose(rot(hamilton(p, q)), rot(p) @ rot(q), atol=1e-12)


@settings(deadline=None)  # the first call may load a kernel
@given(quaternions)
def test_quaternion_round_trip(q) -> None:
    q = np.asarray(q) / np.linalg.norm(q)
    back = np.zeros(4)
    frames.quaternion_from_rotation(rot(q), back)
    assert back[0] >= 0.0
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9  # q and -q agree


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0, 0, 1),
                               (1.0, math.inf, 0.0, 0.0), (1e-9, 0.0, 0.0, 0.0)])
def test_unusable_quaternion_is_refused_and_leaves_the_output(q) -> None:
    out = np.full((3, 3), 7.0)
    assert not frames.rotation_ned_from_body(np.asarray(q, dtype=np.float64), out)
    assert (out == 7.0).all()


# ---------------------------------------------------------------- radar -> body -> NED
def test_default_mounting_looks_forward_upright() -> None:
    r_br, t_b = frames.mounting_arrays(MountingConfig())
    np.testing.assert_array_equal(r_br @ [0, 1, 0], [1, 0, 0])   # boresight -> forward
    np.testing.assert_array_equal(r_br @ [1, 0, 0], [0, 1, 0])   # radar right -> right
    np.testing.assert_array_equal(r_br @ [0, 0, 1], [0, 0, -1])  # radar up -> up
    np.testing.assert_array_equal(t_b, [0, 0, 0])


def test_radar_pose_composes_mounting_attitude_and_position() -> None:
    mount = MountingConfig(offset_body_m=(0.1, 0.0, -0.05))
    r_br, t_b = frames.mounting_arrays(mount)
    q = axis_angle([0, 0, 1], math.radians(90))  # heading east
    pos = np.array([10.0, 20.0, -1.5])
    r_lr = np.zeros((3, 3))
    o_l = np.zeros(3)
    assert frames.radar_pose_ned(r_br, t_b, q, pos, r_lr, o_l)
    np.testing.assert_allclose(r_lr, rot(q) @ r_br, atol=1e-15)
    np.testing.assert_allclose(o_l, [10.0, 20.1, -1.55], atol=1e-12)
    # a point 5 m along the boresight lies 5 m east of the radar
    out = np.zeros((1, 3))
    frames.transform_points(r_lr, o_l, np.array([[0.0, 5.0, 0.0]]), 1, out)
    np.testing.assert_allclose(out[0], [10.0, 25.1, -1.55], atol=1e-12)


def test_radar_pose_refuses_a_non_finite_position() -> None:
    r_br, t_b = frames.mounting_arrays(MountingConfig())
    assert not frames.radar_pose_ned(r_br, t_b, np.array([1.0, 0, 0, 0]),
                                     np.array([0.0, math.nan, 0.0]), np.zeros((3, 3)),
                                     np.zeros(3))


@settings(deadline=None)  # the first call may load a kernel
@given(quaternions, vectors, st.lists(vectors, min_size=1, max_size=20))
def test_transform_round_trip(q, origin, pts) -> None:
    r = rot(q)
    o = np.asarray(origin)
    p = np.asarray(pts, dtype=np.float64)
    fwd = np.zeros_like(p)
    back = np.zeros_like(p)
    frames.transform_points(r, o, p, len(p), fwd)
    np.testing.assert_allclose(fwd, p @ r.T + o, atol=1e-9)
    frames.inverse_transform_points(r, o, fwd, len(p), back)
    np.testing.assert_allclose(back, p, atol=1e-9)


def test_transform_reads_float32_points() -> None:
    p = np.array([[1.5, 2.25, -0.5, 9.0]], dtype=np.float32)
    out = np.zeros((1, 3))
    frames.transform_points(np.eye(3), np.zeros(3), p, 1, out)
    np.testing.assert_array_equal(out[0], [1.5, 2.25, -0.5])


# ----------------------------------------------------- line of sight, radial velocity
@settings(deadline=None)  # the first call may load a kernel
@given(quaternions, vectors)
def test_line_of_sight_is_the_rotated_unit_direction(q, p) -> None:
    r = rot(q)
    rng, ux, uy, uz = frames.line_of_sight(r, *p)
    norm = float(np.linalg.norm(p))
    assert rng == pytest.approx(norm)
    if norm > 1e-9:
        np.testing.assert_allclose([ux, uy, uz], r @ np.asarray(p) / norm, atol=1e-12)


def test_line_of_sight_of_the_origin_is_zero() -> None:
    assert frames.line_of_sight(np.eye(3), 0.0, 0.0, 0.0) == (0.0, 0.0, 0.0, 0.0)


@settings(deadline=None)  # the first call may load a kernel
@given(quaternions, vectors, vectors, vectors)
def test_ego_compensation_leaves_the_points_own_motion(q, p_radar, v_ego, v_point) -> None:
    """TI's v_r = u . (v_point - v_radar); compensated it is u . v_point."""
    r = rot(q)
    rng, ux, uy, uz = frames.line_of_sight(r, *p_radar)
    if rng < 1e-6:
        return
    u = np.array([ux, uy, uz])
    v_ego = np.asarray(v_ego)
    v_point = np.asarray(v_point)
    v_r = frames.radial_velocity(u, v_point, v_ego)
    assert v_r == pytest.approx(u @ (v_point - v_ego), abs=1e-9)
    comp = frames.ego_compensated_radial_velocity(v_r, ux, uy, uz, v_ego)
    assert comp == pytest.approx(u @ v_point, abs=1e-9)
    # a static point: measured -u . v_ego, compensated zero
    static = frames.radial_velocity(u, np.zeros(3), v_ego)
    assert frames.ego_compensated_radial_velocity(static, ux, uy, uz, v_ego) == (
        pytest.approx(0.0, abs=1e-9))


def test_approaching_point_has_negative_radial_velocity() -> None:
    # a point on the boresight coming towards a radar at rest: range shrinks
    _, ux, uy, uz = frames.line_of_sight(np.eye(3), 0.0, 4.0, 0.0)
    assert frames.radial_velocity(np.array([ux, uy, uz]), np.array([0.0, -3.0, 0.0]),
                                  np.zeros(3)) == -3.0


# --------------------------------------------------------------------- spherical
@settings(max_examples=200, deadline=None)
@given(st.floats(0.1, 30.0), st.floats(-3.0, 3.0), st.floats(-1.4, 1.4))
def test_spherical_round_trip_and_jacobian(r, az, el) -> None:
    p = np.zeros(3)
    frames.radar_from_spherical(r, az, el, p)
    np.testing.assert_allclose(frames.spherical_from_radar(*p), (r, az, el), atol=1e-9)
    jac = np.zeros((3, 3))
    frames.spherical_jacobian(r, az, el, jac)
    h = 1e-6
    for k, (dr, da, de) in enumerate(((h, 0, 0), (0, h, 0), (0, 0, h))):
        hi = np.zeros(3)
        lo = np.zeros(3)
        frames.radar_from_spherical(r + dr, az + da, el + de, hi)
        frames.radar_from_spherical(r - dr, az - da, el - de, lo)
        np.testing.assert_allclose(jac[:, k], (hi - lo) / (2 * h), atol=1e-6 * max(r, 1))


def test_ti_spherical_convention() -> None:
    p = np.zeros(3)
    frames.radar_from_spherical(2.0, math.radians(90), 0.0, p)   # azimuth +90: right
    np.testing.assert_allclose(p, [2.0, 0.0, 0.0], atol=1e-15)
    frames.radar_from_spherical(2.0, 0.0, math.radians(90), p)   # elevation +90: up
    np.testing.assert_allclose(p, [0.0, 0.0, 2.0], atol=1e-15)
