"""Quadrotor response to acceleration setpoints: double integrator, dead time, tilt lag.

PX4 in offboard acceleration mode has no position or velocity feedback
(notes/px4-offboard.md). The vehicle follows an acceleration setpoint after a
dead time, and horizontally only as fast as it can tilt. Model in local NED:

* dead time T_d: the setpoint acts T_d after it is issued (a delay line);
* horizontal: the thrust tilt vector theta (N, E; |theta| = tilt angle) moves
  towards theta* = atan(|a_h| / g) a_h / |a_h| as a first-order lag with time
  constant T_tilt, its rate limited to omega_max. The tilt-equivalent
  acceleration g tan(|theta|) is capped at a_max (PX4's tilt limit), and linear
  drag acts on the horizontal velocity:
  a_h = min(g tan|theta|, a_max) theta / |theta| - c v_h;
* vertical: a first-order lag T_z on the vertical setpoint (thrust);
* p'' = a (the double integrator), integrated exactly per step for constant a.

T_tilt = 0 with omega_max = inf, T_z = 0 and c = 0 is the pure double integrator
with dead time (:data:`DOUBLE_INTEGRATOR`, the ``ideal`` model). :data:`PX4_SITL`
(the ``px4`` model) is fitted to the response of PX4 SITL (SIH quadrotor) to the
daemon's own lateral acceleration setpoints from hover (notes/px4-offboard.md,
measured 2026-12-14): for a 15 m/s^2 command the first lateral response
(tilt-equivalent 0.5 m/s^2) after 85-92 ms, a peak lateral acceleration of about
6 m/s^2 (tilt-equivalent ~8.5, drag takes the rest) and 0.72 s (p10-p90
0.67-0.75 s) to move 0.8 m; for a 5 m/s^2 command a peak of about 3.5 m/s^2.
The fit (dead time 60 ms, T_tilt 0.15 s, 120 deg/s, a_max 8.5 m/s^2, c 1.0/s)
gives 85 ms, 5.9 m/s^2, 0.73 s and 3.5 m/s^2; tests/test_sim_vehicle.py checks it.
The achievable lateral acceleration, not the commanded one, sets the evasion
time: for this vehicle a 15 m/s^2 command is a 6 m/s^2 manoeuvre.

The integration kernel is Numba (nopython); a :class:`Vehicle` owns its state and
delay line. :func:`time_to_displace_s` summarises a model's evasive capability;
:func:`doa_daemon.identify.avoidance_keys` turns a model into the avoider's
``actuation_delay_s``, ``actuation_lag_s`` and ``lateral_accel_mps2``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = [
    "DOUBLE_INTEGRATOR",
    "GRAVITY_MPS2",
    "PX4_SITL",
    "Vehicle",
    "VehicleParams",
    "time_to_displace_s",
]

#: standard gravity [m/s^2]
GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class VehicleParams:
    """Response model parameters (module docstring)."""

    a_max_mps2: float = 15.0          # |a_h| and |a_z| limit [m/s^2]
    dead_time_s: float = 0.08         # T_d [s]
    tilt_time_constant_s: float = 0.0  # T_tilt [s], 0: tilt follows at once (rate-limited)
    tilt_rate_max_rps: float = math.inf  # omega_max [rad/s]
    vertical_time_constant_s: float = 0.0  # T_z [s]
    step_s: float = 0.001             # integration step [s]
    drag_per_s: float = 0.0           # c: linear horizontal drag, a_h -= c v_h [1/s]

    def __post_init__(self) -> None:
        for name in ("a_max_mps2", "step_s", "tilt_rate_max_rps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleParams.{name} must be positive")
        for name in ("dead_time_s", "tilt_time_constant_s", "vertical_time_constant_s",
                     "drag_per_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"VehicleParams.{name} must be non-negative")

    def with_dead_time(self, dead_time_s: float) -> VehicleParams:
        return dataclasses.replace(self, dead_time_s=dead_time_s)


#: pure double integrator with the paper's mid dead time (acceptance-test model)
DOUBLE_INTEGRATOR = VehicleParams()
#: fitted to PX4 SITL's response to the daemon's setpoints (module docstring)
PX4_SITL = VehicleParams(a_max_mps2=8.5, dead_time_s=0.060, tilt_time_constant_s=0.15,
                         tilt_rate_max_rps=math.radians(120.0),
                         vertical_time_constant_s=0.05, drag_per_s=1.0)


@numba.njit(cache=True)
def _advance(state: np.ndarray, delay: np.ndarray, head: np.ndarray, a_cmd: np.ndarray,
             n_steps: int, dt: float, a_max: float, t_tilt: float, w_max: float,
             t_z: float, drag: float, g: float, track: np.ndarray) -> None:
    """Integrate n_steps of dt. state: pos(3) vel(3) acc(3) theta(2) a_z_lag(1).

    delay (L, 3): ring buffer of issued setpoints; head[0]: next write index. The
    setpoint applied at a step is the one issued L - 1 steps earlier. ``track``
    (n_steps, 3), or (0, 3): the position after each step is written into it.
    """
    n_buf = delay.shape[0]
    keep = track.shape[0] >= n_steps
    for step in range(n_steps):
        k = head[0]
        delay[k, 0] = a_cmd[0]
        delay[k, 1] = a_cmd[1]
        delay[k, 2] = a_cmd[2]
        k_out = (k + 1) % n_buf
        head[0] = k_out
        ax = delay[k_out, 0]
        ay = delay[k_out, 1]
        az = delay[k_out, 2]
        # horizontal: tilt target, lag, rate limit
        ah = math.sqrt(ax * ax + ay * ay)
        if ah > a_max:
            ax *= a_max / ah
            ay *= a_max / ah
            ah = a_max
        th_t = math.atan(ah / g)
        tx = th_t * ax / ah if ah > 0.0 else 0.0
        ty = th_t * ay / ah if ah > 0.0 else 0.0
        if t_tilt > 0.0:
            rx = (tx - state[9]) / t_tilt
            ry = (ty - state[10]) / t_tilt
        else:
            rx = (tx - state[9]) / dt
            ry = (ty - state[10]) / dt
        rn = math.sqrt(rx * rx + ry * ry)
        if rn > w_max:
            rx *= w_max / rn
            ry *= w_max / rn
        if t_tilt > 0.0 and dt > t_tilt:     # never overshoot the target in one step
            state[9] = tx
            state[10] = ty
        else:
            state[9] += rx * dt
            state[10] += ry * dt
        th = math.sqrt(state[9] ** 2 + state[10] ** 2)
        if th > 0.0:
            a_h = g * math.tan(th)
            if a_h > a_max:
                a_h = a_max
            acc_x = a_h * state[9] / th
            acc_y = a_h * state[10] / th
        else:
            acc_x = 0.0
            acc_y = 0.0
        acc_x -= drag * state[3]             # linear drag on the horizontal velocity
        acc_y -= drag * state[4]
        # vertical
        if az > a_max:
            az = a_max
        elif az < -a_max:
            az = -a_max
        if t_z > 0.0:
            alpha = dt / t_z if dt < t_z else 1.0
            state[11] += alpha * (az - state[11])
        else:
            state[11] = az
        acc_z = state[11]
        state[6] = acc_x
        state[7] = acc_y
        state[8] = acc_z
        for i in range(3):
            a = state[6 + i]
            state[i] += state[3 + i] * dt + 0.5 * a * dt * dt
            state[3 + i] += a * dt
            if keep:
                track[step, i] = state[i]


_NO_TRACK = np.zeros((0, 3))


class Vehicle:
    """A simulated quadrotor: issue setpoints with :meth:`command`, then :meth:`advance`."""

    def __init__(self, params: VehicleParams, pos_ned_m=(0.0, 0.0, 0.0),
                 vel_ned_mps=(0.0, 0.0, 0.0)) -> None:
        self.params = params
        n_delay = int(round(params.dead_time_s / params.step_s))
        self._delay = np.zeros((n_delay + 1, 3))
        self._head = np.zeros(1, dtype=np.int64)
        self._state = np.zeros(12)
        self._state[0:3] = pos_ned_m
        self._state[3:6] = vel_ned_mps
        self._cmd = np.zeros(3)
        self.t_s = 0.0

    @property
    def pos(self) -> np.ndarray:
        return self._state[0:3]

    @property
    def vel(self) -> np.ndarray:
        return self._state[3:6]

    @property
    def acc(self) -> np.ndarray:
        """The acceleration the vehicle has now [m/s^2]."""
        return self._state[6:9]

    @property
    def tilt_rad(self) -> float:
        return float(math.hypot(self._state[9], self._state[10]))

    def q_ned_from_body(self, yaw_rad: float = 0.0) -> np.ndarray:
        """Attitude (w, x, y, z), NED from FRD body: the heading ``yaw_rad``, then the tilt.

        The thrust axis leans by |theta| towards the horizontal acceleration direction
        d = theta / |theta|, so the body z axis (down) is (-sin|theta| d, cos|theta|).
        That is a rotation by |theta| about the horizontal axis (d_E, -d_N, 0), applied
        after the heading: q = q_tilt (x) q_yaw.
        """
        tn, te = float(self._state[9]), float(self._state[10])
        th = math.hypot(tn, te)
        cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
        if th <= 0.0:
            return np.array([cy, 0.0, 0.0, sy])
        c, s = math.cos(0.5 * th), math.sin(0.5 * th)
        ax, ay = te / th * s, -tn / th * s          # q_tilt = (c, ax, ay, 0)
        # Hamilton product (c, ax, ay, 0) (x) (cy, 0, 0, sy)
        return np.array([c * cy, ax * cy + ay * sy, ay * cy - ax * sy, c * sy])

    def command(self, a_ned_mps2) -> None:
        """Issue a setpoint; it acts from ``dead_time_s`` later and is held."""
        self._cmd[:] = a_ned_mps2

    def advance(self, duration_s: float, track: np.ndarray | None = None) -> None:
        """Integrate ``duration_s`` (rounded to whole steps); ``track`` (n, 3), if given,
        gets the position after each of the n steps."""
        p = self.params
        n = int(round(duration_s / p.step_s))
        if n <= 0:
            return
        _advance(self._state, self._delay, self._head, self._cmd, n, p.step_s,
                 p.a_max_mps2, p.tilt_time_constant_s, p.tilt_rate_max_rps,
                 p.vertical_time_constant_s, p.drag_per_s, GRAVITY_MPS2,
                 _NO_TRACK if track is None else track)
        self.t_s += n * p.step_s


def time_to_displace_s(params: VehicleParams, accel_mps2: float, displacement_m: float,
                       limit_s: float = 5.0) -> float:
    """Time from a lateral step setpoint ``accel_mps2`` (from hover) to ``displacement_m``."""
    v = Vehicle(params)
    v.command((0.0, accel_mps2, 0.0))
    t = 0.0
    while t < limit_s:
        v.advance(params.step_s)
        t += params.step_s
        if v.pos[1] >= displacement_m:
            return t
    return math.inf
