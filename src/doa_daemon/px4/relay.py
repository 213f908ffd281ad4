"""The relay: the daemon as a safety layer in front of the user's own offboard application.

With ``px4.nominal = "relay"`` the daemon listens on a second MAVLink endpoint,
``px4.relay_connection``, for an offboard application (a MAVSDK script, a ROS 2
node through MAVROS, a pymavlink planner) and stands between it and PX4 as a
MAVLink router would: the application speaks to the daemon as it would to PX4.

- **Forwarded as they are.** Every frame the application sends reaches PX4 byte for
  byte (header, sequence number, system and component ids, payload), and every
  frame PX4 sends reaches the application so: setpoints (SET_POSITION_TARGET_LOCAL_NED,
  SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET), commands (COMMAND_LONG,
  COMMAND_INT: arming, mode changes, take-off), parameter and mission traffic, its
  HEARTBEAT, and messages of ids the daemon's dialect lacks. PX4 therefore sees the
  application as a component of its own (its ids and sequence), beside the daemon's
  (``px4.source_system`` / ``source_component``); the application sees only PX4's
  frames, never the daemon's own (its HEARTBEAT, setpoints, NAMED_VALUE_FLOAT).
  Where the daemon signs toward PX4 (``px4.signing``) a forwarded frame is re-signed
  by the daemon (its key, link id and timestamps; header and payload unchanged, the
  CRC recomputed for the signed flag); one that cannot be (MAVLink 1, an id whose
  CRC_EXTRA is unknown) is dropped and counted. The application's side is not
  signed: PX4's signed frames reach it with their signature, which a receiver
  without the key ignores.
- **The application's setpoint is the nominal.** Its latest valid setpoint is the
  barrier's nominal input (:meth:`~doa_daemon.px4.nominal.NominalController.follow`,
  the daemon's one PD model of PX4's tracking); a local setpoint in a body or offset
  frame is turned into local NED with the vehicle's pose, a global one with PX4's
  GPS_GLOBAL_ORIGIN (and HOME_POSITION for a relative altitude); what cannot be
  turned (an attitude setpoint, a global one before the origin is known) brakes.
  While a manoeuvre is in force its setpoints are withheld (counted) and the
  evasive acceleration flies; the moment the manoeuvre has settled
  (``Core.manoeuvre_ended``) the latest one is forwarded again, unchanged, and the
  application is back in charge (:meth:`Relay.in_charge`).
- **Guarded.** A setpoint the guard refuses (:meth:`SetpointGuard.refuse`: a
  non-finite field that PX4 reads, a position or acceleration beyond the
  configured limits) is dropped and counted, never forwarded nor followed; if no
  valid one follows for ``px4.relay_timeout_s`` the application is lost.
- **Lost application.** No valid setpoint for ``px4.relay_timeout_s`` (keep it
  below PX4's COM_OF_LOSS_T): the daemon takes the stream over with a hold where
  the vehicle is (the ``hold`` nominal anchored there; during a manoeuvre, where
  the manoeuvre leaves it), until the application streams again.
- **Mode changes** (MAV_CMD_DO_SET_MODE, the NAV and mission commands that switch
  PX4's mode, SET_MODE) are forwarded, except while a manoeuvre is in force: then
  they are refused with a COMMAND_ACK of MAV_RESULT_TEMPORARILY_REJECTED (SET_MODE
  has no acknowledgement: dropped), counted and logged. Arming and disarming always
  pass (PX4 judges them; a forced disarm is the application's kill switch). A
  MAV_CMD_SET_MESSAGE_INTERVAL that would slow the ego streams the daemon needs
  (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ODOMETRY) below
  ``px4.ego_stream_rate_hz`` is refused with MAV_RESULT_DENIED: PX4 keeps one
  rate per link, and the application and the daemon share it. A synthesized
  COMMAND_ACK carries PX4's system and component ids and the sequence number after
  PX4's last frame (the application may count that number twice).
- **The pilot and PX4's failsafes** are not the relay's to override: the daemon's
  own output obeys the offboard policy (:mod:`doa_daemon.px4.offboard`) as without
  a relay, and the relay never requests a mode of its own.

UDP: with ``udpin`` the first source that sends a valid MAVLink frame is the
application for the life of the process (as the vehicle is pinned on the vehicle
side, :class:`~doa_daemon.px4.link.MavlinkEndpoint`); with ``udpout`` the daemon
sends to a fixed address (an application that listens, such as MAVSDK's
``udpin://``), and PX4's frames reach it from the start.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from doa_daemon.backoff import Backoff
from doa_daemon.config import Config, parse_connection
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.px4.guard import SetpointGuard
from doa_daemon.px4.link import MavlinkCodec, MavlinkEndpoint, mavlink
from doa_daemon.px4.nominal import NominalController, yaw_from_quaternion

__all__ = ["MODE_COMMANDS", "Relay", "RelayCounters"]

_LOCAL = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_GLOBAL = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT
_ATTITUDE = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SETPOINTS = (_LOCAL, _GLOBAL, _ATTITUDE)
_COMMANDS = (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT)

#: commands that switch PX4's flight mode: refused while a manoeuvre is in force
MODE_COMMANDS = frozenset((
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_REPOSITION,
    mavlink.MAV_CMD_DO_PAUSE_CONTINUE, mavlink.MAV_CMD_DO_ORBIT,
    mavlink.MAV_CMD_NAV_VTOL_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_LAND,
    mavlink.MAV_CMD_DO_LAND_START))
#: the ego streams the daemon flies on (their rate must not drop below ours)
_EGO_STREAMS = frozenset((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                          mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                          mavlink.MAVLINK_MSG_ID_ODOMETRY))

# type_mask bits of SET_POSITION_TARGET_*: position, velocity, acceleration ignored
_IGNORE_POS, _IGNORE_VEL, _IGNORE_ACC = (1, 2, 4), (8, 16, 32), (64, 128, 256)
_FORCE = 512
_BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                mavlink.MAV_FRAME_BODY_FRD)
_OFFSET_FRAMES = (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, *_BODY_FRAMES)
_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
#: PX4's Earth radius for its local projection (CONSTANTS_RADIUS_OF_EARTH) [m]
EARTH_RADIUS_M = 6_371_000.0
_DEG_E7 = 1e-7
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass
class RelayCounters:
    """What the relay did (each a count of messages)."""

    from_app: int = 0              # valid MAVLink frames from the application
    to_vehicle: int = 0            # of them, forwarded to PX4 as they came
    to_app: int = 0                # PX4's frames forwarded to the application
    setpoints_forwarded: int = 0   # the application's setpoints that reached PX4
    setpoints_withheld: int = 0    # ... not, a manoeuvre being in force (its nominal)
    setpoints_refused: int = 0     # ... dropped by the setpoint guard
    handbacks: int = 0             # manoeuvres after which the application took over
    commands_refused: int = 0      # mode changes refused during a manoeuvre
    intervals_refused: int = 0     # stream-rate requests that would starve the ego state
    unsignable_dropped: int = 0    # frames that could not be re-signed toward PX4
    writes_dropped: int = 0        # forwarded frames the transport could not take
    timeouts: int = 0              # episodes of the application lost (the daemon held)


class Relay:
    """The relay between the offboard application and PX4 (module docstring).

    Wiring: ``vehicle`` gives the endpoint to PX4 (None while it is reopened) and
    ``vehicle_codec`` its codec (to re-sign); ``nominal`` is the core's nominal
    path, ``ego`` the vehicle's state, ``manoeuvre()`` whether a manoeuvre is in
    force, ``anchor(t_ns)`` re-anchors the hold at the vehicle; ``call(site, fn,
    *args)`` runs the application's messages under the service's defect guard. The
    service feeds
    PX4's messages to :meth:`from_vehicle`; the setpoint stream asks
    :meth:`in_charge` each tick.
    """

    def __init__(self, cfg: Config, *, nominal: NominalController, ego: EgoState,
                 guard: SetpointGuard, manoeuvre: Callable[[], bool],
                 anchor: Callable[[int], None],
                 vehicle: Callable[[], MavlinkEndpoint | None], vehicle_codec: MavlinkCodec,
                 log, clock_ns: Callable[[], int] = time.monotonic_ns,
                 call: Callable[..., bool] | None = None) -> None:
        px4 = cfg.px4
        self.cfg = px4
        self.spec = parse_connection(px4.relay_connection, "px4.relay_connection")
        self._backoff = Backoff(cfg.daemon.reopen_backoff_min_s, cfg.daemon.reopen_backoff_max_s)
        self.nominal = nominal
        self.ego = ego
        self.guard = guard
        self._manoeuvre = manoeuvre
        self._anchor = anchor
        self._vehicle = vehicle
        self._vehicle_codec = vehicle_codec
        self.log = log
        self.clock_ns = clock_ns
        self.counters = RelayCounters()
        # the service's defect guard (a bug in one message is logged, not fatal)
        self._call = call or (lambda site, fn, *args: fn(*args) or True)
        self.codec = MavlinkCodec(px4.source_system, px4.source_component, keep_unknown=True)
        # COMMAND_ACKs the relay answers itself, in PX4's name
        self._ack_codec = MavlinkCodec(px4.target_system, px4.target_component or 1)
        self.endpoint: MavlinkEndpoint | None = None
        self._retry: asyncio.TimerHandle | None = None
        self._timeout_ns = int(px4.relay_timeout_s * 1e9)
        self._last_setpoint_ns: int | None = None   # the last valid one
        self._streaming = False      # the application's setpoints are fresh
        self._latest: bytes | None = None  # the latest valid setpoint frame
        self._withheld = False       # ... kept from PX4 by a manoeuvre
        self._hold_pending = False   # lost during a manoeuvre: hold where it ends
        self._vehicle_seq = -1       # PX4's last sequence number
        self._origin: tuple[float, float, float] | None = None  # lat, lon [deg], alt [m]
        self._home_down_m: float | None = None
        self._refusals_logged: set[str] = set()

    # -- the application's endpoint ------------------------------------------------------
    async def open(self) -> None:
        """Open the application's endpoint (a failure is logged and retried)."""
        endpoint = MavlinkEndpoint(
            self.spec, self.codec,
            lambda msg, t_ns: self._call("relay_from_application", self.from_app, msg, t_ns),
            self._lost, self.clock_ns,
            target_system=0, target_component=0,
            on_peer=lambda addr: self.log.info("relay_application_pinned",
                                               application=f"{addr[0]}:{addr[1]}",
                                               until="the process ends"),
            on_foreign=lambda addr: self.log.warning(
                "relay_foreign_source", source=f"{addr[0]}:{addr[1]}",
                action="ignored: the application is pinned"))
        try:
            await endpoint.open()
        except OSError as exc:
            delay, begins = self._backoff.failed()
            if begins:
                self.log.warning("relay_unavailable", connection=self.cfg.relay_connection,
                                 reason=str(exc), retry_s=delay)
            self._schedule_open(delay)
            return
        self._backoff.opened()
        self.endpoint = endpoint
        self.log.info("relay_open", connection=self.cfg.relay_connection,
                      local=endpoint.local_address, timeout_s=self.cfg.relay_timeout_s)

    def _schedule_open(self, delay_s: float) -> None:
        loop = asyncio.get_running_loop()
        self._retry = loop.call_later(delay_s, lambda: asyncio.ensure_future(self.open()))

    def _lost(self, reason: str) -> None:
        delay, _ = self._backoff.failed()
        self.log.warning("relay_port_lost", connection=self.cfg.relay_connection,
                         reason=reason, retry_s=delay)
        self.endpoint = None
        self._schedule_open(delay)

    def close(self) -> None:
        """Stop relaying (an orderly exit: nothing of the application's after this)."""
        if self._retry is not None:
            self._retry.cancel()
        if self.endpoint is not None:
            self.endpoint.close()
            self.endpoint = None
        self.log.info("relay_stopped", **self.summary())

    def summary(self) -> dict[str, int]:
        """The counters that are not zero."""
        return {k: v for k, v in asdict(self.counters).items() if v}

    # -- PX4 -> the application ---------------------------------------------------------
    def from_vehicle(self, msg: mavlink.MAVLink_message) -> None:
        """A frame from PX4: to the application as it came."""
        px4 = self.cfg
        if msg.get_srcSystem() == px4.target_system:
            self._vehicle_seq = msg.get_seq()
            kind = msg.get_msgId()
            if kind == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                self._origin = (msg.latitude * _DEG_E7, msg.longitude * _DEG_E7,
                                msg.altitude * 1e-3)
            elif kind == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self._home_down_m = float(msg.z)
        if self.endpoint is not None:
            if self.endpoint.send_frame(msg.get_msgbuf()):
                self.counters.to_app += 1

    # -- the application -> PX4 ---------------------------------------------------------
    def from_app(self, msg: mavlink.MAVLink_message, t_ns: int) -> None:
        """A frame from the application: forwarded, withheld, refused or answered."""
        self.counters.from_app += 1
        kind = msg.get_msgId()
        if kind in _SETPOINTS:
            self._setpoint(msg, t_ns)
        elif kind in _COMMANDS:
            result = self._judge_command(msg)
            if result is None:
                self._forward(msg.get_msgbuf())
            else:
                self._answer(msg, result)
        elif kind == mavlink.MAVLINK_MSG_ID_SET_MODE and self._manoeuvre():
            self.counters.commands_refused += 1
            self.log.warning("relay_command_refused", command="SET_MODE",
                             custom_mode=msg.custom_mode, reason="a manoeuvre is in force")
        else:
            self._forward(msg.get_msgbuf())

    def _setpoint(self, msg, t_ns: int) -> None:
        c = self.counters
        reason = self.guard.refuse(msg)
        if reason:
            c.setpoints_refused += 1
            if reason not in self._refusals_logged:
                self._refusals_logged.add(reason)
                self.log.error("relay_setpoint_refused", message=msg.get_type(),
                               reason=reason, action="dropped (the daemon holds if no "
                               f"valid one follows within {self.cfg.relay_timeout_s} s)")
            return
        if msg.target_system not in (0, self.cfg.target_system):
            self._forward(msg.get_msgbuf())       # not for our vehicle: not our nominal
            return
        self._last_setpoint_ns = t_ns
        self._latest = bytes(msg.get_msgbuf())
        self.nominal.follow(*self._target(msg))
        if not self._streaming:
            self._streaming = True
            self._hold_pending = False
            self.log.info("relay_application_streaming", message=msg.get_type(),
                          source=f"{msg.get_srcSystem()}/{msg.get_srcComponent()}")
        if self._manoeuvre():
            c.setpoints_withheld += 1
            self._withheld = True
            return
        self._withheld = False
        if self._forward(self._latest):
            c.setpoints_forwarded += 1

    def _judge_command(self, msg) -> int | None:
        """None: forward; else the MAV_RESULT the relay answers with itself."""
        command = msg.command
        if command in MODE_COMMANDS and self._manoeuvre():
            self.counters.commands_refused += 1
            self.log.warning("relay_command_refused", command=command,
                             reason="a manoeuvre is in force",
                             result="MAV_RESULT_TEMPORARILY_REJECTED")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and int(msg.param1) in _EGO_STREAMS:
            interval_us = msg.param2
            ours_us = 1e6 / self.cfg.ego_stream_rate_hz
            if not interval_us > 0 or interval_us > ours_us * 1.001:
                self.counters.intervals_refused += 1
                self.log.warning("relay_command_refused", command=command,
                                 message_id=int(msg.param1), interval_us=interval_us,
                                 reason="it would slow an ego stream the daemon flies on "
                                        f"below px4.ego_stream_rate_hz "
                                        f"({self.cfg.ego_stream_rate_hz} Hz)",
                                 result="MAV_RESULT_DENIED")
                return mavlink.MAV_RESULT_DENIED
        return None

    def _answer(self, msg, result: int) -> None:
        """A COMMAND_ACK in PX4's name (its ids, the sequence after its last frame)."""
        if self.endpoint is None:
            return
        self._ack_codec.mav.seq = (self._vehicle_seq + 1) & 0xFF
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0,
                                                  msg.get_srcSystem(), msg.get_srcComponent())
        self.endpoint.send_frame(self._ack_codec.encode(ack))

    def _forward(self, frame: bytes | bytearray) -> bool:
        """One frame to PX4, re-signed where the daemon signs."""
        endpoint = self._vehicle()
        if endpoint is None:
            self.counters.writes_dropped += 1
            return False
        signed = self._vehicle_codec.resign(frame)
        if signed is None:
            self.counters.unsignable_dropped += 1
            return False
        if not endpoint.send_frame(signed):
            self.counters.writes_dropped += 1
            return False
        self.counters.to_vehicle += 1
        return True

    # -- the setpoint as the nominal ----------------------------------------------------
    def _target(self, msg) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(position, velocity, acceleration) in local NED, NaN where not given."""
        if msg.get_msgId() == _ATTITUDE:
            return _NAN3, _NAN3, _NAN3
        mask = msg.type_mask
        vel = tuple(math.nan if mask & b else v
                    for b, v in zip(_IGNORE_VEL, (msg.vx, msg.vy, msg.vz), strict=True))
        acc = tuple(math.nan if mask & (b | _FORCE) else v
                    for b, v in zip(_IGNORE_ACC, (msg.afx, msg.afy, msg.afz), strict=True))
        if msg.get_msgId() == _GLOBAL:
            return self._global_position(msg), vel, acc
        pos = tuple(math.nan if mask & b else v
                    for b, v in zip(_IGNORE_POS, (msg.x, msg.y, msg.z), strict=True))
        frame = msg.coordinate_frame
        if frame in _BODY_FRAMES:          # body axes: turned by the heading
            psi = yaw_from_quaternion(self.ego.q_ned_from_body)
            pos, vel, acc = (_by_yaw(psi, v) for v in (pos, vel, acc))
        elif frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
            return _NAN3, _NAN3, _NAN3     # a frame PX4 does not fly: brake
        if frame in _OFFSET_FRAMES:
            pos = tuple(p + float(e) for p, e in zip(pos, self.ego.pos_ned_m, strict=True))
        return pos, vel, acc

    def _global_position(self, msg) -> tuple[float, float, float]:
        """Latitude, longitude and altitude as local NED about PX4's origin
        (equirectangular, as PX4's projection to first order; NaN where unknown)."""
        if self._origin is None:
            return _NAN3
        lat0, lon0, alt0 = self._origin
        mask, frame = msg.type_mask, msg.coordinate_frame
        north = (math.nan if mask & 1
                 else math.radians(msg.lat_int * _DEG_E7 - lat0) * EARTH_RADIUS_M)
        east = (math.nan if mask & 2 else math.radians(msg.lon_int * _DEG_E7 - lon0)
                * EARTH_RADIUS_M * math.cos(math.radians(lat0)))
        down = math.nan
        if not mask & 4:
            if frame in _AMSL_FRAMES:
                down = alt0 - msg.alt
            elif frame in _RELATIVE_FRAMES and self._home_down_m is not None:
                down = self._home_down_m - msg.alt
        return north, east, down

    # -- who streams --------------------------------------------------------------------
    def in_charge(self, now_ns: int) -> bool:
        """The application's setpoints are PX4's now: they are fresh and no manoeuvre
        is in force. On the way: the application lost (a hold anchored where the
        vehicle is, or where the manoeuvre in force ends), and the hand-back after a
        manoeuvre (its latest setpoint forwarded again at once)."""
        fresh = (self._last_setpoint_ns is not None
                 and now_ns - self._last_setpoint_ns <= self._timeout_ns)
        manoeuvre = self._manoeuvre()
        if not fresh:
            if self._streaming:
                self._streaming = False
                self._withheld = False
                self.counters.timeouts += 1
                self.nominal.release()
                self._hold_pending = True
                self.log.warning("relay_application_lost", timeout_s=self.cfg.relay_timeout_s,
                                 action="position hold where the vehicle is"
                                 + (" once the manoeuvre ends" if manoeuvre else ""))
            if self._hold_pending and not manoeuvre and self.ego.known:
                self._hold_pending = False
                self._anchor(now_ns)
            return False
        if manoeuvre:
            return False
        if self._withheld:
            self._withheld = False
            self.counters.handbacks += 1
            if self._forward(self._latest):
                self.counters.setpoints_forwarded += 1
            self.log.info("relay_control_returned",
                          withheld=self.counters.setpoints_withheld)
        return True


def _by_yaw(psi: float, v: tuple[float, ...]) -> tuple[float, float, float]:
    """A body-axes vector (forward, right, down) in NED, turned by the heading psi."""
    c, s = math.cos(psi), math.sin(psi)
    return c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]
