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
setpoint (a NaN first sample once anchored the hold at NaN for good).

Each ego sample is stamped with the time it is valid at, on our monotonic clock:
PX4's ``time_boot_ms`` (``time_usec`` for ODOMETRY) moved by :class:`BootClock`.
The receive time is later by the link's delay and jitter (a loaded telemetry link:
tens of milliseconds), which would otherwise place radar frames with a pose that
old.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from doa_daemon.config import Px4Config
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.px4.messages import PX4_CUSTOM_MAIN_MODE_OFFBOARD

__all__ = ["BootClock", "VehicleMonitor", "VehicleStatus"]

#: a time_boot that goes back by more than this is a reboot of the autopilot [ns]
_REBOOT_STEP_NS = 1_000_000_000


class BootClock:
    """The autopilot's boot time on our monotonic clock: t = t_boot + offset.

    The offset is the least receive-minus-boot difference seen, that of the sample
    that crossed the link fastest (a one-way delay cannot be negative: the lower
    envelope of the differences is the clock offset plus the least delay, the usual
    minimum filter of one-way time transfer; Paxson, "On calibrating measurements of
    packet transit times", SIGMETRICS 1998). It may grow by at most
    ``max_drift_ppm`` of the elapsed time, so that it follows the two clocks'
    drift but not a delayed sample; it is taken at once when smaller, and restarted
    when the autopilot reboots (its boot time goes back). A stamped time is never
    later than the receive time.
    """

    def __init__(self, max_drift_ppm: float = 200.0) -> None:
        self.max_drift = max_drift_ppm * 1e-6
        self.offset_ns: int | None = None
        self._last_boot_ns = 0
        self._last_rx_ns = 0
        self.reboots = 0

    def valid_ns(self, boot_ns: int, rx_ns: int) -> int:
        """The local time a sample stamped ``boot_ns`` by the autopilot is valid at."""
        diff = rx_ns - boot_ns
        if self.offset_ns is None or boot_ns < self._last_boot_ns - _REBOOT_STEP_NS:
            if self.offset_ns is not None:
                self.reboots += 1
            self.offset_ns = diff
        else:
            grown = self.offset_ns + int(self.max_drift * max(0, rx_ns - self._last_rx_ns))
            self.offset_ns = min(grown, diff)
        self._last_boot_ns, self._last_rx_ns = boot_ns, rx_ns
        return min(boot_ns + self.offset_ns, rx_ns)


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
        self.clock = BootClock()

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
            valid = self.clock.valid_ns(msg.time_boot_ms * 1_000_000, t_ns)
            self.ego.set_position(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, t_ns, valid)
        elif kind == "ATTITUDE_QUATERNION":
            if not self._finite(msg.q1, msg.q2, msg.q3, msg.q4):
                return "rejected"
            valid = self.clock.valid_ns(msg.time_boot_ms * 1_000_000, t_ns)
            self.ego.set_attitude(msg.q1, msg.q2, msg.q3, msg.q4, t_ns, valid)
        elif kind == "ODOMETRY":
            if msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED:
                if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, *msg.q):
                    return "rejected"
                valid = self.clock.valid_ns(msg.time_usec * 1000, t_ns)
                self.ego.set_position(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, t_ns, valid)
                self.ego.set_attitude(*msg.q, t_ns=t_ns, valid_ns=valid)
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
