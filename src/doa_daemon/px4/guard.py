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

Setpoints the daemon relays from the user's offboard application
(:mod:`doa_daemon.px4.relay`) are its, not ours to rewrite: :meth:`SetpointGuard.refuse`
says why one may not reach PX4 (the relay then drops it, and holds if none valid
follows). Only the fields its type_mask uses are judged, as PX4 reads no others:
every one finite; a local position within ``px4.position_limit_m``, an
acceleration within ``avoidance.a_max_mps2`` per axis, |yaw| <= pi; a global
position a latitude and longitude on the Earth; an attitude a unit quaternion
(within 10 %) and a thrust in [0, 1] (or [-1, 1] per body axis).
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
_GLOBAL_ID = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT
_ATTITUDE_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
# type_mask bits of SET_POSITION_TARGET_*: the fields each one ignores
_USES = ((1, "x"), (2, "y"), (4, "z"), (8, "vx"), (16, "vy"), (32, "vz"), (64, "afx"),
         (128, "afy"), (256, "afz"), (1024, "yaw"), (2048, "yaw_rate"))
_GLOBAL_USES = ((1, "lat_int"), (2, "lon_int"), (4, "alt"), *_USES[3:])
# type_mask bits of SET_ATTITUDE_TARGET: body rates, thrust, attitude ignored
_ATT_RATE_BITS = ((1, 0), (2, 1), (4, 2))
_ATT_IGNORE_THRUST, _ATT_IGNORE_ATTITUDE = 64, 128
_QUATERNION_TOLERANCE = 0.1
_DEG_E7 = 10_000_000
_TOLERANCE = 1e-6   # relative: the projection meets the box to its own tolerance
_FIELDS = tuple(name for _, name in _USES)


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

    def refuse(self, msg: mavlink.MAVLink_message) -> str:
        """Why a relayed setpoint may not reach PX4 ("" when it may): see the module
        docstring; counted in :attr:`counts` as ``relayed_<reason>``."""
        msg_id = msg.get_msgId()
        if msg_id == _SETPOINT_ID:
            reason = self._refuse_local(msg)
        elif msg_id == _GLOBAL_ID:
            reason = self._refuse_global(msg)
        elif msg_id == _ATTITUDE_ID:
            reason = self._refuse_attitude(msg)
        else:
            return ""
        self.checked += 1
        if reason:   # the relay reports it (dropped, not replaced: not on_violation)
            key = f"relayed_{reason}"
            self.counts[key] = self.counts.get(key, 0) + 1
        return reason

    def _refuse_common(self, msg, uses) -> str:
        used = {name: getattr(msg, name) for bit, name in uses if not msg.type_mask & bit}
        if not all(math.isfinite(v) for v in used.values()):
            return "not_finite"
        a = self.a_max_mps2 * (1.0 + _TOLERANCE)
        if any(abs(used.get(f, 0.0)) > a for f in ("afx", "afy", "afz")):
            return "acceleration_out_of_limits"
        if abs(used.get("yaw", 0.0)) > math.pi:
            return "yaw_out_of_limits"
        return ""

    def _refuse_local(self, msg) -> str:
        reason = self._refuse_common(msg, _USES)
        lim = self.position_limit_m
        if not reason and any(abs(getattr(msg, f)) > lim for bit, f in _USES[:3]
                              if not msg.type_mask & bit):
            reason = "position_out_of_limits"
        return reason

    def _refuse_global(self, msg) -> str:
        reason = self._refuse_common(msg, _GLOBAL_USES)
        if not reason and ((not msg.type_mask & 1 and abs(msg.lat_int) > 90 * _DEG_E7)
                           or (not msg.type_mask & 2 and abs(msg.lon_int) > 180 * _DEG_E7)):
            reason = "position_out_of_limits"
        return reason

    def _refuse_attitude(self, msg) -> str:
        mask = msg.type_mask
        values = [(msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)[i]
                  for bit, i in _ATT_RATE_BITS if not mask & bit]
        if not mask & _ATT_IGNORE_ATTITUDE:
            values += list(msg.q)
        thrust_body = list(getattr(msg, "thrust_body", ()) or ())
        if not mask & _ATT_IGNORE_THRUST:
            values += [msg.thrust, *thrust_body]
        if not all(math.isfinite(v) for v in values):
            return "not_finite"
        if not mask & _ATT_IGNORE_ATTITUDE and abs(
                math.sqrt(sum(c * c for c in msg.q)) - 1.0) > _QUATERNION_TOLERANCE:
            return "attitude_not_a_rotation"
        if not mask & _ATT_IGNORE_THRUST and not (
                0.0 <= msg.thrust <= 1.0 and all(-1.0 <= t <= 1.0 for t in thrust_body)):
            return "thrust_out_of_limits"
        return ""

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
