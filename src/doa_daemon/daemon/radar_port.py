"""The radar's side of the service: its data UART as a loop reader, reopened with
backoff, and the health of its frames (silence and its likely cause, frames out of a
backlog, the profile against the configuration, the .cfg sent at start).

The mixin :class:`RadarHealth` is one concern of :class:`~doa_daemon.daemon.Daemon`;
it owns the ``_radar_*``, ``_frames_*``, ``_bytes_*`` and ``_fresh_run`` state.
"""

from __future__ import annotations

import asyncio
import time

from doa_daemon.backoff import Backoff
from doa_daemon.core import Core
from doa_daemon.serial_port import LoopSerial

__all__ = ["RadarHealth", "RadarPort"]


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
        self._backoff = Backoff(backoff_min_s, backoff_max_s)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._retry: asyncio.TimerHandle | None = None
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
            delay, begins = self._backoff.failed()
            if begins:
                self._log.warning("radar_port_unavailable", device=self.device,
                                  reason=str(exc), retry_s=delay)
            self._retry = self._loop.call_later(delay, self._try_open)
            return
        self.opens += 1
        self._backoff.opened()
        self._log.info("radar_port_open", device=self.device, baud=self._port.baud)

    def _bytes(self, data: bytes, t_ns: int) -> None:
        self.bytes_in += len(data)
        self._on_bytes(data, t_ns)

    def _lost(self, reason: str) -> None:
        self.losses += 1
        delay, _ = self._backoff.failed()
        self._log.warning("radar_port_lost", device=self.device, reason=reason,
                          retry_s=delay)
        self._retry = self._loop.call_later(delay, self._try_open)

    def stop(self) -> None:
        if self._retry is not None:
            self._retry.cancel()
        self._port.close()


class RadarHealth:
    """The daemon's radar concern: bytes into the core, silence, stale frames, the profile."""

    # -- inputs -------------------------------------------------------------------------
    def _on_radar_bytes(self, data: bytes, t_ns: int) -> None:
        self.guard.call("frame_path", self.core.feed, data, t_ns)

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

    async def _configure_radar(self) -> None:
        from doa_daemon.radar_cli import configure_radar

        r = self.cfg.radar
        self.notifier.status("configuring radar")
        await asyncio.to_thread(configure_radar, r.cli_port, r.profile_cfg,
                                timeout_s=r.command_timeout_s, baud=r.cli_baud)
        self.log.info("radar_configured", cfg=r.profile_cfg, port=r.cli_port)
