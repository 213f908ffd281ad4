"""PX4 as the companion computer meets it: the one stand-in every simulation flies.

PX4 takes SET_POSITION_TARGET_LOCAL_NED from the daemon (notes: docs/px4-setup.md):
acceleration-only setpoints during a manoeuvre, which it turns into thrust and
attitude with no position or velocity feedback, and position setpoints otherwise,
which its multicopter position controller tracks. :class:`Px4` is that autopilot,
over a :class:`~doa_daemon.sim.vehicle.Vehicle`, with no clock and no I/O (time is
passed in): the virtual-clock engine (:mod:`.engine`) and the real-time MAVLink
bridge (:mod:`.sitl`) both drive it, as PX4 keeps one simulator behind thin bridges.

* **setpoints**: each of position, velocity and acceleration is used when given
  (NaN: not given, as a type_mask bit); acceleration only (the evasive command)
  goes to the vehicle as it is, at once; anything with a position or a velocity
  goes through :class:`PositionController`, PX4's cascade p -> v_sp (P, saturated)
  -> a_sp (PID, tilt- and thrust-limited), run every ``control_period_s`` with PX4's
  multicopter defaults (:class:`PositionControlParams`). The vehicle model adds the
  dead time and the tilt-rate-limited response. While acceleration setpoints fly the
  vehicle the cascade does not run and its integrator is kept, as PX4's is;
* **modes**: setpoints act only while ``armed`` and in OFFBOARD; in any other mode
  the vehicle holds where it was (a pilot in position mode, sticks centred).
  :meth:`request_offboard` (MAV_CMD_DO_SET_MODE to OFFBOARD) is accepted only while
  setpoints stream (newer than 0.5 s; PX4 wants > 2 Hz). In OFFBOARD, no setpoint for
  ``offboard_loss_s`` (PX4's COM_OF_LOSS_T, 1 s) is the offboard-loss failsafe: the
  mode becomes HOLD (AUTO_LOITER) and the vehicle holds (PX4 without RC would return
  home).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from doa_daemon.sim.vehicle import GRAVITY_MPS2, Vehicle

__all__ = ["MODE_HOLD", "MODE_OFFBOARD", "MODE_POSCTL", "PositionControlParams",
           "PositionController", "Px4"]

#: PX4 custom_mode values as HEARTBEAT carries them (main mode << 16 | sub mode << 24).
MODE_POSCTL = 3 << 16
MODE_OFFBOARD = 6 << 16
MODE_HOLD = (4 << 16) | (3 << 24)      # AUTO_LOITER

#: PX4 enters OFFBOARD only while setpoints are this fresh (it wants more than 2 Hz) [s]
_STREAMING_S = 0.5


@dataclass(frozen=True)
class PositionControlParams:
    """PX4's multicopter position control gains and limits (``MPC_*`` defaults)."""

    xy_p: float = 0.95             # MPC_XY_P [1/s]
    z_p: float = 1.0               # MPC_Z_P [1/s]
    xy_vel_p: float = 1.8          # MPC_XY_VEL_P_ACC [1/s]
    xy_vel_i: float = 0.4          # MPC_XY_VEL_I_ACC [1/s^2]
    xy_vel_d: float = 0.2          # MPC_XY_VEL_D_ACC [-]
    z_vel_p: float = 4.0           # MPC_Z_VEL_P_ACC [1/s]
    z_vel_i: float = 2.0           # MPC_Z_VEL_I_ACC [1/s^2]
    z_vel_d: float = 0.0           # MPC_Z_VEL_D_ACC [-]
    xy_vel_max_mps: float = 12.0   # MPC_XY_VEL_MAX
    z_vel_max_up_mps: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_down_mps: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)   # MPC_TILTMAX_AIR
    thrust_hover: float = 0.5      # MPC_THR_HOVER
    thrust_min: float = 0.12       # MPC_THR_MIN
    thrust_max: float = 1.0        # MPC_THR_MAX

    @property
    def accel_up_max_mps2(self) -> float:
        """Upward acceleration at full thrust: (T_max / T_hover - 1) g."""
        return (self.thrust_max / self.thrust_hover - 1.0) * GRAVITY_MPS2

    @property
    def accel_down_max_mps2(self) -> float:
        """Downward acceleration at minimum thrust: (1 - T_min / T_hover) g."""
        return (1.0 - self.thrust_min / self.thrust_hover) * GRAVITY_MPS2


class PositionController:
    """PX4's cascade, per axis, for a setpoint whose unused parts are NaN.

        v_sp = K_p (p_sp - p) + v_ff               (position given; v_ff if given)
        v_sp <- |v_sp,xy| <= v_xy,max, -v_up,max <= v_sp,z <= v_down,max
        a_sp = K_v (v_sp - v) + I - K_d a + a_ff   (velocity known; a_ff if given)
        a_sp <- |a_sp,xy| <= g tan(tilt_max), -a_up,max <= a_sp,z <= a_down,max
        I   += K_i e dt,  e = (v_sp - v) - 2 / K_v (a_sp - sat(a_sp))   (horizontal)

    An axis with neither position nor velocity takes the acceleration as given (its
    integrator kept). ``a`` is the vehicle's present acceleration (PX4's D term acts
    on the velocity's derivative). Reference: PX4 ``PositionControl.cpp``.
    """

    def __init__(self, params: PositionControlParams | None = None) -> None:
        self.params = params or PositionControlParams()
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def update(self, pos_sp, vel_sp, acc_sp, pos, vel, acc, dt_s: float) -> np.ndarray:
        p = self.params
        kp = (p.xy_p, p.xy_p, p.z_p)
        kv = (p.xy_vel_p, p.xy_vel_p, p.z_vel_p)
        ki = (p.xy_vel_i, p.xy_vel_i, p.z_vel_i)
        kd = (p.xy_vel_d, p.xy_vel_d, p.z_vel_d)
        v_sp = np.full(3, np.nan)
        for i in range(3):
            if math.isfinite(pos_sp[i]):
                v_sp[i] = kp[i] * (pos_sp[i] - pos[i])
                if math.isfinite(vel_sp[i]):
                    v_sp[i] += vel_sp[i]
            elif math.isfinite(vel_sp[i]):
                v_sp[i] = vel_sp[i]
        vh = math.hypot(v_sp[0], v_sp[1])
        if math.isfinite(vh) and vh > p.xy_vel_max_mps:
            v_sp[:2] *= p.xy_vel_max_mps / vh
        if math.isfinite(v_sp[2]):
            v_sp[2] = min(max(v_sp[2], -p.z_vel_max_up_mps), p.z_vel_max_down_mps)
        a = np.zeros(3)
        err = np.zeros(3)
        for i in range(3):
            ff = acc_sp[i] if math.isfinite(acc_sp[i]) else 0.0
            if math.isfinite(v_sp[i]):
                err[i] = v_sp[i] - vel[i]
                a[i] = kv[i] * err[i] + self.integral[i] - kd[i] * acc[i] + ff
            else:
                a[i] = ff
        limited = self._limit(a)
        # anti-windup as PX4's: horizontally the tracking form (Rundqwist), the error
        # less 2 / K_v times the saturation; vertically no integration that would
        # push a saturated thrust further, and |I_z| <= g
        for i in range(2):
            err[i] -= 2.0 / kv[i] * (a[i] - limited[i])
        if limited[2] != a[2] and err[2] * a[2] > 0.0:
            err[2] = 0.0
        for i in range(3):
            if math.isfinite(v_sp[i]):
                self.integral[i] += ki[i] * err[i] * dt_s
        self.integral[2] = min(max(self.integral[2], -GRAVITY_MPS2), GRAVITY_MPS2)
        return limited

    def _limit(self, a: np.ndarray) -> np.ndarray:
        p = self.params
        out = a.copy()
        out[2] = min(max(out[2], -p.accel_up_max_mps2), p.accel_down_max_mps2)
        h_max = GRAVITY_MPS2 * math.tan(p.tilt_max_rad)
        h = math.hypot(out[0], out[1])
        if h > h_max:
            out[:2] *= h_max / h
        return out


@dataclass
class Setpoint:
    """The setpoint in force: unused parts NaN; ``t_s`` when it arrived (-inf: none)."""

    pos: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    acc: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    yaw_rad: float = math.nan
    t_s: float = -math.inf

    @property
    def acceleration_only(self) -> bool:
        return bool(np.isnan(self.pos).all() and np.isnan(self.vel).all())


class Px4:
    """The autopilot over a vehicle (module docstring); ``advance`` integrates it."""

    def __init__(self, vehicle: Vehicle, *, control: PositionControlParams | None = None,
                 armed: bool = True, custom_mode: int = MODE_OFFBOARD,
                 offboard_loss_s: float = 1.0, control_period_s: float = 0.005,
                 yaw_rad: float = 0.0) -> None:
        self.vehicle = vehicle
        self.controller = PositionController(control)
        self.armed = armed
        self.custom_mode = custom_mode
        self.offboard_loss_s = offboard_loss_s
        self.control_period_s = control_period_s
        self.yaw_rad = yaw_rad
        self.failsafes = 0
        self.setpoint = Setpoint()
        self.hold_ned_m = vehicle.pos.copy()
        self._next_control_s = -math.inf

    @property
    def offboard(self) -> bool:
        return (self.custom_mode >> 16) & 0xFF == 6

    @property
    def flying_setpoints(self) -> bool:
        """The setpoints fly the vehicle: armed, in OFFBOARD, and one has come."""
        return self.armed and self.offboard and math.isfinite(self.setpoint.t_s)

    def q_ned_from_body(self) -> np.ndarray:
        return self.vehicle.q_ned_from_body(self.yaw_rad)

    # ------------------------------------------------------------------ setpoints
    def set_setpoint(self, t_s: float, pos=None, vel=None, acc=None,
                     yaw_rad: float = math.nan) -> None:
        """A new setpoint at ``t_s``; parts not given (None or NaN) are not used."""
        sp = Setpoint(t_s=t_s, yaw_rad=yaw_rad)
        for dst, src in ((sp.pos, pos), (sp.vel, vel), (sp.acc, acc)):
            if src is not None:
                dst[:] = src
        was_acceleration = self.setpoint.acceleration_only
        self.setpoint = sp
        if self.flying_setpoints and sp.acceleration_only:
            self.vehicle.command(np.nan_to_num(sp.acc))     # as it is, at once
        elif was_acceleration:
            self._next_control_s = -math.inf                # the cascade runs at once

    def acceleration_setpoint(self, t_s: float, accel_ned_mps2) -> None:
        self.set_setpoint(t_s, acc=accel_ned_mps2)

    def position_setpoint(self, t_s: float, pos_ned_m, vel_ff_ned_mps=None,
                          yaw_rad: float = math.nan) -> None:
        self.set_setpoint(t_s, pos=pos_ned_m, vel=vel_ff_ned_mps, yaw_rad=yaw_rad)

    def request_offboard(self, t_s: float) -> bool:
        """MAV_CMD_DO_SET_MODE to OFFBOARD: accepted only while setpoints stream."""
        if t_s - self.setpoint.t_s < _STREAMING_S:
            self.custom_mode = MODE_OFFBOARD
            self._next_control_s = -math.inf
            return True
        return False

    # ------------------------------------------------------------------ physics
    def advance(self, t_s: float, duration_s: float) -> None:
        """Fly from ``t_s`` for ``duration_s``: the control runs on its own period."""
        end = t_s + duration_s
        t = t_s
        v = self.vehicle
        while t < end - 1e-12:
            if t >= self._next_control_s - 1e-12:
                self._control(t)
                self._next_control_s = t + self.control_period_s
            step = min(end - t, max(self._next_control_s - t, v.params.step_s))
            v.advance(step)
            t += step

    def _control(self, t_s: float) -> None:
        """One control period: the failsafe, the mode, and the command they give."""
        v, sp = self.vehicle, self.setpoint
        if self.offboard and math.isfinite(sp.t_s) and t_s - sp.t_s > self.offboard_loss_s:
            self.custom_mode = MODE_HOLD            # offboard loss (COM_OF_LOSS_T)
            self.failsafes += 1
            self.hold_ned_m = v.pos.copy()
        if not self.armed:
            v.command((0.0, 0.0, 0.0))
            self.controller.reset()
            return
        if self.flying_setpoints:
            self.hold_ned_m = v.pos.copy()
            if math.isfinite(sp.yaw_rad):
                self.yaw_rad = sp.yaw_rad
            if sp.acceleration_only:
                v.command(np.nan_to_num(sp.acc))    # no feedback, integrator kept
                return
            pos_sp, vel_sp, acc_sp = sp.pos, sp.vel, sp.acc
        else:
            pos_sp, vel_sp, acc_sp = self.hold_ned_m, np.full(3, np.nan), np.full(3, np.nan)
        v.command(self.controller.update(pos_sp, vel_sp, acc_sp, v.pos, v.vel, v.acc,
                                         self.control_period_s))
