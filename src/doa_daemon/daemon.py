"""The service: one asyncio event loop between the radar's data UART and PX4.

Start-up (``READY=1`` to systemd only at the end):

1. the configuration is loaded and validated (the CLI did it);
2. every Numba kernel is warmed up (compiled, or loaded from the on-disk cache);
3. optionally the radar is configured over its CLI port (``radar.configure_on_start``);
4. the data port is opened with pyserial at ``radar.data_baud`` and its file
   descriptor registered with the loop: no reader thread. Each readable event reads
   what the kernel has, feeds the streaming parser, and every frame completed by
   those bytes runs detection -> tracker -> trigger -> ACBF -> projection at once,
   in the same callback; an evasive setpoint goes out before the callback returns;
5. the MAVLink link opens; a 200 Hz timer on absolute deadlines streams the nominal
   setpoint (position) or re-sends the evasive one (acceleration), sends our
   HEARTBEAT at 1 Hz and the latency histograms once a second.

Faults never end the process: a vanished serial port is reopened with exponential
backoff; a silent radar makes the tracks coast and expire and raises one warning;
a vehicle whose heartbeat stops (``px4.heartbeat_timeout_s``) gets no evasive
output until it is back; each such transition is logged once.

Safety: what the stream carries when PX4 is not in OFFBOARD, not
armed, or a manoeuvre's decisions go stale is decided by
:class:`~doa_daemon.px4.offboard.OffboardPolicy`; every outgoing setpoint passes
the :class:`~doa_daemon.px4.guard.SetpointGuard`; recording failures disable the
recording, never the stream; SIGTERM, SIGINT and SIGHUP all end the process in
order with a position hold as the last setpoint (SIGUSR1 re-arms OFFBOARD
requests after the pilot or a failsafe ended them).
"""

from __future__ import annotations

import asyncio
import gc
import os
import signal
import time
from pathlib import Path

import numpy as np
import structlog

from doa_daemon import scheduling
from doa_daemon.clock import PeriodicTimer
from doa_daemon.config import Config, to_toml
from doa_daemon.core import Core
from doa_daemon.errors import DoaError
from doa_daemon.logs import AvoidanceLog, configure_logging
from doa_daemon.mcap_recorder import McapRecorder, recording_paths
from doa_daemon.px4 import messages
from doa_daemon.px4.guard import SetpointGuard
from doa_daemon.px4.link import (
    FOREIGN_SOURCES_NAMED,
    MavlinkCodec,
    MavlinkEndpoint,
    mavlink,
    parse_connection,
)
from doa_daemon.px4.obstacles import ObstaclePublisher
from doa_daemon.px4.offboard import REANCHOR, OffboardPolicy
from doa_daemon.px4.relay import Relay
from doa_daemon.px4.signing import SigningClock, configured_secret
from doa_daemon.px4.vehicle import VehicleMonitor
from doa_daemon.radar_tlv import point_tlv_warning
from doa_daemon.recording import Recorder
from doa_daemon.sdnotify import Notifier
from doa_daemon.serial_port import LoopSerial
from doa_daemon.stream import SetpointStream
from doa_daemon.telemetry import QUANTITIES

__all__ = ["Daemon", "GcWatch", "RadarPort", "configure_logging", "run_service"]


class _Guard:
    """Runs a loop callback so that a bug in it is logged and counted, not fatal.

    Bad input never raises (every stage counts it instead); an exception here is
    a defect. It is logged with its traceback the first time it occurs at a call
    site, counted every time, and the loop goes on: the 200 Hz stream and the
    frame path must survive a defect in one frame.
    """

    def __init__(self, log) -> None:
        self.log = log
        self.errors: dict[str, int] = {}

    def call(self, site: str, fn, *args) -> bool:
        """Run ``fn(*args)``; False when it raised (logged, counted)."""
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - see the class docstring
            n = self.errors.get(site, 0)
            self.errors[site] = n + 1
            if n == 0:
                self.log.exception("internal_error", site=site)
            return False
        return True

_EGO_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY")
#: fresh frames in a row that end a stale episode (radar_frames_fresh)
_FRESH_FRAMES = 10


class RadarPort:
    """The radar's data UART as a loop reader, reopened with exponential backoff."""

    def __init__(self, device: str, baud: int, on_bytes, log, *, backoff_min_s: float,
                 backoff_max_s: float, clock_ns=time.monotonic_ns,
                 read_size: int = 1 << 16) -> None:
        self.device = device
        self._port = LoopSerial(device, baud, self._bytes, self._lost, clock_ns,
                                read_size=read_size)
        self._on_bytes = on_bytes
        self._log = log
        self._backoff_min = backoff_min_s
        self._backoff_max = backoff_max_s
        self._backoff = backoff_min_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._retry: asyncio.TimerHandle | None = None
        self._failing = False
        self.opens = 0
        self.losses = 0
        self.bytes_in = 0

    @property
    def is_open(self) -> bool:
        return self._port.is_open

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._try_open()

    def _try_open(self) -> None:
        self._retry = None
        try:
            self._port.open(self._loop)
        except OSError as exc:
            if not self._failing:
                self._log.warning("radar_port_unavailable", device=self.device,
                                  reason=str(exc), retry_s=self._backoff)
                self._failing = True
            self._schedule_retry()
            return
        self.opens += 1
        self._failing = False
        self._backoff = self._backoff_min
        self._log.info("radar_port_open", device=self.device, baud=self._port.baud)

    def _schedule_retry(self) -> None:
        self._retry = self._loop.call_later(self._backoff, self._try_open)
        self._backoff = min(self._backoff * 2, self._backoff_max)

    def _bytes(self, data: bytes, t_ns: int) -> None:
        self.bytes_in += len(data)
        self._on_bytes(data, t_ns)

    def _lost(self, reason: str) -> None:
        self.losses += 1
        self._log.warning("radar_port_lost", device=self.device, reason=reason,
                          retry_s=self._backoff)
        self._failing = True
        self._schedule_retry()

    def stop(self) -> None:
        if self._retry is not None:
            self._retry.cancel()
        self._port.close()


class GcWatch:
    """Freeze the start-up heap out of the collector, and time every collection.

    After the Numba warm-up the heap holds some 170,000 objects (Numba, llvmlite,
    numpy, pymavlink); a full (generation 2) collection walks them all and took
    84 ms here: the loop, the frame path and the 200 Hz stream stall that long.
    ``gc.freeze()`` moves them to a permanent generation that collections skip,
    so a later collection only walks objects created since. The pauses that remain
    are timed (``gc.callbacks``) and reported in the latency log.
    """

    def __init__(self) -> None:
        self.collections = 0
        self.max_pause_ns = 0
        self.pauses_over_1ms = 0
        self._start_ns = 0

    def freeze_startup_heap(self) -> int:
        gc.collect()
        gc.freeze()
        gc.callbacks.append(self._callback)
        return gc.get_freeze_count()

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._start_ns = time.perf_counter_ns()
            return
        pause = time.perf_counter_ns() - self._start_ns
        self.collections += 1
        self.max_pause_ns = max(self.max_pause_ns, pause)
        self.pauses_over_1ms += pause > 1_000_000

    def close(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)



class _EndpointOutput:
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


class Daemon:
    """Wires the radar port, the core, the PX4 link and the 200 Hz publisher."""

    def __init__(self, cfg: Config, *, record_dir: str | None = None,
                 notifier: Notifier | None = None, log=None) -> None:
        self.cfg = cfg
        self.log = log or structlog.get_logger("doa-daemon")
        self.notifier = notifier or Notifier()
        self.boot_ns = time.monotonic_ns()
        record_dir = record_dir if record_dir is not None else cfg.daemon.record_dir
        self.mcap: McapRecorder | None = None
        self.recorder = self._open_recorder(record_dir) if record_dir else None
        self.core = Core(cfg, sink=self, recorder=self.recorder, observer=self, mcap=self.mcap)
        self.avoidance_log = AvoidanceLog(self.log)
        self._ready_ns = 0             # silence and "never heard" count from READY
        self._not_heard_logged = False
        self._silence_hint = ""
        self._frames_seen = 0
        self._bytes_at_frame = 0
        self._bytes_after_frame_ns = 0  # when the first byte after the last frame came
        self.vehicle = VehicleMonitor(cfg.px4, self.core.ego)
        self.policy = OffboardPolicy(cfg.px4)
        self.stream = SetpointStream(cfg.px4, self.core, self.vehicle, self.policy,
                                     _EndpointOutput(self))
        self.setpoint_guard = SetpointGuard(cfg.avoidance.a_max_mps2, cfg.px4.position_limit_m,
                                            self._on_guard_violation)
        self.codec = self._make_codec(cfg)
        self.endpoint: MavlinkEndpoint | None = None
        # OBSTACLE_DISTANCE for PX4's Collision Prevention (off by default)
        self.obstacles = (ObstaclePublisher(cfg, lambda msg: self.endpoint.send(msg))
                          if cfg.obstacle_distance.enabled else None)
        self.relay = self._wire_relay()
        self.radar: RadarPort | None = None
        self.timer: PeriodicTimer | None = None
        self.period_ns = int(round(1e9 / cfg.px4.setpoint_rate_hz))
        self.frame_period_ns = int(round(cfg.radar.frame_period_s * 1e9))
        self._stop = asyncio.Event()
        self._last_heartbeat_ns = 0
        self._last_telemetry_ns = 0
        self._tel_row = -1
        self._warned_no_points = False
        self._tick_late_max_ns = 0     # setpoint sent this long after its deadline
        self._ticks_late_0p5ms = 0     # (both per telemetry period)
        self._tel_summary: dict[str, dict[str, float]] = {}
        self._last_mode_request_ns = 0
        self._last_watchdog_ns = 0
        self._stream_start_ns = 0
        self._radar_silent = False
        self._ego_fresh = False
        self._mavlink_retry: asyncio.TimerHandle | None = None
        self._foreign_sources = 0
        self.scheduling: scheduling.Scheduling | None = None   # what start() obtained
        self._busy_task: asyncio.Task | None = None
        self._response_warned = False
        self._max_wait_ns = int(round(cfg.avoidance.max_frame_wait_s * 1e9))
        self._frames_stale = False     # frames are coming out of a backlog (logged once)
        self._fresh_run = 0
        self.guard = _Guard(self.log)
        self.gc_watch = GcWatch()
        self.stop_reason = ""

    @property
    def setpoints_sent(self) -> int:
        return self.stream.setpoints_sent

    @property
    def evasive_suppressed(self) -> int:
        return self.stream.evasive_suppressed

    @property
    def evasive_stale(self) -> int:
        return self.stream.evasive_stale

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

    # -- safety wiring ----------------------------------------------------------------
    def _open_recorder(self, record_dir: str) -> Recorder | None:
        """The recording, or None (logged) where it cannot be opened: recording is
        optional and never keeps the service from flying. ``record_dir`` is a
        directory (a stamped msgpack recording in it), or FILE.mcap: the export's
        channels written live there (:attr:`mcap`), and the msgpack recording beside
        it as FILE.rec."""
        stamp = time.strftime("%Y%m%dT%H%M%S")
        path, mcap_path = recording_paths(record_dir, f"doa-{stamp}.rec")
        try:
            recorder = Recorder(path, to_toml(self.cfg), on_error=self._on_recording_failed)
        except OSError as exc:
            self.log.error("recording_unavailable", path=str(path),
                           reason=exc.strerror or str(exc), recording="disabled")
            recorder = None
        if mcap_path is not None:
            try:
                self.mcap = McapRecorder.for_config(
                    mcap_path, self.cfg, recorder.started_unix_s if recorder else time.time(),
                    on_error=self._on_mcap_failed,
                    on_note=lambda note: self.log.warning("mcap_writer_scheduling",
                                                          path=str(mcap_path), refused=note))
            except OSError as exc:
                self.log.error("recording_unavailable", path=str(mcap_path),
                               reason=exc.strerror or str(exc), recording="disabled")
        return recorder

    def _on_recording_failed(self, reason: str) -> None:
        self.log.error("recording_failed", path=str(self.recorder.path) if self.recorder
                       else None, reason=reason, recording="disabled",
                       records=self.recorder.records if self.recorder else 0)

    def _close_mcap(self) -> None:
        m = self.mcap
        m.close()
        if m.failed is None:
            self.log.info("mcap_recording_closed", path=str(m.path), steps=m.steps,
                          steps_dropped=m.steps_dropped, messages=m.messages)

    def _on_mcap_failed(self, reason: str) -> None:
        self.log.error("recording_failed", path=str(self.mcap.path) if self.mcap else None,
                       reason=reason, recording="disabled", format="mcap",
                       steps=self.mcap.steps if self.mcap else 0)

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

    def _send_stream(self, now_ns: int, deadline_ns: int) -> None:
        """This tick's setpoint, as the offboard policy decides (doa_daemon.stream)."""
        core = self.core
        stamp_ns = core.evasive_stamp_ns
        if self.stream.tick(now_ns, deadline_ns) == REANCHOR:
            self.log.warning("evasive_command_stale",
                             age_s=round((now_ns - stamp_ns) / 1e9, 3),
                             ego_fresh=self.vehicle.ego_fresh(now_ns),
                             action="position hold where the vehicle is")

    def _send_final_hold(self) -> None:
        """The last setpoint of an orderly exit: a hold where the vehicle is."""
        if self.endpoint is not None:
            self.stream.final_hold(time.monotonic_ns())

    # -- the command sink (called from the frame path) ------------------------------
    def _output_allowed(self, now_ns: int) -> bool:
        return self.stream.evasive_allowed(now_ns)

    def _boot_ms(self, t_ns: int) -> int:
        return (t_ns - self.boot_ns) // 1_000_000

    def evasive(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        """Acceleration-only setpoint, stamped with its frame's arrival (ms since boot)."""
        return self.stream.evasive(accel_ned_mps2, stamp_ns, time.monotonic_ns())

    def manoeuvre_ended(self) -> None:
        response = self.core.response
        if response.optimistic and not self._response_warned:
            self._response_warned = True
            self.log.warning("vehicle_slower_than_configured", **response.report,
                             hint="the vehicle moved less than the avoidance.* response "
                                  "keys promise: run `doa-daemon identify` on a recording "
                                  "of this flight and set the keys it prints")
        if self.endpoint is not None:
            now = time.monotonic_ns()
            self._send_stream(now, now)

    def on_decision(self, core: Core, frame, cmd, t_ns: int) -> None:
        """After each frame (its setpoint already sent): the avoidance log lines."""
        if frame is not None:
            self._observe_frame_wait(core)
            if self.obstacles is not None and self.vehicle.ego_fresh(t_ns):
                self.guard.call("obstacle_distance_frame", self.obstacles.frame,
                                frame.points, frame.n_points, core.chain.detector,
                                core.frame_ego, t_ns)
        output = "sent"
        if frame is not None and core.last_wait_ns > self._max_wait_ns:
            output = "not sent: the frame waited too long in the receive buffer"
        elif cmd.active and not self._output_allowed(time.monotonic_ns()):
            output = ("suppressed: no PX4 link" if not self.vehicle.status.link_up
                      else "suppressed: ego state stale")
        self.avoidance_log.step(core.chain.tracks, cmd, core.ego, t_ns, output)

    def _observe_frame_wait(self, core: Core) -> None:
        """One warning when frames start coming out of a backlog (each waited longer
        than avoidance.max_frame_wait_s), one line when _FRESH_FRAMES in a row did not."""
        stale = core.last_wait_ns > self._max_wait_ns
        if stale:
            self._fresh_run = 0
            if not self._frames_stale:
                self._frames_stale = True
                self.log.warning("radar_frames_stale", wait_ms=round(core.last_wait_ns / 1e6, 1),
                                 max_frame_wait_ms=round(self._max_wait_ns / 1e6, 1),
                                 evasive_output="neither started nor renewed by these frames",
                                 hint="the frame path is behind the radar (CPU contention: "
                                      "see the unit's scheduling settings in the README)")
        elif self._frames_stale:
            self._fresh_run += 1
            if self._fresh_run >= _FRESH_FRAMES:
                self._frames_stale = False
                self.log.info("radar_frames_fresh", stale_frames=core.frames_stale)

    # -- inputs -------------------------------------------------------------------------
    def _on_radar_bytes(self, data: bytes, t_ns: int) -> None:
        self.guard.call("frame_path", self.core.feed, data, t_ns)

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
        self._schedule_mavlink_open(self.cfg.daemon.reopen_backoff_min_s)

    def _schedule_mavlink_open(self, delay_s: float) -> None:
        loop = asyncio.get_running_loop()
        self._mavlink_retry = loop.call_later(
            delay_s, lambda: asyncio.ensure_future(self._open_mavlink(delay_s)))

    async def _open_mavlink(self, last_delay_s: float = 0.0) -> None:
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
            delay = min(max(last_delay_s * 2, self.cfg.daemon.reopen_backoff_min_s),
                        self.cfg.daemon.reopen_backoff_max_s)
            if last_delay_s == 0.0:
                self.log.warning("mavlink_unavailable", connection=self.cfg.px4.connection,
                                 reason=str(exc), retry_s=delay)
            self._schedule_mavlink_open(delay)
            return
        self.endpoint = endpoint
        self.log.info("mavlink_open", connection=self.cfg.px4.connection,
                      local=endpoint.local_address)

    # -- the 200 Hz tick --------------------------------------------------------------
    def _tick(self, deadline_ns: int) -> None:
        """One 200 Hz period; the nominal setpoint is evaluated at the tick's deadline."""
        now = time.monotonic_ns()
        core, px4 = self.core, self.cfg.px4
        if self.vehicle.check_link(now) == "link_lost":
            self.log.warning("vehicle_link_lost", timeout_s=px4.heartbeat_timeout_s,
                             evasive_output="stopped")
        self._observe_vehicle(now)
        fresh = self.vehicle.ego_fresh(now)
        if fresh != self._ego_fresh:
            self._ego_fresh = fresh
            (self.log.info if fresh else self.log.warning)(
                "ego_state_fresh" if fresh else "ego_state_stale", timeout_s=px4.ego_timeout_s)
        self._check_radar(now)
        self._check_vehicle_heard(now)
        if self.endpoint is not None:
            self._send_stream(now, deadline_ns)
            late = time.monotonic_ns() - deadline_ns
            if late > self._tick_late_max_ns:
                self._tick_late_max_ns = late
            self._ticks_late_0p5ms += late > 500_000
            if self._stream_start_ns == 0:
                self._stream_start_ns = now
            self._periodic(now)
        if self.notifier.watchdog_interval_ns:
            progressing = core.last_step_ns >= self._last_watchdog_ns or self._radar_silent
            if progressing and now - self._last_watchdog_ns >= self.notifier.watchdog_interval_ns // 4:
                self.notifier.watchdog()
                self._last_watchdog_ns = now

    def _check_radar(self, now: int) -> None:
        """Radar silence, counted from the last frame or from READY (not from the
        process start: the warm-up is not silence). Logged when it begins and again
        whenever its likely cause changes (no bytes -> bytes that do not parse)."""
        core = self.core
        bytes_in = self.radar.bytes_in if self.radar is not None else 0
        if core.frames != self._frames_seen:
            self._frames_seen, self._bytes_at_frame = core.frames, bytes_in
            self._bytes_after_frame_ns = 0
        elif bytes_in != self._bytes_at_frame and not self._bytes_after_frame_ns:
            self._bytes_after_frame_ns = now
        silence_ns = int(self.cfg.daemon.radar_silence_s * 1e9)
        reference = core.last_frame_ns or self._ready_ns
        silent = reference > 0 and now - reference > silence_ns
        if silent:
            # Bytes are judged unparseable only once they have had two frame periods
            # to complete a frame: the head of a frame in flight when the radar
            # resumes is not a changed cause (and is not logged as one).
            unparsed = (self._bytes_after_frame_ns > 0
                        and now - self._bytes_after_frame_ns >= 2 * self.frame_period_ns)
            hint = self._radar_silence_hint(bytes_in - self._bytes_at_frame if unparsed else 0)
            if not self._radar_silent or hint != self._silence_hint:
                self.log.warning("radar_silent", silent_s=round((now - reference) / 1e9, 3),
                                 frames=core.frames,
                                 port_open=bool(self.radar and self.radar.is_open),
                                 bytes_in=bytes_in,
                                 bytes_since_frame=bytes_in - self._bytes_at_frame,
                                 hint=hint)
                self._radar_silent, self._silence_hint = True, hint
        elif self._radar_silent:
            self._radar_silent, self._silence_hint = False, ""
            self.log.info("radar_frames_resumed", frames=core.frames)
        core.coast_if_due(now, self.frame_period_ns, self._radar_silent)

    def _radar_silence_hint(self, bytes_since_frame: int) -> str:
        r = self.cfg.radar
        if self.radar is None or not self.radar.is_open:
            return f"the data port {r.data_port} is not open (see radar_port_unavailable)"
        if bytes_since_frame == 0:
            return (f"no bytes from {r.data_port}: is the radar powered, configured "
                    "(its .cfg sent, sensorStart) and is this its data port?")
        return (f"bytes arrive on {r.data_port} but none parse as a frame: is "
                f"radar.data_baud ({r.data_baud}) the radar's rate, and is this the data "
                "port, not the CLI port? (`doa-daemon inspect` on a capture tells)")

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

    def _periodic(self, now: int) -> None:
        px4 = self.cfg.px4
        if now - self._last_heartbeat_ns >= 1_000_000_000:
            self.endpoint.send(messages.heartbeat())
            self._last_heartbeat_ns = now
        self._publish_telemetry_step(now)
        if self.obstacles is not None:
            self.guard.call("obstacle_distance", self._publish_obstacles, now)
        if self.codec.clock is not None:
            self.codec.clock.persist(now)
        st = self.vehicle.status
        if (self.policy.may_request_offboard(st)
                and now - self._stream_start_ns > 1_000_000_000
                and now - self._last_mode_request_ns > 2_000_000_000):
            self.endpoint.send(messages.set_offboard_mode(px4.target_system,
                                                          px4.target_component))
            self._last_mode_request_ns = now
            self.log.info("offboard_requested")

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

    def _publish_telemetry_step(self, now: int) -> None:
        """One step of the telemetry publication, spread over consecutive ticks.

        Computing and encoding all twelve quantities at once takes about 1 ms: a
        frame arriving meanwhile would wait. So the window is frozen once per
        period, one quantity (three NAMED_VALUE_FLOAT) goes out per tick, and the
        JSON log line follows the last one.
        """
        stats = self.core.stats
        if self._tel_row < 0:
            if now - self._last_telemetry_ns < int(self.cfg.px4.telemetry_period_s * 1e9):
                return
            self._last_telemetry_ns = now
            stats.start_publication()
            self._tel_row = 0
            self._tel_summary = {}
            return
        if self._tel_row < len(QUANTITIES):
            name, figures = stats.published_row(self._tel_row)
            self._tel_row += 1
            if figures is not None:
                self._tel_summary[name] = figures
                ms = self._boot_ms(now)
                for key, value in stats.mavlink_values(name, figures):
                    self.endpoint.send(messages.named_value(ms, key, value))
            return
        self._tel_row = -1
        p = self.core.parser.counters
        if not self._warned_no_points and (warning := point_tlv_warning(p)):
            self._warned_no_points = True   # once: the radar runs, but sends no points
            self.log.warning("radar_no_points", detail=warning)
        self.log.info("latency", **self._latency_line())
        self.log.debug("latency_stages", window=self._tel_summary)
        self._tick_late_max_ns = self._ticks_late_0p5ms = 0

    def _latency_line(self) -> dict:
        """The once-a-second line: totals, [p50, p99, max] in ms of t_end, t_cm and
        frame age over the last period, and the problem counters that are not zero
        (every stage's figures: the ``latency_stages`` debug line and MAVLink)."""
        p, c, core = self.core.parser.counters, self.codec.counters, self.core
        line: dict = {"frames": core.frames, "triggers": core.triggers,
                      "setpoints": self.setpoints_sent}
        for name, key in (("t_end", "t_end_ms"), ("t_cm", "t_cm_ms"),
                          ("frame_age", "frame_age_ms")):
            f = self._tel_summary.get(name)
            if f is not None:
                line[key] = [round(f["p50_ms"], 3), round(f["p99_ms"], 3),
                             round(f["max_ms"], 3)]
        line["tick_late_max_ms"] = round(self._tick_late_max_ns / 1e6, 3)
        problems = {"ticks_late_over_0p5ms": self._ticks_late_0p5ms,
                    "tick_overruns": self.timer.overruns,
                    "steps_without_ego": core.steps_without_ego, "coasts": core.coasts,
                    "parser_dropped": {k: v for k, v in p.dropped.items() if v},
                    "bytes_skipped": p.bytes_skipped,
                    "mavlink_bad_bytes": c.bad_bytes, "writes_dropped": c.writes_dropped,
                    "mavlink_unknown": dict(c.unknown_messages),
                    "mavlink_foreign_datagrams": c.foreign_datagrams,
                    "mavlink_unsigned_dropped": c.unsigned_dropped,
                    "mavlink_bad_signature": c.bad_signature,
                    "mavlink_replayed": c.replayed,
                    "mavlink_signature_damaged": c.signature_damaged,
                    "setpoint_guard": {k: v for k, v in self.setpoint_guard.counts.items()
                                       if v},
                    "evasive_suppressed": self.evasive_suppressed,
                    "frames_stale": core.frames_stale,
                    "evasive_stale": self.evasive_stale,
                    "ego_samples_rejected": self.vehicle.rejected_samples,
                    "records_dropped": (self.recorder.records_dropped
                                        if self.recorder else 0),
                    "mcap_steps_dropped": self.mcap.steps_dropped if self.mcap else 0,
                    "internal_errors": dict(self.guard.errors),
                    "gc_pauses_over_1ms": self.gc_watch.pauses_over_1ms}
        line.update({k: v for k, v in problems.items() if v})
        if self.relay is not None:
            line["relay"] = self.relay.summary()
        if self.gc_watch.pauses_over_1ms:
            line["gc_max_pause_ms"] = round(self.gc_watch.max_pause_ns / 1e6, 3)
        return line

    # -- life cycle -------------------------------------------------------------------
    async def start(self) -> None:
        cfg = self.cfg
        self.notifier.status("warming up")
        seconds = self.core.warm_up()
        if self.obstacles is not None:
            t0 = time.perf_counter()
            self.obstacles.warm_up()
            seconds += time.perf_counter() - t0
        frozen = self.gc_watch.freeze_startup_heap()
        self.log.info("warm_up_done", seconds=round(seconds, 3), gc_frozen_objects=frozen)
        busy_poll = self._apply_scheduling()
        self._check_radar_profile()
        if cfg.radar.configure_on_start:
            await self._configure_radar()
        # One read takes at most one setpoint period of wire bytes: a backlog (the
        # radar outpacing the frame path) is then worked off a few frames at a time
        # with the 200 Hz tick in between, and overflows as counted UART overruns,
        # never as a pause of the setpoint stream. In real time a read holds what
        # arrived since the last one, as before (Core.read_size; a shorter read emptied
        # the buffer, which the frame-wait estimate uses).
        self.radar = RadarPort(cfg.radar.data_port, cfg.radar.data_baud, self._on_radar_bytes,
                               self.log, backoff_min_s=cfg.daemon.reopen_backoff_min_s,
                               backoff_max_s=cfg.daemon.reopen_backoff_max_s,
                               read_size=self.core.read_size)
        self.radar.start()
        await self._open_mavlink()
        if self.relay is not None:
            await self.relay.open()
        self.timer = PeriodicTimer(self.period_ns, self._guarded_tick,
                                   early_ns=0 if busy_poll
                                   else int(cfg.daemon.tick_spin_s * 1e9))
        self.timer.start()
        if busy_poll:
            self._busy_task = asyncio.get_running_loop().create_task(self._busy_poll())
        self.notifier.ready(status="running")
        self._ready_ns = time.monotonic_ns()
        self.log.info("ready", setpoint_rate_hz=cfg.px4.setpoint_rate_hz,
                      timerfd=self.timer.uses_timerfd,
                      recording=str(self.recorder.path) if self.recorder else None,
                      mcap=str(self.mcap.path) if self.mcap else None)

    def _apply_scheduling(self) -> bool:
        """The real-time policy, cores and memory lock the configuration asks for, as
        far as the system allows (each refusal logged once); returns whether the loop
        busy-polls: never under a real-time policy (scheduling.py)."""
        sched = scheduling.apply(self.cfg.daemon)
        for event, fields in sched.refused:
            self.log.warning(event, **fields, action="running on without it")
        busy_poll = self.cfg.daemon.busy_poll and not sched.realtime
        self.log.info("scheduling", policy=sched.policy, priority=sched.priority,
                      nice=sched.nice, cpus=list(sched.cpus), memory_locked=sched.memory_locked,
                      busy_poll=busy_poll, **({"busy_poll_off": "a real-time task must sleep"}
                                              if self.cfg.daemon.busy_poll and not busy_poll
                                              else {}))
        self.scheduling = sched
        return busy_poll

    def _check_radar_profile(self) -> None:
        """Warn (once each) where the configuration does not describe the radar's cfg."""
        path = self.cfg.radar.profile_cfg
        if not path:
            return
        from doa_daemon.radar_cli import config_mismatches, load_profile

        profile = load_profile(path)   # a malformed cfg is a DoaError: fail start-up
        for problem in profile.problems:
            self.log.warning("radar_profile_problem", cfg=path, problem=problem)
        for mismatch in config_mismatches(profile, self.cfg):
            self.log.warning("radar_profile_mismatch", cfg=path, mismatch=mismatch)

    async def _busy_poll(self) -> None:
        """Keep the loop from blocking: with a callback always ready, every select()
        runs with a zero timeout, so fd events are seen the moment they occur.

        Each pass also yields the CPU (``sched_yield``) to whatever else is runnable
        on this core: kernel work the daemon depends on (the softirq thread that
        delivers its UDP datagrams, the tty layer's workers) would otherwise wait
        for the scheduler tick, several ms, behind a process that never sleeps."""
        yield_cpu = getattr(os, "sched_yield", lambda: None)
        while not self._stop.is_set():
            yield_cpu()
            await asyncio.sleep(0)

    async def _configure_radar(self) -> None:
        from doa_daemon.radar_cli import configure_radar

        r = self.cfg.radar
        self.notifier.status("configuring radar")
        await asyncio.to_thread(configure_radar, r.cli_port, r.profile_cfg,
                                timeout_s=r.command_timeout_s, baud=r.cli_baud)
        self.log.info("radar_configured", cfg=r.profile_cfg, port=r.cli_port)

    def _guarded_tick(self, deadline_ns: int) -> None:
        """The tick; if it raised (a defect, logged once), the stream still gets a
        hold for this period rather than a gap."""
        if not self.guard.call("tick", self._tick, deadline_ns):
            self.guard.call("tick_hold", self._send_final_hold)

    def request_stop(self, reason: str = "") -> None:
        if not self.stop_reason:
            self.stop_reason = reason
        self._stop.set()

    def _on_loop_exception(self, loop, context: dict) -> None:
        exc = context.get("exception")
        self.guard.errors["event_loop"] = self.guard.errors.get("event_loop", 0) + 1
        self.log.error("internal_error", site="event_loop", message=context.get("message"),
                       exc_info=exc if exc is not None else False)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(self._on_loop_exception)
        # Every orderly exit is the same: stop, hold setpoint last, close. SIGHUP too
        # (a closed terminal or session must not leave an acceleration in force).
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            loop.add_signal_handler(sig, self.request_stop, sig.name)
        loop.add_signal_handler(signal.SIGUSR1, self.rearm_mode_requests)
        try:
            await self.start()
            await self._stop.wait()
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Orderly exit: first the hold setpoint (nothing is sent after it), then the
        rest; one failing step never keeps the others from running."""
        steps = [("notify", self.notifier.stopping)]
        if self._busy_task is not None:
            steps.append(("busy_poll", self._busy_task.cancel))
        if self.timer is not None:
            steps.append(("timer", self.timer.stop))
        # Leave PX4 with a position hold where the vehicle is, not a stale
        # acceleration (it would keep pushing for COM_OF_LOSS_T before PX4's own
        # failsafe) nor the old anchor (it may lie on the threat's path).
        if self.relay is not None:      # nothing of the application's after the hold
            steps.append(("relay", self.relay.close))
        steps.append(("final_hold", self._send_final_hold))
        if self.codec.clock is not None:
            steps.append(("signing_state", lambda: self.codec.clock.persist(force=True)))
        if self.endpoint is not None:
            steps.append(("mavlink", self.endpoint.close))
        if self._mavlink_retry is not None:
            steps.append(("mavlink_retry", self._mavlink_retry.cancel))
        if self.radar is not None:
            steps.append(("radar", self.radar.stop))
        if self.recorder is not None:
            steps.append(("recorder", self.recorder.close))
        if self.mcap is not None:       # waits for the writer to finish the file
            steps.append(("mcap", self._close_mcap))
        steps.append(("gc_watch", self.gc_watch.close))
        for site, step in steps:
            self.guard.call(f"shutdown_{site}", step)
        self.log.info("stopped", frames=self.core.frames, triggers=self.core.triggers,
                      setpoints=self.setpoints_sent, reason=self.stop_reason or None,
                      internal_errors=dict(self.guard.errors))


def run_service(cfg: Config, record_dir: str | None = None,
                log_format: str | None = None) -> int:
    configure_logging(cfg.daemon.log_level, fmt=log_format or cfg.daemon.log_format)
    log = structlog.get_logger("doa-daemon")
    try:
        asyncio.run(Daemon(cfg, record_dir=record_dir, log=log).run())
    except DoaError:
        raise                     # the user's to fix: the CLI prints it (exit 2)
    except Exception:  # noqa: BLE001 - a defect: its traceback, then a failing exit
        log.exception("internal_error", site="service")
        return 1
    return 0
