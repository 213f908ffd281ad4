"""The vehicle's side of the service: the MAVLink link to PX4 (codec and signing, the
endpoint opened and reopened, the streams requested), what PX4 says (ego samples,
modes, foreign sources, a vehicle never heard), the mode policy's events and the
extra outputs to PX4 (the relay to the user's application, OBSTACLE_DISTANCE).

The mixin :class:`VehicleLink` is one concern of :class:`~doa_daemon.daemon.Daemon`.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from doa_daemon.config import Config
from doa_daemon.px4 import messages
from doa_daemon.px4.link import (
    FOREIGN_SOURCES_NAMED,
    MavlinkCodec,
    MavlinkEndpoint,
    mavlink,
    parse_connection,
)
from doa_daemon.px4.relay import Relay
from doa_daemon.px4.signing import SigningClock, configured_secret

if TYPE_CHECKING:
    from doa_daemon.daemon.service import Daemon

__all__ = ["EndpointOutput", "VehicleLink"]


_EGO_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY")


class EndpointOutput:
    """The setpoint stream's output (doa_daemon.stream.SetpointOutput): MAVLink through
    the daemon's endpoint, stamped in ms since the daemon started; not ready without
    an endpoint."""

    def __init__(self, daemon: Daemon) -> None:
        self._daemon = daemon

    @property
    def ready(self) -> bool:
        return self._daemon.endpoint is not None

    def acceleration(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        d, px4 = self._daemon, self._daemon.cfg.px4
        return d.endpoint.send(messages.acceleration_setpoint(
            d._boot_ms(stamp_ns), px4.target_system, px4.target_component, accel_ned_mps2))

    def position(self, pos_ned_m: np.ndarray, yaw_rad: float, stamp_ns: int) -> bool:
        d, px4 = self._daemon, self._daemon.cfg.px4
        return d.endpoint.send(messages.position_setpoint(
            d._boot_ms(stamp_ns), px4.target_system, px4.target_component, pos_ned_m,
            yaw_rad))


class VehicleLink:
    """The daemon's vehicle concern: the link, what PX4 says, the mode policy's events."""

    # -- the relay nominal (px4.nominal = "relay": doa_daemon.px4.relay) ---------------
    def _wire_relay(self) -> Relay | None:
        """The relay in front of the user's offboard application, or None. Its setpoints
        are the core's nominal; the stream yields to them while it is in charge."""
        if self.cfg.px4.nominal != "relay":
            return None
        self.codec.keep_unknown = True     # PX4's frames of ids we lack reach it too
        relay = Relay(self.cfg, nominal=self.core.nominal, ego=self.core.ego,
                      guard=self.setpoint_guard, manoeuvre=lambda: self.core.evasive_active,
                      anchor=self.core.anchor, vehicle=lambda: self.endpoint,
                      vehicle_codec=self.codec, log=self.log,
                      call=lambda site, fn, *args: self.guard.call(site, fn, *args))
        self.stream.relay = relay
        return relay

    def _make_codec(self, cfg: Config) -> MavlinkCodec:
        px4 = cfg.px4
        if px4.signing == "off":
            return MavlinkCodec(px4.source_system, px4.source_component)
        secret = configured_secret(px4)   # ConfigError: start-up fails
        clock = SigningClock(Path(px4.signing_state_dir) / "mavlink-signing-timestamp",
                             on_error=lambda reason: self.log.warning(
                                 "signing_state_unavailable", reason=reason))
        self.log.info("mavlink_signing", mode=px4.signing, link_id=px4.signing_link_id,
                      restored_timestamp=clock.restored)
        return MavlinkCodec(px4.source_system, px4.source_component, secret=secret,
                            clock=clock, link_id=px4.signing_link_id,
                            require_signed=px4.signing == "require")

    def _on_guard_violation(self, reason: str, detail: str) -> None:
        self.log.error("setpoint_guard", reason=reason, setpoint=detail,
                       action="clipped" if reason.endswith("clipped") else "replaced by a hold")

    def _observe_vehicle(self, now_ns: int) -> None:
        st = self.vehicle.status
        for event in self.policy.observe(st):
            if event == "control_gained":
                if self.core.ego.known:
                    self.core.anchor(now_ns)   # hold where the vehicle is now
                self.log.info("vehicle_control_gained", custom_mode=st.custom_mode,
                              armed=st.armed, nominal="re-anchored here")
            elif event == "control_lost":
                self.log.warning("vehicle_control_lost", custom_mode=st.custom_mode,
                                 armed=st.armed, offboard=st.offboard, link_up=st.link_up,
                                 evasive_output="suppressed",
                                 stream="position hold at the vehicle's position")
            elif event == "mode_requests_ended":
                self.log.warning("offboard_requests_ended", custom_mode=st.custom_mode,
                                 reason="the pilot or a failsafe chose another mode",
                                 until="restart or SIGUSR1")

    def rearm_mode_requests(self) -> None:
        enabled = self.policy.rearm_mode_requests()
        self.log.info("offboard_requests_rearmed", enabled=enabled,
                      allow_mode_switch=self.cfg.px4.allow_mode_switch)

    def _on_mavlink(self, msg, t_ns: int) -> None:
        if self.relay is not None:
            self.guard.call("relay_to_application", self.relay.from_vehicle, msg)
        self.guard.call("mavlink_input", self._handle_mavlink, msg, t_ns)

    def _handle_mavlink(self, msg, t_ns: int) -> None:
        event = self.vehicle.on_message(msg, t_ns)
        if event == "rejected":
            if self.vehicle.rejected_samples == 1:
                self.log.warning("ego_sample_rejected", message=msg.get_type(),
                                 reason="not finite", ego="previous sample kept")
            return
        if msg.get_type() == "HEARTBEAT":
            self._observe_vehicle(t_ns)
        if msg.get_type() in _EGO_MESSAGES and msg.get_srcSystem() == self.cfg.px4.target_system:
            self.core.ego_updated(t_ns)
        if event == "link_up":
            st = self.vehicle.status
            self.log.info("vehicle_link_up", system=msg.get_srcSystem(),
                          armed=st.armed, offboard=st.offboard,
                          custom_mode=st.custom_mode)
            self._request_streams()
        elif event == "mode":
            self.log.info("vehicle_mode", custom_mode=self.vehicle.status.custom_mode,
                          offboard=self.vehicle.status.offboard,
                          armed=self.vehicle.status.armed)

    def _request_streams(self) -> None:
        px4 = self.cfg.px4
        for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                       mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            self.endpoint.send(messages.request_message_interval(
                px4.target_system, px4.target_component, msg_id, px4.ego_stream_rate_hz))

    def _on_foreign_source(self, addr: tuple[str, int]) -> None:
        """Once per source other than the pinned vehicle (px4/link.py)."""
        self._foreign_sources += 1
        peer = self.endpoint.peer if self.endpoint is not None else None
        extra = ({"further_sources": "counted only (mavlink_foreign_datagrams)"}
                 if self._foreign_sources == FOREIGN_SOURCES_NAMED else {})
        self.log.warning("mavlink_foreign_source", source=f"{addr[0]}:{addr[1]}",
                         peer=f"{peer[0]}:{peer[1]}" if peer else None,
                         action="ignored: not the vehicle" if peer is None
                         else "ignored: the vehicle is pinned", **extra)

    def _on_mavlink_error(self, reason: str) -> None:
        self.log.warning("mavlink_port_lost", reason=reason)
        self.endpoint = None
        delay, _ = self._mavlink_backoff.failed()
        self._schedule_mavlink_open(delay)

    def _schedule_mavlink_open(self, delay_s: float) -> None:
        loop = asyncio.get_running_loop()
        self._mavlink_retry = loop.call_later(
            delay_s, lambda: asyncio.ensure_future(self._open_mavlink()))

    async def _open_mavlink(self) -> None:
        spec = parse_connection(self.cfg.px4.connection)
        px4 = self.cfg.px4
        peer = None
        if px4.peer_address:
            host, _, port = px4.peer_address.rpartition(":")
            peer = (host, int(port))
        endpoint = MavlinkEndpoint(
            spec, self.codec, self._on_mavlink, self._on_mavlink_error, time.monotonic_ns,
            peer=peer, target_system=px4.target_system, target_component=px4.target_component,
            on_peer=lambda addr: self.log.info("mavlink_peer_pinned", peer=f"{addr[0]}:{addr[1]}",
                                               authenticated=self.codec.checker is not None,
                                               until="the process ends"),
            on_foreign=self._on_foreign_source, guard=self.setpoint_guard)
        try:
            await endpoint.open()
        except OSError as exc:
            delay, begins = self._mavlink_backoff.failed()
            if begins:
                self.log.warning("mavlink_unavailable", connection=self.cfg.px4.connection,
                                 reason=str(exc), retry_s=delay)
            self._schedule_mavlink_open(delay)
            return
        self._mavlink_backoff.opened()
        self.endpoint = endpoint
        self.log.info("mavlink_open", connection=self.cfg.px4.connection,
                      local=endpoint.local_address)

    def _check_vehicle_heard(self, now: int) -> None:
        """One warning when no HEARTBEAT came within px4.heartbeat_timeout_s of READY."""
        px4 = self.cfg.px4
        if (self._not_heard_logged or not self._ready_ns or self.vehicle.status.heartbeats
                or now - self._ready_ns <= int(px4.heartbeat_timeout_s * 1e9)):
            return
        self._not_heard_logged = True
        c = self.codec.counters
        if self.endpoint is None:
            hint = f"the link {px4.connection} is not open (see mavlink_unavailable)"
        elif self.vehicle.ignored_foreign:
            hint = (f"{self.vehicle.ignored_foreign} messages came from other system or "
                    f"component ids: is px4.target_system ({px4.target_system}) / "
                    f"target_component ({px4.target_component}) right?")
        elif c.bad_bytes and not c.messages_in:
            hint = ("bytes arrive but none decode as MAVLink: is the baud rate in "
                    "px4.connection the autopilot's (SER_TEL2_BAUD)?")
        else:
            hint = ("nothing arrives: is PX4 running and sending here? PX4 SITL: "
                    "px4.connection = \"udpin:0.0.0.0:14540\"; a Pixhawk: TELEM2 with "
                    "MAV_1_MODE = Onboard at the baud in px4.connection")
        self.log.warning("vehicle_not_heard", connection=px4.connection,
                         waited_s=round((now - self._ready_ns) / 1e9, 1),
                         evasive_output="none until PX4 is heard", hint=hint)

    def _publish_obstacles(self, now: int) -> None:
        """OBSTACLE_DISTANCE when its period is due (after this tick's setpoint: it
        never delays one); a pause of PX4's obstacle data is logged once each way."""
        event = self.obstacles.tick(now, (now - self.boot_ns) // 1000)
        if event == "paused":
            self.log.warning("obstacle_distance_paused", sent=self.obstacles.sent,
                             reason="no radar frame with a usable pose for 0.5 s",
                             px4="Collision Prevention without data: the pilot cannot "
                                 "move in Position mode; PX4 switches to Hold after 5 s")
        elif event == "resumed":
            self.log.info("obstacle_distance_resumed", rate_hz=self.cfg.obstacle_distance.rate_hz)
