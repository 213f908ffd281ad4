"""The ego vehicle's state as the pipeline sees it (local NED, float64 arrays).

Filled in place by the PX4 link (LOCAL_POSITION_NED, ATTITUDE_QUATERNION or
ODOMETRY), by a recording during replay, or by a configured hover. Kernels read
the arrays; nobody reallocates them.

:class:`EgoHistory` keeps the last samples of each stream with the time each is
valid at, so that a radar frame is placed with the pose at its own measurement
time, not with whatever sample arrived last (PX4's position comes at ~90 Hz and its
attitude at ~200 Hz, each some milliseconds late; during a dodge at 6 m/s^2 and
100 deg/s, 10 ms of age is 6 cm/s and 1-2 deg).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["EgoHistory", "EgoState", "interpolate_ego"]


class EgoState:
    """Position, velocity and attitude of the vehicle, with sample times.

    - ``pos_ned_m`` (3,): position in local NED [m]
    - ``vel_ned_mps`` (3,): velocity in local NED [m/s]
    - ``q_ned_from_body`` (4,): attitude quaternion (w, x, y, z) rotating FRD body
      vectors into NED, as PX4's ATTITUDE_QUATERNION (q1..q4)
    - ``pos_t_ns`` / ``att_t_ns``: monotonic receive time of the samples (0: never)
    - ``pos_valid_ns`` / ``att_valid_ns``: the monotonic time each sample is valid at
      (PX4's ``time_boot_ms`` on our clock, :class:`~doa_daemon.px4.vehicle.BootClock`;
      the receive time when nothing better is known)
    """

    __slots__ = ("att_t_ns", "att_valid_ns", "pos_ned_m", "pos_t_ns", "pos_valid_ns",
                 "q_ned_from_body", "vel_ned_mps")

    def __init__(self) -> None:
        self.pos_ned_m = np.zeros(3)
        self.vel_ned_mps = np.zeros(3)
        self.q_ned_from_body = np.array([1.0, 0.0, 0.0, 0.0])
        self.pos_t_ns = 0
        self.att_t_ns = 0
        self.pos_valid_ns = 0
        self.att_valid_ns = 0

    def set_position(self, x: float, y: float, z: float, vx: float, vy: float, vz: float,
                     t_ns: int, valid_ns: int | None = None) -> None:
        p, v = self.pos_ned_m, self.vel_ned_mps
        p[0], p[1], p[2] = x, y, z
        v[0], v[1], v[2] = vx, vy, vz
        self.pos_t_ns = t_ns
        self.pos_valid_ns = t_ns if valid_ns is None else valid_ns

    def set_attitude(self, w: float, x: float, y: float, z: float, t_ns: int,
                     valid_ns: int | None = None) -> None:
        n = (w * w + x * x + y * y + z * z) ** 0.5
        if not n > 1e-6 or n != n:
            return  # a degenerate quaternion is ignored; the previous attitude stays
        q = self.q_ned_from_body
        q[0], q[1], q[2], q[3] = w / n, x / n, y / n, z / n
        self.att_t_ns = t_ns
        self.att_valid_ns = t_ns if valid_ns is None else valid_ns

    def assign(self, pos, vel, q, t_ns: int, pos_valid_ns: int | None = None,
               att_valid_ns: int | None = None) -> None:
        """Copy a complete state verbatim (replay: no renormalisation, bit-exact)."""
        self.pos_ned_m[:] = pos
        self.vel_ned_mps[:] = vel
        self.q_ned_from_body[:] = q
        self.pos_t_ns = self.att_t_ns = t_ns
        self.pos_valid_ns = t_ns if pos_valid_ns is None else pos_valid_ns
        self.att_valid_ns = t_ns if att_valid_ns is None else att_valid_ns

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
        self.pos_valid_ns = other.pos_valid_ns
        self.att_valid_ns = other.att_valid_ns


class EgoHistory:
    """The last ``capacity`` samples of the position and of the attitude stream, each
    with its validity time, and the pose at any time between them (:meth:`at`).

    A sample whose validity time is not after the stream's newest is ignored (a
    repeat, or out of order). Nothing is allocated per sample or per query.
    """

    def __init__(self, capacity: int = 64, max_extrapolation_s: float = 0.05) -> None:
        if capacity < 2:
            raise ValueError("an ego history holds at least 2 samples")
        self.capacity = capacity
        self.max_extrapolation_s = float(max_extrapolation_s)
        self._pos_t = np.zeros(capacity)      # validity times [s]
        self._pos = np.zeros((capacity, 3))
        self._vel = np.zeros((capacity, 3))
        self._att_t = np.zeros(capacity)
        self._q = np.zeros((capacity, 4))
        self._count = np.zeros(2, dtype=np.int64)    # samples held: position, attitude
        self._head = np.zeros(2, dtype=np.int64)     # index of the newest
        self._out = np.zeros(10)                     # pos, vel, q of the last query
        self.extrapolated = 0                        # queries beyond the newest sample

    def clear(self) -> None:
        self._count[:] = 0

    def push(self, ego: EgoState) -> None:
        """Take the ego state's samples that are newer than the history's."""
        if ego.pos_t_ns:
            self._push(0, ego.pos_valid_ns * 1e-9, ego.pos_ned_m, ego.vel_ned_mps)
        if ego.att_t_ns:
            self._push(1, ego.att_valid_ns * 1e-9, ego.q_ned_from_body, None)

    def _push(self, stream: int, t_s: float, a: np.ndarray, b: np.ndarray | None) -> None:
        times = self._pos_t if stream == 0 else self._att_t
        n, head = int(self._count[stream]), int(self._head[stream])
        if n and not t_s > times[head]:
            return
        head = (head + 1) % self.capacity if n else 0
        times[head] = t_s
        if stream == 0:
            self._pos[head] = a
            self._vel[head] = b
        else:
            self._q[head] = a
        self._head[stream] = head
        self._count[stream] = min(n + 1, self.capacity)

    def at(self, t_ns: int, out: EgoState) -> bool:
        """Write the pose at ``t_ns`` into ``out`` (:func:`interpolate_ego`); False (and
        ``out`` untouched) while a stream has no sample."""
        if self._count[0] == 0 or self._count[1] == 0:
            return False
        beyond = interpolate_ego(t_ns * 1e-9, self._pos_t, self._pos, self._vel,
                                 self._count[0], self._head[0], self._att_t, self._q,
                                 self._count[1], self._head[1], self.max_extrapolation_s,
                                 self._out)
        if beyond:
            self.extrapolated += 1
        out.pos_ned_m[:] = self._out[0:3]
        out.vel_ned_mps[:] = self._out[3:6]
        out.q_ned_from_body[:] = self._out[6:10]
        out.pos_t_ns = out.att_t_ns = out.pos_valid_ns = out.att_valid_ns = t_ns
        return True


@numba.njit(cache=True)
def _bracket(times: np.ndarray, count: int, head: int, t: float) -> tuple[int, int, float]:
    """(older, newer, w) with t = (1 - w) t_older + w t_newer in the ring (newest at
    ``head``); w = 1 beyond the newest (older = newer = head), w = 0 before the oldest."""
    cap = times.shape[0]
    newer = head
    if t >= times[head]:
        return head, head, 1.0
    for k in range(1, count):
        older = (head - k) % cap
        if times[older] <= t:
            span = times[newer] - times[older]
            return older, newer, (t - times[older]) / span if span > 0.0 else 1.0
        newer = older
    return newer, newer, 0.0


@numba.njit(cache=True)
def interpolate_ego(t: float, pos_t: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                    n_pos: int, head_pos: int, att_t: np.ndarray, q: np.ndarray, n_att: int,
                    head_att: int, max_extrapolation_s: float, out: np.ndarray) -> bool:
    """The ego pose at time ``t`` [s] from the two sample rings; True when beyond the
    newest position sample.

    Between two position samples, position and velocity are interpolated linearly
    (at 90 Hz and 6 m/s^2 the position errs by a dt^2 / 8 ~ 0.1 mm); after the newest,
    the position is extrapolated with its velocity, p_n + v_n min(t - t_n, T_x), T_x =
    ``max_extrapolation_s``, and the velocity held; before the oldest, the oldest
    sample. The attitude is the normalised linear interpolation of the bracketing
    quaternions (nlerp, on the shorter arc; at 200 Hz it differs from slerp by far less
    than the estimate's own error), the newest after it. ``out`` (10,) = pos, vel, q.
    """
    i, j, w = _bracket(pos_t, n_pos, head_pos, t)
    beyond = t > pos_t[head_pos]
    if beyond:
        dt = min(t - pos_t[head_pos], max_extrapolation_s)
        for k in range(3):
            out[k] = pos[head_pos, k] + vel[head_pos, k] * dt
            out[3 + k] = vel[head_pos, k]
    else:
        for k in range(3):
            out[k] = (1.0 - w) * pos[i, k] + w * pos[j, k]
            out[3 + k] = (1.0 - w) * vel[i, k] + w * vel[j, k]
    i, j, w = _bracket(att_t, n_att, head_att, t)
    dot = q[i, 0] * q[j, 0] + q[i, 1] * q[j, 1] + q[i, 2] * q[j, 2] + q[i, 3] * q[j, 3]
    sign = -1.0 if dot < 0.0 else 1.0
    norm = 0.0
    for k in range(4):
        v = (1.0 - w) * q[i, k] + w * sign * q[j, k]
        out[6 + k] = v
        norm += v * v
    norm = math.sqrt(norm)
    if norm > 1e-12:
        for k in range(4):
            out[6 + k] /= norm
    else:
        for k in range(4):
            out[6 + k] = q[j, k]
    return beyond
