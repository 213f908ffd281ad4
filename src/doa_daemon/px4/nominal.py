"""The nominal path: hold a position or fly waypoints, and its nominal acceleration.

The letter's control loop (Fig. 3) flies waypoints when no obstacle threatens and
hands over to the avoidance controller when the trigger fires. PX4 tracks our
position setpoints itself; during a manoeuvre it gets acceleration-only setpoints,
which carry no position feedback (../notes/px4-offboard.md: the vehicle then drifts
0.3-0.6 m in altitude). So the nominal controller also provides

    a_nom = sat( kp (p_sp - p) + kd (v_sp - v), a_nom_max )          (PD law)

which the avoidance projects onto the safe set: the evasive command keeps the
nominal altitude hold and the pull back to the path in the directions the
avoidance leaves free. Time is passed in (``t_s``), never read.

With ``px4.nominal = "relay"`` the path is the user's own offboard application's
(:mod:`doa_daemon.px4.relay`): its latest setpoint is :meth:`NominalController.follow`-ed
and the same PD law gives a_nom, per axis from what the setpoint gives (a position
pulls, a velocity is tracked, an acceleration is fed forward); without it (the
application lost) the path is a hold where the vehicle was, as ``hold``.
"""

from __future__ import annotations

import math

import numpy as np

from doa_daemon.config import Px4Config
from doa_daemon.pipeline.ego import EgoState

__all__ = ["NominalController", "yaw_from_quaternion"]


def yaw_from_quaternion(q: np.ndarray) -> float:
    """Heading psi [rad] of a (w, x, y, z) NED-from-FRD quaternion (ZYX Euler)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class NominalController:
    """Position setpoint (p_sp, v_sp, yaw) and a_nom for the vehicle's nominal path.

    The path is anchored at the ego position and time t_a; then the setpoint is a
    closed-form function of time, the point at arc length s = v_cruise (t - t_a)
    along the polyline anchor -> waypoints (the last waypoint held). No state
    accumulates between calls, so evaluating it at tick times and at frame times
    in any order gives the same values (replay stays bit-exact).
    """

    def __init__(self, cfg: Px4Config) -> None:
        self.cfg = cfg
        self.pos_sp_ned_m = np.zeros(3)
        self.vel_sp_ned_mps = np.zeros(3)
        self.accel_nominal_ned_mps2 = np.zeros(3)
        self.yaw_sp_rad = 0.0
        self.anchored = False
        self.anchor_t_s = 0.0
        waypoints = np.array(cfg.waypoints_ned_m, dtype=float).reshape(-1, 3)
        self._waypoints = waypoints
        # the polyline flown: the anchor, then the waypoints (a resumed path: the rest
        # point, the point it left the path at, then the waypoints not yet reached)
        self._vertices = np.zeros((len(waypoints) + 2, 3))
        self._cumulative_m = np.zeros(len(waypoints) + 2)
        self._n = len(waypoints) + 1
        self._vertices[1:self._n] = waypoints
        self._resumed = False       # the first leg is a return from a rest point
        # the relayed application's setpoint, NaN where it gives nothing (follow())
        self.following = False
        self.target_pos_ned_m = np.full(3, np.nan)
        self.target_vel_ned_mps = np.full(3, np.nan)
        self.target_accel_ned_mps2 = np.full(3, np.nan)

    def anchor(self, ego: EgoState, t_s: float) -> None:
        """Start the nominal path from the vehicle's current position and heading."""
        self._n = len(self._waypoints) + 1
        self._vertices[0] = ego.pos_ned_m
        self._vertices[1:self._n] = (self._waypoints if self.cfg.nominal == "waypoints"
                                     else ego.pos_ned_m)
        self._measure()
        self.yaw_sp_rad = yaw_from_quaternion(ego.q_ned_from_body)
        self.anchor_t_s = t_s
        self.anchored = True
        self._resumed = False

    def resume(self, ego: EgoState, t_s: float) -> None:
        """Back to the path after a manoeuvre, from where the vehicle came to rest.

        The new polyline starts at the rest point, where the setpoint stays for
        ``px4.resume_hold_s``, then leads at ``cruise_speed_mps`` to the point the
        path's setpoint had reached at ``t_s`` (the hold point, when holding) and on
        along the waypoints not yet reached. The position target therefore moves at
        the cruise speed at most: it never jumps across the room. Heading is kept.
        """
        if not self.anchored:
            self.anchor(ego, t_s)
            return
        self.setpoint_at(t_s)
        i = int(np.searchsorted(self._cumulative_m[:self._n], self._arc_m(t_s),
                                side="right"))              # first vertex not yet reached
        if self._resumed and i <= 1:
            # still on the way back from an earlier rest: rejoin where the path was left
            ahead = self._vertices[1:self._n].copy()
        else:
            ahead = np.vstack((self.pos_sp_ned_m, self._vertices[i:self._n]))
        n = 1 + len(ahead)                   # at most the waypoints and two more
        self._vertices[0] = ego.pos_ned_m
        self._vertices[1:n] = ahead
        self._n = n
        self._measure()
        self.anchor_t_s = t_s + self.cfg.resume_hold_s
        self._resumed = True

    def _measure(self) -> None:
        v = self._vertices[:self._n]
        seg = np.sqrt((np.diff(v, axis=0) ** 2).sum(axis=1))
        self._cumulative_m[0] = 0.0
        self._cumulative_m[1:self._n] = np.cumsum(seg)

    def _arc_m(self, t_s: float) -> float:
        """s = v_cruise (t - t_a): how far along the polyline the setpoint is at t_s."""
        return self.cfg.cruise_speed_mps * max(0.0, t_s - self.anchor_t_s)

    def setpoint_at(self, t_s: float) -> None:
        """p_sp and v_sp at time ``t_s`` (after :meth:`anchor`)."""
        s = self._arc_m(t_s)
        cum = self._cumulative_m[:self._n]
        if s >= cum[-1]:
            self.pos_sp_ned_m[:] = self._vertices[self._n - 1]
            self.vel_sp_ned_mps[:] = 0.0
            return
        i = int(np.searchsorted(cum, s, side="right")) - 1
        length = cum[i + 1] - cum[i]
        if length <= 0.0:                   # a zero-length leg (the hold point itself)
            self.pos_sp_ned_m[:] = self._vertices[i + 1]
            self.vel_sp_ned_mps[:] = 0.0
            return
        direction = (self._vertices[i + 1] - self._vertices[i]) / length
        self.pos_sp_ned_m[:] = self._vertices[i] + direction * (s - cum[i])
        self.vel_sp_ned_mps[:] = direction * self.cfg.cruise_speed_mps

    def follow(self, pos_ned_m, vel_ned_mps, accel_ned_mps2) -> None:
        """Take an external setpoint as the nominal (the relayed application's): each
        a 3-vector in local NED, NaN in an axis it does not give."""
        self.target_pos_ned_m[:] = pos_ned_m
        self.target_vel_ned_mps[:] = vel_ned_mps
        self.target_accel_ned_mps2[:] = accel_ned_mps2
        self.following = True

    def release(self) -> None:
        """Back to the path (hold or waypoints) from an external setpoint."""
        self.following = False

    def update(self, ego: EgoState, t_s: float) -> None:
        """Setpoint at ``t_s`` and a_nom = sat(kp (p_sp - p) + kd (v_sp - v)).

        Before :meth:`anchor` there is no path to pull towards: a_nom = 0. While
        following an external setpoint (:meth:`follow`) the law is the same, per axis:

            a_i = kp (p_sp,i - p_i) [p_sp,i given] + kd (v_sp,i - v_i) + a_ff,i [given]

        with v_sp,i = 0 where the setpoint gives no velocity but a position, or
        neither a position nor an acceleration (an attitude setpoint: brake, the
        altitude kept), and no velocity term on an acceleration-only axis (PX4 flies
        that as it is). Saturated as the path's.
        """
        cfg = self.cfg
        a = self.accel_nominal_ned_mps2
        if self.following:
            for i in range(3):
                p_sp, v_sp = self.target_pos_ned_m[i], self.target_vel_ned_mps[i]
                a_ff = self.target_accel_ned_mps2[i]
                pos_given, acc_given = math.isfinite(p_sp), math.isfinite(a_ff)
                a[i] = a_ff if acc_given else 0.0
                if pos_given:
                    a[i] += cfg.nominal_kp_per_s2 * (p_sp - ego.pos_ned_m[i])
                if math.isfinite(v_sp):
                    a[i] += cfg.nominal_kd_per_s * (v_sp - ego.vel_ned_mps[i])
                elif pos_given or not acc_given:
                    a[i] -= cfg.nominal_kd_per_s * ego.vel_ned_mps[i]
        elif not self.anchored:
            a[:] = 0.0
            return
        else:
            self.setpoint_at(t_s)
            a[:] = (cfg.nominal_kp_per_s2 * (self.pos_sp_ned_m - ego.pos_ned_m)
                    + cfg.nominal_kd_per_s * (self.vel_sp_ned_mps - ego.vel_ned_mps))
        norm = math.sqrt(float(a @ a))
        if not math.isfinite(norm):
            a[:] = 0.0
        elif norm > cfg.nominal_accel_limit_mps2:
            a *= cfg.nominal_accel_limit_mps2 / norm
