"""The service's loop: one asyncio event loop, its 200 Hz tick, the command sink the
frame path calls, and the life cycle (start, run, the orderly shutdown with a hold
setpoint last). The concerns it wires live beside it: the radar
(:mod:`.radar_port`), the vehicle link (:mod:`.vehicle_link`), the reporting
(:mod:`.reporting`) and the loop's fault guards (:mod:`.faults`).
"""

from __future__ import annotations

import asyncio
import os
import signal
import time

import numpy as np
import structlog

from doa_daemon import scheduling
from doa_daemon.backoff import Backoff
from doa_daemon.clock import PeriodicTimer
from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.daemon.faults import GcWatch, LoopGuard
from doa_daemon.daemon.radar_port import RadarHealth, RadarPort
from doa_daemon.daemon.reporting import Reporting
from doa_daemon.daemon.vehicle_link import VehicleLink, EndpointOutput
from doa_daemon.errors import DoaError
from doa_daemon.logs import AvoidanceLog, configure_logging
from doa_daemon.mcap_recorder import McapRecorder
from doa_daemon.px4 import messages
from doa_daemon.px4.guard import SetpointGuard
from doa_daemon.px4.link import MavlinkEndpoint
from doa_daemon.px4.obstacles import ObstaclePublisher
from doa_daemon.px4.offboard import REANCHOR, OffboardPolicy
from doa_daemon.px4.vehicle import VehicleMonitor
from doa_daemon.sdnotify import Notifier
from doa_daemon.stream import SetpointStream

__all__ = ["Daemon", "run_service"]


class Daemon(RadarHealth, VehicleLink, Reporting):
    """Wires the radar port, the core, the PX4 link and the 200 Hz publisher.

    Its concerns are mixins, one module each (:mod:`doa_daemon.daemon`); the state
    they share is set up here, in :meth:`__init__`, once.
    """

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
                                     EndpointOutput(self))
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
        self._mavlink_backoff = Backoff(cfg.daemon.reopen_backoff_min_s,
                                        cfg.daemon.reopen_backoff_max_s)
        self._foreign_sources = 0
        self.scheduling: scheduling.Scheduling | None = None   # what start() obtained
        self._busy_task: asyncio.Task | None = None
        self._response_warned = False
        self._max_wait_ns = int(round(cfg.avoidance.max_frame_wait_s * 1e9))
        self._frames_stale = False     # frames are coming out of a backlog (logged once)
        self._fresh_run = 0
        self.guard = LoopGuard(self.log)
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
