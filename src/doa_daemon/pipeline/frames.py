"""Radar, body and local-NED frames: the one place that defines the conventions.

Frames (docs/architecture.md, "Frames and conventions"):

* Radar frame R (TI): x across (azimuth, to the right looking out of the radar),
  y along boresight, z up. A point is (x, y, z, v_r) with the radial velocity
  v_r = u . (v_point - v_radar), u = p_R / |p_R|, positive when the range grows.
  Spherical coordinates as TI's demos write them::

      x = r cos(el) sin(az),   y = r cos(el) cos(az),   z = r sin(el)

* Body frame B: FRD (x forward, y right, z down), as PX4.
  p_B = R_br p_R + t_b  (``mounting.rotation_body_from_radar``, ``mounting.offset_body_m``).
* Local frame L: NED, as PX4's LOCAL_POSITION_NED. p_L = R(q) p_B + p_ego with
  q = (w, x, y, z) from ATTITUDE_QUATERNION, the Hamilton quaternion that rotates
  body vectors into NED (PX4 ``matrix::Dcm(Quaternion)``).

Composed, the radar's pose in NED is R_Lr = R(q) R_br and origin
o_L = R(q) t_b + p_ego, so p_L = R_Lr p_R + o_L.

Ego compensation: a static point seen from a radar moving at v_radar (NED) has
v_r = -u_L . v_radar, so the ego-compensated radial velocity is
v_r + u_L . v_radar = u_L . v_point, the point's own velocity along the line of
sight. The radar's velocity is taken as the vehicle's: the lever-arm term
omega x (R(q) t_b) needs the body rate, which the ego state does not carry; for
the default zero offset it vanishes, and a pure rotation about the radar's
origin changes no range.

Everything here is a Numba ``nopython`` kernel on float64 maths that writes into
arrays the caller owns; only :func:`mounting_arrays` allocates (once, at start).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.config import MountingConfig

__all__ = [
    "ego_compensated_radial_velocity",
    "inverse_transform_points",
    "line_of_sight",
    "mounting_arrays",
    "quaternion_from_axis_angle",
    "quaternion_from_rotation",
    "quaternion_multiply",
    "radar_from_spherical",
    "radar_point",
    "radar_pose_ned",
    "radial_velocity",
    "rotation_ned_from_body",
    "spherical_from_radar",
    "spherical_jacobian",
    "transform_points",
]

#: Smallest quaternion norm accepted; below it the attitude is meaningless.
QUATERNION_MIN_NORM = 1e-6


def mounting_arrays(mount_cfg: MountingConfig) -> tuple[np.ndarray, np.ndarray]:
    """R_br (3, 3) and t_b (3,) of the configuration, as float64 arrays."""
    rot = np.array(mount_cfg.rotation_body_from_radar, dtype=np.float64).reshape(3, 3)
    offset = np.array(mount_cfg.offset_body_m, dtype=np.float64).reshape(3)
    return rot, offset


@numba.njit(cache=True)
def rotation_ned_from_body(q: np.ndarray, out: np.ndarray) -> bool:
    """Rotation matrix R(q) of a Hamilton quaternion q = (w, x, y, z); body -> NED.

    R = [[w2+x2-y2-z2, 2(xy-wz),    2(xz+wy)],
         [2(xy+wz),    w2-x2+y2-z2, 2(yz-wx)],
         [2(xz-wy),    2(yz+wx),    w2-x2-y2+z2]] / |q|^2

    (PX4 ``matrix::Dcm(const Quaternion&)``; q is normalised here). Returns False,
    leaving ``out`` untouched, when q is not finite or its norm is below
    :data:`QUATERNION_MIN_NORM`.
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 >= QUATERNION_MIN_NORM * QUATERNION_MIN_NORM):
        return False
    s = 1.0 / n2
    out[0, 0] = (w * w + x * x - y * y - z * z) * s
    out[0, 1] = 2.0 * (x * y - w * z) * s
    out[0, 2] = 2.0 * (x * z + w * y) * s
    out[1, 0] = 2.0 * (x * y + w * z) * s
    out[1, 1] = (w * w - x * x + y * y - z * z) * s
    out[1, 2] = 2.0 * (y * z - w * x) * s
    out[2, 0] = 2.0 * (x * z - w * y) * s
    out[2, 1] = 2.0 * (y * z + w * x) * s
    out[2, 2] = (w * w - x * x - y * y + z * z) * s
    return True


@numba.njit(cache=True)
def quaternion_multiply(p: np.ndarray, q: np.ndarray, out: np.ndarray) -> None:
    """Hamilton product out = p q, (w, x, y, z): R(p q) = R(p) R(q).

    ``out`` may not be ``p`` or ``q``.
    """
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    out[0] = pw * qw - px * qx - py * qy - pz * qz
    out[1] = pw * qx + px * qw + py * qz - pz * qy
    out[2] = pw * qy - px * qz + py * qw + pz * qx
    out[3] = pw * qz + px * qy - py * qx + pz * qw


@numba.njit(cache=True)
def quaternion_from_axis_angle(axis: np.ndarray, angle_rad: float, out: np.ndarray) -> None:
    """q = (cos(a/2), sin(a/2) n) for a right-handed rotation by a about n (any length).

    In the body frame (FRD): axis (0, 0, 1) is yaw (nose to the right for a > 0),
    (0, 1, 0) pitch (nose up), (1, 0, 0) roll (right wing down).
    """
    norm = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    s = math.sin(0.5 * angle_rad) / norm
    out[0] = math.cos(0.5 * angle_rad)
    out[1] = axis[0] * s
    out[2] = axis[1] * s
    out[3] = axis[2] * s


@numba.njit(cache=True)
def quaternion_from_rotation(rot: np.ndarray, out: np.ndarray) -> None:
    """The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix.

    Shepperd's method (J. Guidance and Control 1(3), 1978): take the largest of
    4w^2 = 1 + tr R, 4x^2 = 1 + 2R00 - tr R, ... for the square root, the others
    from the off-diagonal sums and differences. Inverse of
    :func:`rotation_ned_from_body`.
    """
    tr = rot[0, 0] + rot[1, 1] + rot[2, 2]
    if tr >= rot[0, 0] and tr >= rot[1, 1] and tr >= rot[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w = 0.25 * s
        x = (rot[2, 1] - rot[1, 2]) / s
        y = (rot[0, 2] - rot[2, 0]) / s
        z = (rot[1, 0] - rot[0, 1]) / s
    elif rot[0, 0] >= rot[1, 1] and rot[0, 0] >= rot[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * rot[0, 0] - tr, 0.0))
        w = (rot[2, 1] - rot[1, 2]) / s
        x = 0.25 * s
        y = (rot[0, 1] + rot[1, 0]) / s
        z = (rot[0, 2] + rot[2, 0]) / s
    elif rot[1, 1] >= rot[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * rot[1, 1] - tr, 0.0))
        w = (rot[0, 2] - rot[2, 0]) / s
        x = (rot[0, 1] + rot[1, 0]) / s
        y = 0.25 * s
        z = (rot[1, 2] + rot[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * rot[2, 2] - tr, 0.0))
        w = (rot[1, 0] - rot[0, 1]) / s
        x = (rot[0, 2] + rot[2, 0]) / s
        y = (rot[1, 2] + rot[2, 1]) / s
        z = 0.25 * s
    sign = -1.0 if w < 0.0 else 1.0
    out[0] = sign * w
    out[1] = sign * x
    out[2] = sign * y
    out[3] = sign * z


@numba.njit(cache=True)
def radar_pose_ned(rot_body_from_radar: np.ndarray, offset_body_m: np.ndarray,
                   q_ned_from_body: np.ndarray, pos_ned_m: np.ndarray,
                   rot_ned_from_radar: np.ndarray, origin_ned_m: np.ndarray) -> bool:
    """The radar's pose in NED: R_Lr = R(q) R_br and o_L = R(q) t_b + p_ego.

    Writes ``rot_ned_from_radar`` (3, 3) and ``origin_ned_m`` (3,). Returns False
    (outputs unspecified) when the attitude or position is not finite.
    """
    if not rotation_ned_from_body(q_ned_from_body, rot_ned_from_radar):
        return False
    for i in range(3):
        if not math.isfinite(pos_ned_m[i]):
            return False
    # rot_ned_from_radar holds R(q); compose row by row in place.
    for i in range(3):
        a0 = rot_ned_from_radar[i, 0]
        a1 = rot_ned_from_radar[i, 1]
        a2 = rot_ned_from_radar[i, 2]
        origin_ned_m[i] = (a0 * offset_body_m[0] + a1 * offset_body_m[1]
                           + a2 * offset_body_m[2] + pos_ned_m[i])
        for j in range(3):
            rot_ned_from_radar[i, j] = (a0 * rot_body_from_radar[0, j]
                                        + a1 * rot_body_from_radar[1, j]
                                        + a2 * rot_body_from_radar[2, j])
    return True


@numba.njit(cache=True)
def transform_points(rot: np.ndarray, origin: np.ndarray, points: np.ndarray, n: int,
                     out: np.ndarray) -> None:
    """out[i] = rot @ points[i, :3] + origin for the first n rows (p_L = R_Lr p_R + o_L)."""
    for i in range(n):
        x = float(points[i, 0])
        y = float(points[i, 1])
        z = float(points[i, 2])
        for k in range(3):
            out[i, k] = rot[k, 0] * x + rot[k, 1] * y + rot[k, 2] * z + origin[k]


@numba.njit(cache=True)
def inverse_transform_points(rot: np.ndarray, origin: np.ndarray, points: np.ndarray,
                             n: int, out: np.ndarray) -> None:
    """out[i] = rot^T (points[i, :3] - origin): the inverse of :func:`transform_points`."""
    for i in range(n):
        x = float(points[i, 0]) - origin[0]
        y = float(points[i, 1]) - origin[1]
        z = float(points[i, 2]) - origin[2]
        for k in range(3):
            out[i, k] = rot[0, k] * x + rot[1, k] * y + rot[2, k] * z


@numba.njit(cache=True)
def radar_point(points: np.ndarray, i: int) -> tuple[bool, float, float, float, float]:
    """Row i of a radar frame's (x, y, z, v_r) points as float64, and whether all four
    are finite."""
    x = float(points[i, 0])
    y = float(points[i, 1])
    z = float(points[i, 2])
    v = float(points[i, 3])
    return (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
            and math.isfinite(v)), x, y, z, v


@numba.njit(cache=True)
def line_of_sight(rot: np.ndarray, x: float, y: float,
                  z: float) -> tuple[float, float, float, float]:
    """(|p|, u) with u = rot @ p / |p| the unit line of sight of p = (x, y, z).

    With ``rot`` = R_Lr this is u_L, the direction from the radar to the point in
    NED. A point at the origin has no direction: (0, 0, 0, 0).
    """
    r = math.sqrt(x * x + y * y + z * z)
    if r == 0.0:
        return 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / r
    return (r, (rot[0, 0] * x + rot[0, 1] * y + rot[0, 2] * z) * inv,
            (rot[1, 0] * x + rot[1, 1] * y + rot[1, 2] * z) * inv,
            (rot[2, 0] * x + rot[2, 1] * y + rot[2, 2] * z) * inv)


@numba.njit(cache=True)
def ego_compensated_radial_velocity(v_r_mps: float, ux: float, uy: float, uz: float,
                                    vel_radar_ned_mps: np.ndarray) -> float:
    """v_r + u_L . v_radar: the point's own velocity along the line of sight [m/s].

    (ux, uy, uz) is u_L. Zero for a static point (its measured v_r is
    -u_L . v_radar).
    """
    return v_r_mps + (ux * vel_radar_ned_mps[0] + uy * vel_radar_ned_mps[1]
                      + uz * vel_radar_ned_mps[2])


@numba.njit(cache=True)
def radial_velocity(u: np.ndarray, vel_point: np.ndarray, vel_radar: np.ndarray) -> float:
    """TI's radial velocity v_r = u . (v_point - v_radar) [m/s], all in one frame."""
    return (u[0] * (vel_point[0] - vel_radar[0]) + u[1] * (vel_point[1] - vel_radar[1])
            + u[2] * (vel_point[2] - vel_radar[2]))


@numba.njit(cache=True)
def spherical_from_radar(x: float, y: float, z: float) -> tuple[float, float, float]:
    """(r, az, el) of a radar-frame point: r = |p|, az = atan2(x, y), el = asin(z / r)."""
    r = math.sqrt(x * x + y * y + z * z)
    if r == 0.0:
        return 0.0, 0.0, 0.0
    return r, math.atan2(x, y), math.asin(max(-1.0, min(1.0, z / r)))


@numba.njit(cache=True)
def radar_from_spherical(r: float, az: float, el: float, out: np.ndarray) -> None:
    """(x, y, z) = r (cos el sin az, cos el cos az, sin el), TI's convention."""
    ce = math.cos(el)
    out[0] = r * ce * math.sin(az)
    out[1] = r * ce * math.cos(az)
    out[2] = r * math.sin(el)


@numba.njit(cache=True)
def spherical_jacobian(r: float, az: float, el: float, out: np.ndarray) -> None:
    """J = d(x, y, z) / d(r, az, el) of :func:`radar_from_spherical`, (3, 3).

    Columns: d/dr = (ce sa, ce ca, se); d/daz = r (ce ca, -ce sa, 0);
    d/del = r (-se sa, -se ca, ce), with ce = cos el, sa = sin az, etc.
    """
    ce = math.cos(el)
    se = math.sin(el)
    ca = math.cos(az)
    sa = math.sin(az)
    out[0, 0] = ce * sa
    out[1, 0] = ce * ca
    out[2, 0] = se
    out[0, 1] = r * ce * ca
    out[1, 1] = -r * ce * sa
    out[2, 1] = 0.0
    out[0, 2] = -r * se * sa
    out[1, 2] = -r * se * ca
    out[2, 2] = r * ce
