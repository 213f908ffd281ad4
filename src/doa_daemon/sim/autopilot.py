"""A PX4 stand-in for closed-loop simulation: the offboard setpoints, flown on a vehicle model.

PX4 takes two kinds of SET_POSITION_TARGET_LOCAL_NED from the daemon
(notes/px4-offboard.md): acceleration-only setpoints during a manoeuvre, which it
turns into thrust and attitude with no position or velocity feedback, and
position setpoints otherwise, which its multicopter position controller tracks.
This module is that autopilot, over :class:`~doa_daemon.sim.vehicle.Vehicle`:

* acceleration setpoint a_sp: the vehicle is commanded a_sp (its dead time, tilt
  lag, tilt limit and drag apply, as in PX4);
* position setpoint p_sp: PX4's cascaded position controller (``mc_pos_control``,
  ``PositionControl``) with its default gains,

      v_sp = sat(K_p (p_sp - p), v_max),    a = K_v (v_sp - v) + K_i int (v_sp - v) dt,

  per horizontal axis pair and for the vertical, run every ``period_s``; the
  acceleration goes to the same vehicle model (PX4's own loop also has to tilt).

The controller keeps no state across a switch to acceleration setpoints except
its integrator, which is frozen meanwhile, as PX4's is while it does not run.
Time is passed in; nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from doa_daemon.sim.vehicle import Vehicle

__all__ = ["Autopilot", "PositionGains"]


@dataclass(frozen=True)
class PositionGains:
    """PX4's multicopter position-control defaults (parameter names in brackets)."""

    xy_p_per_s: float = 0.95            # MPC_XY_P
    xy_vel_p_per_s: float = 1.8         # MPC_XY_VEL_P_ACC
    xy_vel_i_per_s2: float = 0.4        # MPC_XY_VEL_I_ACC
    z_p_per_s: float = 1.0              # MPC_Z_P
    z_vel_p_per_s: float = 4.0          # MPC_Z_VEL_P_ACC
    z_vel_i_per_s2: float = 2.0         # MPC_Z_VEL_I_ACC
    xy_vel_max_mps: float = 12.0        # MPC_XY_VEL_MAX
    z_vel_max_up_mps: float = 3.0       # MPC_Z_VEL_MAX_UP
    z_vel_max_down_mps: float = 1.5     # MPC_Z_VEL_MAX_DN
    period_s: float = 0.005             # the controller's rate (EKF output, 200 Hz)


class Autopilot:
    """Flies a :class:`Vehicle` on acceleration or position setpoints (module docstring)."""

    def __init__(self, vehicle: Vehicle, gains: PositionGains | None = None) -> None:
        self.vehicle = vehicle
        self.gains = gains or PositionGains()
        self.mode = "position"
        self.pos_sp_ned_m = vehicle.pos.copy()
        self.vel_ff_ned_mps = np.zeros(3)
        self.accel_sp_ned_mps2 = np.zeros(3)
        self._integral = np.zeros(3)
        self._next_control_s = 0.0
        self._a = np.zeros(3)

    def acceleration_setpoint(self, accel_ned_mps2) -> None:
        """An acceleration-only setpoint: commanded as it is, from now on."""
        self.mode = "acceleration"
        self.accel_sp_ned_mps2[:] = accel_ned_mps2
        self.vehicle.command(self.accel_sp_ned_mps2)

    def position_setpoint(self, pos_ned_m, vel_ff_ned_mps=(0.0, 0.0, 0.0)) -> None:
        """A position setpoint (with an optional velocity feed-forward)."""
        if self.mode != "position":
            self._next_control_s = 0.0        # the controller runs at once
        self.mode = "position"
        self.pos_sp_ned_m[:] = pos_ned_m
        self.vel_ff_ned_mps[:] = vel_ff_ned_mps

    def _control(self) -> None:
        g, v = self.gains, self.vehicle
        e = self.pos_sp_ned_m - v.pos
        vel_sp = np.empty(3)
        vel_sp[:2] = g.xy_p_per_s * e[:2] + self.vel_ff_ned_mps[:2]
        vh = math.hypot(vel_sp[0], vel_sp[1])
        if vh > g.xy_vel_max_mps:
            vel_sp[:2] *= g.xy_vel_max_mps / vh
        vel_sp[2] = min(max(g.z_p_per_s * e[2] + self.vel_ff_ned_mps[2],
                            -g.z_vel_max_up_mps), g.z_vel_max_down_mps)
        ev = vel_sp - v.vel
        self._integral += ev * g.period_s
        a = self._a
        a[:2] = g.xy_vel_p_per_s * ev[:2] + g.xy_vel_i_per_s2 * self._integral[:2]
        a[2] = g.z_vel_p_per_s * ev[2] + g.z_vel_i_per_s2 * self._integral[2]
        v.command(a)

    def advance(self, t_s: float, duration_s: float) -> None:
        """Fly from ``t_s`` for ``duration_s`` (the position loop runs on its own period)."""
        end = t_s + duration_s
        t = t_s
        while t < end - 1e-12:
            if self.mode == "position" and t >= self._next_control_s - 1e-12:
                self._control()
                self._next_control_s = t + self.gains.period_s
            step = end - t
            if self.mode == "position":
                step = min(step, max(self._next_control_s - t, self.vehicle.params.step_s))
            self.vehicle.advance(step)
            t += step
