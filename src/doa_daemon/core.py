"""The frame path shared by the service and by replay.

Bytes in (with their arrival time) -> streaming parser -> :class:`Chain` -> an
evasive setpoint out *at once* when a manoeuvre is in force, and the decision to
whoever observes it (recorder, replay printer, telemetry). The :class:`Core`
knows no sockets and no event loop: the service feeds it from the serial port's
reader callback and its 200 Hz tick, replay feeds it from a file. Everything it
does per frame is synchronous, in the callback that delivered the frame's last
byte.

The output side is a :class:`CommandSink`; the core only decides *what* to send
and *when* (immediately on a new evasive command, or when a manoeuvre ends).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from doa_daemon.config import Config
from doa_daemon.frame_wait import FrameWait
from doa_daemon.pipeline.avoidance import AvoidanceCommand
from doa_daemon.pipeline.chain import Chain
from doa_daemon.pipeline.ego import EgoHistory, EgoState
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED
from doa_daemon.px4.nominal import NominalController
from doa_daemon.radar_tlv import Frame, StreamParser
from doa_daemon.recording import Recorder
from doa_daemon.telemetry import LatencyStats
from doa_daemon.vehicle_response import ResponseMonitor

if TYPE_CHECKING:
    from doa_daemon.mcap_recorder import McapRecorder

__all__ = ["CommandSink", "Core", "FrameObserver"]


class CommandSink(Protocol):
    def evasive(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        """Send an acceleration-only setpoint now; True when it went out."""

    def manoeuvre_ended(self) -> None:
        """The manoeuvre is over: go back to the nominal path at once."""


class FrameObserver(Protocol):
    def on_decision(self, core: Core, frame: Frame | None, cmd: AvoidanceCommand,
                    t_ns: int) -> None:
        """Called after every processed frame (``frame`` None for a coast step)."""


class Core:
    """Parser + chain + nominal path + statistics + optional recording (msgpack, and
    the live MCAP channels of ``--record FILE.mcap``: ``mcap``)."""

    def __init__(self, cfg: Config, *, sink: CommandSink | None = None,
                 recorder: Recorder | None = None, observer: FrameObserver | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 live_clock: bool = True, mcap: McapRecorder | None = None) -> None:
        self.cfg = cfg
        self.parser = StreamParser.from_config(cfg.radar)
        self.chain = Chain(cfg)
        self.ego = EgoState()            # the newest samples, as they arrive
        self.ego_history = EgoHistory(cfg.px4.ego_history_samples,
                                      cfg.px4.ego_max_extrapolation_s)
        self.frame_ego = EgoState()      # the pose the last frame was placed with
        self._measurement_latency_ns = int(round(cfg.radar.measurement_latency_s * 1e9))
        self._response_sample_ns = 0     # the last velocity sample the monitor took
        self.nominal = NominalController(cfg.px4)
        self.response = ResponseMonitor.from_config(cfg)
        self.stats = LatencyStats()
        self.sink = sink
        self.recorder = recorder
        self.mcap = mcap
        self.observer = observer
        self.clock_ns = clock_ns
        self.live_clock = live_clock  # arrival times are on clock_ns (not virtual)
        # The command in force: an evasive acceleration while `evasive_active`.
        self.evasive_active = False
        self.evasive_accel = np.zeros(3)
        self.evasive_stamp_ns = 0
        self.last_frame_ns = 0
        self.last_step_ns = 0            # arrival time of the last frame (or coast)
        self._last_chain_ns = 0          # the chain's time at it (a measurement time)
        self._bytes_fed = 0
        # wire time of one byte at the data baud (8N1), in ns x 1000 (integer maths)
        self._wire_ns_per_byte_x1000 = 10 * 10**12 // cfg.radar.data_baud
        # One read of the data port takes at most one setpoint period of wire bytes (the
        # service reads so; a shorter read emptied the buffer: frame_wait's anchor).
        self.read_size = max(1024, int(cfg.radar.data_baud / 10 / cfg.px4.setpoint_rate_hz))
        self.frame_wait = FrameWait(cfg.radar, self.read_size)
        self._max_wait_ns = int(round(cfg.avoidance.max_frame_wait_s * 1e9))
        self.last_wait_ns = 0        # the last frame's wait in the receive buffer (a bound)
        self.frames_stale = 0        # frames that waited longer than max_frame_wait_s
        self.frames = 0
        self.coasts = 0
        self.triggers = 0
        self.commands_sent = 0
        self.steps_without_ego = 0   # frames and coasts before the first ego sample

    # -- set-up ---------------------------------------------------------------------
    def warm_up(self) -> float:
        """JIT-compile or cache-load every kernel; returns the seconds it took."""
        t0 = time.perf_counter()
        self.parser.warm_up()
        self.chain.warm_up()
        self.stats.warm_up()
        return time.perf_counter() - t0

    def anchor(self, t_ns: int) -> None:
        """Start the nominal path at the current ego state (recorded for replay)."""
        self.nominal.anchor(self.ego, t_ns * 1e-9)
        if self.recorder is not None:
            self.recorder.anchor(t_ns)

    def ego_updated(self, t_ns: int) -> None:
        """The ego state changed (PX4 sample); keep its samples in the history and
        record it in arrival order, with the times its samples are valid at.

        Only once it is known (position and attitude): a replayed ego record is a
        complete state, so recording a position before the first attitude made
        replay process steps the service had skipped (``steps_without_ego``)."""
        ego = self.ego
        if ego.pos_valid_ns > self._response_sample_ns:   # a new velocity sample
            self._response_sample_ns = ego.pos_valid_ns
            self.response.ego(ego.pos_valid_ns * 1e-9, ego.vel_ned_mps)
        self.ego_history.push(ego)
        if self.recorder is not None and ego.known:
            self.recorder.ego(t_ns, ego.pos_ned_m, ego.vel_ned_mps, ego.q_ned_from_body,
                              ego.pos_valid_ns, ego.att_valid_ns)

    def set_ego(self, t_ns: int, pos, vel, q, pos_valid_ns: int | None = None,
                att_valid_ns: int | None = None) -> None:
        """A complete ego state (recording or configured hover), taken verbatim; its
        samples are valid at their receive time unless told otherwise."""
        self.ego.assign(pos, vel, q, t_ns, pos_valid_ns, att_valid_ns)
        self.ego_updated(t_ns)

    def measured_at_ns(self, frame: Frame, t_ns: int) -> int:
        """When a frame whose last byte came at ``t_ns`` measured the scene: less its
        wire time at the data baud (8N1) and ``radar.measurement_latency_s``."""
        wire_ns = frame.total_packet_len * self._wire_ns_per_byte_x1000 // 1000
        return t_ns - wire_ns - self._measurement_latency_ns

    # -- input ----------------------------------------------------------------------
    def feed(self, data: bytes, t_ns: int) -> int:
        """Bytes from the data port, read at ``t_ns``; returns the frames processed.

        A read can hold several frames (the loop was busy, or the USB bridge
        batched them). Each frame is timed by its own last byte: the read's time
        minus the wire time of the bytes that followed it in this read,

            t_k = t_read - (bytes fed - end_k) * 10 / baud        (8N1: 10 bits a byte),

        and never before the previous step (frame or coast), so the tracker's time
        only moves forward. Frames that arrive together keep their true spacing
        (the tracker needs a real dt), and the times do not depend on how the
        kernel happened to chunk the bytes.

        A frame that waited in the receive buffer longer than
        ``avoidance.max_frame_wait_s`` (:class:`~doa_daemon.frame_wait.FrameWait`)
        updates the tracks but may not start a manoeuvre, and no evasive setpoint
        is sent from it nor is the one in force renewed by it.
        """
        if self.recorder is not None:
            self.recorder.raw(t_ns, data)
        self._bytes_fed += len(data)
        n = 0
        for frame in self.parser.feed(data, t_ns):
            behind = self._bytes_fed - (frame.stream_offset + frame.total_packet_len)
            t_frame = t_ns - max(0, behind) * self._wire_ns_per_byte_x1000 // 1000
            # a frame the parser held (radar_tlv rule 3) keeps the time of its last byte
            t_frame = min(t_frame, frame.arrival_ns)
            wait = self.frame_wait.frame(frame.frame_number, frame.total_packet_len,
                                         t_frame, t_ns)
            frame.arrival_ns = max(t_frame, self.last_step_ns + 1)
            self._step(frame, frame.arrival_ns, wait)
            n += 1
        self.frame_wait.read_done(len(data))
        return n

    def flush(self, t_ns: int) -> int:
        """End of a capture (replay): process the frame the parser held for the bytes
        after it (radar_tlv rule 3), if any; returns the frames processed."""
        n = 0
        for frame in self.parser.flush():
            frame.arrival_ns = max(min(frame.arrival_ns, t_ns), self.last_step_ns + 1)
            self._step(frame, frame.arrival_ns)
            n += 1
        return n

    def coast_if_due(self, now_ns: int, frame_period_ns: int, radar_silent: bool) -> bool:
        """Coast when a frame is overdue; True when it did.

        A silent radar (no frame for ``daemon.radar_silence_s``) coasts every frame
        period. Mid-manoeuvre a frame overdue by half a period is not waited for: the
        tracker coasts and the avoidance decides on its prediction, so the command in
        force always comes from a decision at most 1.5 frame periods old, and the
        manoeuvre ends as the tracks expire rather than radar_silence_s after the last
        frame."""
        since = now_ns - self.last_step_ns
        if (radar_silent and since >= frame_period_ns) or (
                self.evasive_active and self.ego.known and since >= frame_period_ns * 3 // 2):
            self.coast(now_ns)
            return True
        return False

    def coast(self, t_ns: int) -> None:
        """A frame period passed without a frame (radar silent): tracks coast."""
        if self.recorder is not None:
            self.recorder.coast(t_ns)
        self.coasts += 1
        self._step(None, t_ns)

    # -- the frame path -------------------------------------------------------------
    def _step(self, frame: Frame | None, t_ns: int, wait_ns: int = 0) -> None:
        if not self.ego.known:
            # No pose yet (PX4 has not spoken): a frame cannot be placed in NED and
            # the nominal path has nowhere to start. Count it; do not guess.
            self.steps_without_ego += 1
            return
        start_ns = self.clock_ns()
        if not self.nominal.anchored:
            self.anchor(t_ns)
        # the chain runs on the frame's measurement time, with the pose at that time;
        # never before its previous step, so that its time only moves forward
        t_meas_ns = t_ns if frame is None else self.measured_at_ns(frame, t_ns)
        t_meas_ns = max(t_meas_ns, self._last_chain_ns + 1)
        t_s = t_meas_ns * 1e-9
        ego = self.frame_ego
        if not self.ego_history.at(t_meas_ns, ego):
            ego.copy_from(self.ego)
        self.nominal.update(self.ego, t_ns * 1e-9)
        a_nom = self.nominal.accel_nominal_ned_mps2
        fresh = wait_ns <= self._max_wait_ns
        if frame is not None:
            snr = frame.snr_db if frame.has_side_info else None
            cmd = self.chain.run_frame(frame.points, snr, ego, a_nom, t_s,
                                       n_points=frame.n_points, may_start=fresh)
            self.frames += 1
            self.last_frame_ns = t_ns
            self.last_wait_ns = wait_ns
            self.frames_stale += not fresh
        else:
            cmd = self.chain.run_empty(ego, a_nom, t_s)
        self.last_step_ns = t_ns
        self._last_chain_ns = t_meas_ns
        if cmd.triggered:
            self.triggers += 1
        # the command acts from when it is sent (the frame's arrival), not from when
        # the frame measured
        self.response.command(t_ns * 1e-9, cmd.accel_ned_mps2, cmd.active, a_nom)
        was_active = self.evasive_active
        self.evasive_active = bool(cmd.active)
        sent = False
        if cmd.active:
            if fresh:   # a stale frame's decision neither goes out nor renews the one in force
                self.evasive_accel[:] = cmd.accel_ned_mps2
                self.evasive_stamp_ns = t_ns
                if self.sink is not None:
                    sent = self.sink.evasive(self.evasive_accel, t_ns)
        elif was_active:
            # the manoeuvre is over (the vehicle came to rest): hold there, then back to
            # the nominal path at the cruise speed, never a jump of the position target
            self.nominal.resume(self.ego, t_ns * 1e-9)
            if self.sink is not None:
                self.sink.manoeuvre_ended()
        done_ns = self.clock_ns()
        frame_age = start_ns - t_ns if (self.live_clock and frame is not None) else -1
        self.stats.record_frame(self.chain.stage_times, frame_age)
        t_cm = done_ns - t_ns if self.live_clock else -1
        if sent:
            self.commands_sent += 1
            if t_cm >= 0:
                self.stats.record_command(t_cm)
        if self.recorder is not None:
            self._record(frame, cmd, t_ns, t_cm)
        if self.mcap is not None:       # after the setpoint: a copy into a pipe
            self.mcap.step(self, frame, cmd, t_ns)
        if self.observer is not None:
            self.observer.on_decision(self, frame, cmd, t_ns)

    def _record(self, frame: Frame | None, cmd: AvoidanceCommand, t_ns: int,
                t_cm: int) -> None:
        rec = self.recorder
        rec.decision(t_ns, frame.frame_number if frame is not None else -1,
                     cmd.accel_ned_mps2, cmd.active, cmd.triggered,
                     _finite(cmd.d_t_m), _finite(cmd.d_crit_m), cmd.fallback,
                     cmd.obstacle_id)
        tr = self.chain.tracks
        rows = [[int(tr.track_id[i]), *map(float, tr.pos[i]), *map(float, tr.vel[i])]
                for i in np.flatnonzero(tr.status == STATUS_CONFIRMED)]
        if rows:
            rec.tracks(t_ns, rows)
        rec.latency(t_ns, [int(v) for v in self.chain.stage_times.ns], t_cm)


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else -1.0
