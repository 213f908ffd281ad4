"""What we know of the vehicle: its heartbeat, flight mode and ego state.

PX4 sends HEARTBEAT at 1 Hz, LOCAL_POSITION_NED and ATTITUDE_QUATERNION at the rate
we request (MAV_CMD_SET_MESSAGE_INTERVAL), or ODOMETRY. Only messages from the
configured autopilot (target system/component) count. The link is *up* while a
heartbeat came within ``px4.heartbeat_timeout_s``; the ego state is *fresh* while
both position and attitude are younger than ``px4.ego_timeout_s``. Transitions are
reported once (the caller logs them), never per message.

A sample with a non-finite number (position, velocity, quaternion) is rejected
and counted (:attr:`VehicleMonitor.rejected_samples`): the ego state keeps its
previous value and ages, so a NaN can never anchor the nominal path or reach a
setpoint (issue 10: a NaN first sample anchored the hold at NaN for good).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from doa_daemon.config import Px4Config
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.px4.messages import PX4_CUSTOM_MAIN_MODE_OFFBOARD

__all__ = ["VehicleMonitor", "VehicleStatus"]


@dataclass
class VehicleStatus:
    heartbeats: int = 0
    last_heartbeat_ns: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    link_up: bool = False

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def offboard(self) -> bool:
        """PX4 packs its main mode in bits 16-23 of custom_mode."""
        return (self.custom_mode >> 16) & 0xFF == PX4_CUSTOM_MAIN_MODE_OFFBOARD


class VehicleMonitor:
    """Consumes the autopilot's messages into :class:`VehicleStatus` and :class:`EgoState`."""

    def __init__(self, cfg: Px4Config, ego: EgoState | None = None) -> None:
        self.cfg = cfg
        self.ego = ego if ego is not None else EgoState()
        self.status = VehicleStatus()
        self.ignored_foreign = 0
        self.rejected_samples = 0

    def _finite(self, *values: float) -> bool:
        if all(math.isfinite(v) for v in values):
            return True
        self.rejected_samples += 1
        return False

    def on_message(self, msg: mavlink.MAVLink_message, t_ns: int) -> str | None:
        """Apply one message; return "link_up", "mode" (custom mode or armed state
        changed) or "rejected" (a non-finite ego sample) on those events."""
        if (msg.get_srcSystem() != self.cfg.target_system
                or (self.cfg.target_component and
                    msg.get_srcComponent() != self.cfg.target_component)):
            self.ignored_foreign += 1
            return None
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
                return "rejected"
            self.ego.set_position(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, t_ns)
        elif kind == "ATTITUDE_QUATERNION":
            if not self._finite(msg.q1, msg.q2, msg.q3, msg.q4):
                return "rejected"
            self.ego.set_attitude(msg.q1, msg.q2, msg.q3, msg.q4, t_ns)
        elif kind == "ODOMETRY":
            if msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED:
                if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, *msg.q):
                    return "rejected"
                self.ego.set_position(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, t_ns)
                self.ego.set_attitude(*msg.q, t_ns=t_ns)
        elif kind == "HEARTBEAT":
            st = self.status
            was_up, old_mode, was_armed = st.link_up, st.custom_mode, st.armed
            st.heartbeats += 1
            st.last_heartbeat_ns = t_ns
            st.base_mode, st.custom_mode = msg.base_mode, msg.custom_mode
            st.system_status = msg.system_status
            st.link_up = True
            if not was_up:
                return "link_up"
            if old_mode != st.custom_mode or was_armed != st.armed:
                return "mode"
        return None

    def check_link(self, now_ns: int) -> str | None:
        """Declare the link lost when the heartbeat is overdue; return "link_lost" once."""
        st = self.status
        timeout_ns = int(self.cfg.heartbeat_timeout_s * 1e9)
        if st.link_up and now_ns - st.last_heartbeat_ns > timeout_ns:
            st.link_up = False
            return "link_lost"
        return None

    def ego_fresh(self, now_ns: int) -> bool:
        return self.ego.age_ns(now_ns) <= int(self.cfg.ego_timeout_s * 1e9)
