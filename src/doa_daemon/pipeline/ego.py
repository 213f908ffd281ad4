"""The ego vehicle's state as the pipeline sees it (local NED, float64 arrays).

Filled in place by the PX4 link (LOCAL_POSITION_NED, ATTITUDE_QUATERNION or
ODOMETRY), by a recording during replay, or by a configured hover. Kernels read
the arrays; nobody reallocates them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EgoState"]


class EgoState:
    """Position, velocity and attitude of the vehicle, with sample times.

    - ``pos_ned_m`` (3,): position in local NED [m]
    - ``vel_ned_mps`` (3,): velocity in local NED [m/s]
    - ``q_ned_from_body`` (4,): attitude quaternion (w, x, y, z) rotating FRD body
      vectors into NED, as PX4's ATTITUDE_QUATERNION (q1..q4)
    - ``pos_t_ns`` / ``att_t_ns``: monotonic receive time of the samples (0: never)
    """

    __slots__ = ("att_t_ns", "pos_ned_m", "pos_t_ns", "q_ned_from_body", "vel_ned_mps")

    def __init__(self) -> None:
        self.pos_ned_m = np.zeros(3)
        self.vel_ned_mps = np.zeros(3)
        self.q_ned_from_body = np.array([1.0, 0.0, 0.0, 0.0])
        self.pos_t_ns = 0
        self.att_t_ns = 0

    def set_position(self, x: float, y: float, z: float, vx: float, vy: float, vz: float,
                     t_ns: int) -> None:
        p, v = self.pos_ned_m, self.vel_ned_mps
        p[0], p[1], p[2] = x, y, z
        v[0], v[1], v[2] = vx, vy, vz
        self.pos_t_ns = t_ns

    def set_attitude(self, w: float, x: float, y: float, z: float, t_ns: int) -> None:
        n = (w * w + x * x + y * y + z * z) ** 0.5
        if not n > 1e-6 or n != n:
            return  # a degenerate quaternion is ignored; the previous attitude stays
        q = self.q_ned_from_body
        q[0], q[1], q[2], q[3] = w / n, x / n, y / n, z / n
        self.att_t_ns = t_ns

    def assign(self, pos, vel, q, t_ns: int) -> None:
        """Copy a complete state verbatim (replay: no renormalisation, bit-exact)."""
        self.pos_ned_m[:] = pos
        self.vel_ned_mps[:] = vel
        self.q_ned_from_body[:] = q
        self.pos_t_ns = self.att_t_ns = t_ns

    @property
    def known(self) -> bool:
        """Both a position and an attitude sample have arrived."""
        return self.pos_t_ns != 0 and self.att_t_ns != 0

    def age_ns(self, now_ns: int) -> int:
        """Age of the older of the two samples (a huge number if either is missing)."""
        if self.pos_t_ns == 0 or self.att_t_ns == 0:
            return 1 << 62
        return now_ns - min(self.pos_t_ns, self.att_t_ns)

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.pos_ned_m).all() and np.isfinite(self.vel_ned_mps).all())

    def copy_from(self, other: EgoState) -> None:
        self.pos_ned_m[:] = other.pos_ned_m
        self.vel_ned_mps[:] = other.vel_ned_mps
        self.q_ned_from_body[:] = other.q_ned_from_body
        self.pos_t_ns = other.pos_t_ns
        self.att_t_ns = other.att_t_ns
