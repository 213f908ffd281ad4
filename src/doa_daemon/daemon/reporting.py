"""What the service tells: the latency histograms over MAVLink and the once-a-second
log line, and the recordings (msgpack, MCAP) that never keep it from flying.

The mixin :class:`Reporting` is one concern of :class:`~doa_daemon.daemon.Daemon`; it
owns the ``_tel_*`` and ``_tick_late*`` state.
"""

from __future__ import annotations

import time

from doa_daemon.config import to_toml
from doa_daemon.mcap_recorder import McapRecorder, recording_paths
from doa_daemon.px4 import messages
from doa_daemon.radar_tlv import point_tlv_warning
from doa_daemon.recording import Recorder
from doa_daemon.telemetry import QUANTITIES

__all__ = ["Reporting"]


class Reporting:
    """The daemon's reporting concern: telemetry, the latency line, the recordings."""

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
