"""The last line of defence: every setpoint is checked just before it is encoded.

Whatever happens upstream (a NaN from a degenerate input, a defect in a stage, a
value the configuration's validation did not foresee), no
SET_POSITION_TARGET_LOCAL_NED leaves with a non-finite field or outside the
configured limits:

- acceleration setpoints (type_mask 3135): every NED component finite and within
  the actuator box |a_i| <= ``avoidance.a_max_mps2`` that the projection enforces;
  a finite component outside the box is clipped to it, a non-finite setpoint is
  replaced;
- position setpoints (type_mask 2552): position and yaw finite, |yaw| <= pi and
  every coordinate within ``px4.position_limit_m`` of the local origin, or the
  setpoint is replaced;
- any other setpoint (velocity, or a mask we do not send): every field finite.

A replaced setpoint becomes a hold: the last position setpoint that passed
(re-stamped), or before there was one, a zero-velocity setpoint (PX4 brakes to a
stop where it is). Every case is counted in :attr:`SetpointGuard.counts` and
reported through ``on_violation(reason, detail)`` the first time each reason
occurs (the service logs it). Other messages pass unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from doa_daemon.px4.messages import (
    TYPE_MASK_ACCELERATION,
    TYPE_MASK_POSITION,
    position_setpoint,
    velocity_setpoint,
)

__all__ = ["SetpointGuard"]

_SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_TOLERANCE = 1e-6   # relative: the projection meets the box to its own tolerance
_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")


class SetpointGuard:
    """Checks (and where needed clips or replaces) each outgoing setpoint."""

    def __init__(self, a_max_mps2: float, position_limit_m: float,
                 on_violation: Callable[[str, str], None] | None = None) -> None:
        if not (math.isfinite(a_max_mps2) and a_max_mps2 > 0
                and math.isfinite(position_limit_m) and position_limit_m > 0):
            raise ValueError("the guard's limits must be finite and positive")
        self.a_max_mps2 = a_max_mps2
        self.position_limit_m = position_limit_m
        self.on_violation = on_violation
        self.checked = 0
        self.counts: dict[str, int] = {}
        self._hold: tuple[float, float, float, float] | None = None

    def filter(self, msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
        """``msg`` itself when it is safe, else its clipped or hold replacement."""
        if msg.get_msgId() != _SETPOINT_ID:
            return msg
        self.checked += 1
        finite = all(math.isfinite(getattr(msg, f)) for f in _FIELDS)
        if msg.type_mask == TYPE_MASK_ACCELERATION:
            if not finite:
                return self._replace(msg, "acceleration_not_finite",
                                     f"({msg.afx}, {msg.afy}, {msg.afz}) m/s^2")
            a = self.a_max_mps2
            if max(abs(msg.afx), abs(msg.afy), abs(msg.afz)) > a * (1.0 + _TOLERANCE):
                detail = f"({msg.afx}, {msg.afy}, {msg.afz}) m/s^2 beyond +-{a}"
                msg.afx, msg.afy, msg.afz = (min(a, max(-a, v))
                                             for v in (msg.afx, msg.afy, msg.afz))
                self._count("acceleration_clipped", detail)
            return msg
        if msg.type_mask == TYPE_MASK_POSITION:
            if not finite:
                return self._replace(msg, "position_not_finite",
                                     f"({msg.x}, {msg.y}, {msg.z}) m, yaw {msg.yaw}")
            lim = self.position_limit_m
            if max(abs(msg.x), abs(msg.y), abs(msg.z)) > lim or abs(msg.yaw) > math.pi:
                return self._replace(msg, "position_out_of_limits",
                                     f"({msg.x}, {msg.y}, {msg.z}) m beyond +-{lim}, "
                                     f"yaw {msg.yaw}")
            self._hold = (msg.x, msg.y, msg.z, msg.yaw)
            return msg
        if not finite:
            return self._replace(msg, "setpoint_not_finite", f"type_mask {msg.type_mask}")
        return msg

    def _count(self, reason: str, detail: str) -> None:
        n = self.counts.get(reason, 0)
        self.counts[reason] = n + 1
        if n == 0 and self.on_violation is not None:
            self.on_violation(reason, detail)

    def _replace(self, msg, reason: str, detail: str) -> mavlink.MAVLink_message:
        self._count(reason, detail)
        if self._hold is not None:
            x, y, z, yaw = self._hold
            return position_setpoint(msg.time_boot_ms, msg.target_system,
                                     msg.target_component, (x, y, z), yaw)
        return velocity_setpoint(msg.time_boot_ms, msg.target_system, msg.target_component,
                                 (0.0, 0.0, 0.0))
