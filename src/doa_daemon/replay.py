"""``doa-daemon --replay FILE``: the service's frame path on a capture or a recording.

Two kinds of input, told apart by their first bytes:

- a raw capture of the data port (TI TLV bytes, e.g. from ``cat /dev/ttyACM1``):
  split at its magic words, frame k is delivered at t_k = (k + 1) T_f (T_f from
  ``radar.frame_period_s`` or ``--frame-period``), the ego state is the configured
  hover (``daemon.replay_hover_ned_m``);
- a recording of the daemon's own (``--record``): every input is applied in its
  recorded order with its recorded time, under the recorded configuration, so the
  commands come out bit for bit as they did; replay checks that and says so.

``--mavlink CONNECTION`` sends each frame's command as it happens (the
acceleration-only setpoint while a manoeuvre is in force, otherwise the nominal
position setpoint, plus a HEARTBEAT a second), to drive PX4 SITL or a ground
station from a capture. ``--speed 1`` paces the input at recorded timing,
``--speed 0`` runs as fast as possible; the pipeline's times are the recorded (virtual) ones either way, so the
decisions do not depend on the pacing. Tracks, triggers and commands are printed
as they happen, a latency table at the end.
"""

from __future__ import annotations

import asyncio
import math
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from doa_daemon.config import Config, config_from_mapping, to_toml
from doa_daemon.core import Core
from doa_daemon.errors import InputError
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED
from doa_daemon.radar_tlv import MAGIC
from doa_daemon.recording import Recorder, RecordingInfo, is_recording, read_recording

__all__ = ["ReplayResult", "replay", "split_frames"]


@dataclass
class ReplayResult:
    source: str
    kind: str                      # "capture" | "recording"
    frames: int = 0
    coasts: int = 0
    triggers: int = 0
    decisions: list[tuple] = field(default_factory=list)
    compared: int = 0
    mismatches: int = 0
    first_mismatch: int | None = None
    recording_truncated_at: int | None = None
    wall_s: float = 0.0


def _decision_key(accel, active, triggered) -> tuple:
    """A command as exact bits: float64 bytes, not decimal text."""
    return (struct.pack("<3d", *map(float, accel)), bool(active), bool(triggered))


class _MavlinkOutput:
    """Replay's optional MAVLink output: one setpoint per processed frame."""

    def __init__(self, cfg: Config, connection: str) -> None:
        from doa_daemon.px4.link import MavlinkCodec, MavlinkEndpoint, parse_connection

        px4 = cfg.px4
        self.cfg = cfg
        self.connection = connection
        self.codec = MavlinkCodec(px4.source_system, px4.source_component)
        self.endpoint = MavlinkEndpoint(parse_connection(connection, "--mavlink"), self.codec,
                                        lambda msg, t: None, lambda reason: None,
                                        time.monotonic_ns)
        self.sent = 0
        self._last_heartbeat = 0.0

    async def open(self) -> None:
        await self.endpoint.open()

    def send(self, core: Core, cmd, t_ns: int) -> None:
        from doa_daemon.px4 import messages

        px4 = self.cfg.px4
        ms = t_ns // 1_000_000
        if cmd.active:
            msg = messages.acceleration_setpoint(ms, px4.target_system, px4.target_component,
                                                 cmd.accel_ned_mps2)
        else:
            msg = messages.position_setpoint(ms, px4.target_system, px4.target_component,
                                             core.nominal.pos_sp_ned_m, core.nominal.yaw_sp_rad)
        self.sent += self.endpoint.send(msg)
        now = time.monotonic()
        if now - self._last_heartbeat >= 1.0:
            self.endpoint.send(messages.heartbeat())
            self._last_heartbeat = now

    def close(self) -> None:
        self.endpoint.close()


class _Printer:
    """Prints track births and deaths, triggers and commands as they happen."""

    def __init__(self, out: TextIO, t0_ns: int, quiet: bool,
                 mavlink: _MavlinkOutput | None = None) -> None:
        self.out = out
        self.mavlink = mavlink
        self.t0_ns = t0_ns
        self.quiet = quiet
        self.known: set[int] = set()
        self.decisions: list[tuple] = []
        self.was_active = False

    def on_decision(self, core: Core, frame, cmd, t_ns: int) -> None:
        self.decisions.append(_decision_key(cmd.accel_ned_mps2, cmd.active, cmd.triggered))
        if self.mavlink is not None:
            self.mavlink.send(core, cmd, t_ns)
        if self.quiet:
            return
        t = (t_ns - self.t0_ns) / 1e9
        head = (f"{t:9.3f} s  frame {frame.frame_number:>6} {frame.n_points:>4} pts"
                if frame is not None else f"{t:9.3f} s  (no frame: coasting)      ")
        tr = core.chain.tracks
        confirmed = {int(tr.track_id[i]): i
                     for i in np.flatnonzero(tr.status == STATUS_CONFIRMED)}
        events = []
        for tid in sorted(set(confirmed) - self.known):
            i = confirmed[tid]
            p, v = tr.pos[i], tr.vel[i]
            events.append(f"+track #{tid} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m "
                          f"v ({v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f}) m/s")
        for tid in sorted(self.known - set(confirmed)):
            events.append(f"-track #{tid}")
        self.known = set(confirmed)
        if cmd.triggered:
            events.append(f"TRIGGER obstacle #{cmd.obstacle_id} d_t {cmd.d_t_m:.2f} m "
                          f"d_crit {cmd.d_crit_m:.2f} m")
        if cmd.active:
            a = cmd.accel_ned_mps2
            events.append(f"evade a = ({a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}) m/s^2"
                          + (" [fallback]" if cmd.fallback else ""))
        elif self.was_active:
            events.append("manoeuvre ended: back to the nominal path")
        self.was_active = bool(cmd.active)
        for e in events:
            print(f"{head}  {e}", file=self.out)


def split_frames(data: bytes) -> list[bytes]:
    """Cut a raw capture before each magic word (bytes before the first stay with it)."""
    cuts = []
    i = data.find(MAGIC)
    while i >= 0:
        cuts.append(i)
        i = data.find(MAGIC, i + 1)
    if not cuts:
        return [data] if data else []
    bounds = [0, *cuts[1:], len(data)]
    return [data[a:b] for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


async def _pace(start_wall: float, virtual_s: float, speed: float) -> None:
    if speed > 0:
        delay = start_wall + virtual_s / speed - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)


async def _with_output(mavlink: _MavlinkOutput | None, run) -> None:
    """Open the optional MAVLink output on this loop, run the replay, close it here."""
    if mavlink is not None:
        try:
            await mavlink.open()
        except OSError as exc:
            run.close()  # never started: no "coroutine was never awaited"
            raise InputError(f"--mavlink {mavlink.connection}",
                             f"cannot open: {exc.strerror or exc}") from None
    try:
        await run
    finally:
        if mavlink is not None:
            mavlink.close()


async def _replay_capture(core: Core, data: bytes, cfg: Config, speed: float,
                          frame_period_s: float) -> None:
    d = cfg.daemon
    yaw = math.radians(d.replay_hover_yaw_deg)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    t0_ns = 1_000_000_000  # virtual clock starts at 1 s (0 means "never" for ego ages)
    core.set_ego(t0_ns, d.replay_hover_ned_m, (0.0, 0.0, 0.0), q)
    start = time.perf_counter()
    for k, chunk in enumerate(split_frames(data)):
        t_ns = t0_ns + int(round((k + 1) * frame_period_s * 1e9))
        await _pace(start, (t_ns - t0_ns) / 1e9, speed)
        core.feed(chunk, t_ns)
    core.parser.flush()


async def _replay_recording(core: Core, records, speed: float) -> None:
    start = time.perf_counter()
    t_first: int | None = None
    for record in records:
        kind, t_ns = record[0], record[1]
        if kind not in ("raw", "ego", "coast", "anchor"):
            continue
        if t_first is None:
            t_first = t_ns
        await _pace(start, (t_ns - t_first) / 1e9, speed)
        if kind == "raw":
            core.feed(record[2], t_ns)
        elif kind == "ego":
            core.set_ego(t_ns, record[2], record[3], record[4])
        elif kind == "coast":
            core.coast(t_ns)
        else:
            core.nominal.anchor(core.ego, t_ns * 1e-9)
    core.parser.flush()


def replay(cfg: Config, path: str | Path, *, speed: float = 0.0,
           frame_period_s: float | None = None, record_dir: str | None = None,
           out: TextIO | None = None, quiet: bool = False,
           use_recorded_config: bool = True, mavlink: str | None = None) -> ReplayResult:
    """Run the frame path on ``path``; print events and the latency table to ``out``."""
    out = out or sys.stdout
    source = str(path)
    if not Path(path).is_file():
        raise InputError(source, "no such file" if not Path(path).exists() else "not a file")
    kind = "recording" if is_recording(path) else "capture"
    info = RecordingInfo()
    records = None
    if kind == "recording":
        records = list(read_recording(path, info))
        if use_recorded_config and info.config_toml:
            import tomllib
            cfg = config_from_mapping(tomllib.loads(info.config_toml), f"{source} (header)")
    recorder = None
    if record_dir:
        stamp = time.strftime("%Y%m%dT%H%M%S")
        recorder = Recorder(Path(record_dir) / f"replay-{Path(source).stem}-{stamp}.rec",
                            to_toml(cfg))
    output = _MavlinkOutput(cfg, mavlink) if mavlink else None
    printer = _Printer(out, 0, quiet, output)
    core = Core(cfg, recorder=recorder, observer=printer, live_clock=False)
    core.warm_up()
    period = frame_period_s if frame_period_s is not None else cfg.radar.frame_period_s
    result = ReplayResult(source, kind)
    print(f"replay {source}: {kind}, frame period {period * 1e3:.1f} ms, "
          f"speed {'as fast as possible' if speed <= 0 else f'{speed:g}x'}"
          + (f", MAVLink to {mavlink}" if mavlink else ""), file=out)
    t0 = time.perf_counter()
    try:
        if kind == "capture":
            printer.t0_ns = 1_000_000_000
            data = Path(path).read_bytes()
            asyncio.run(_with_output(output, _replay_capture(core, data, cfg, speed, period)))
        else:
            first = next((r[1] for r in records if r[0] in ("raw", "ego")), 0)
            printer.t0_ns = first
            asyncio.run(_with_output(output, _replay_recording(core, records, speed)))
    finally:
        if recorder is not None:
            recorder.close()

    result.wall_s = time.perf_counter() - t0
    result.frames, result.coasts, result.triggers = core.frames, core.coasts, core.triggers
    result.decisions = printer.decisions
    result.recording_truncated_at = info.truncated_at
    if kind == "recording":
        recorded = _decisions_of(records)
        result.compared = min(len(recorded), len(result.decisions))
        for i in range(result.compared):
            if recorded[i] != result.decisions[i]:
                result.mismatches += 1
                if result.first_mismatch is None:
                    result.first_mismatch = i
        result.mismatches += abs(len(recorded) - len(result.decisions))
    _print_summary(core, result, out)
    return result


def _decisions_of(records) -> list[tuple]:
    return [_decision_key(r[3], r[4], r[5]) for r in records if r[0] == "decision"]


def _print_summary(core: Core, result: ReplayResult, out: TextIO) -> None:
    p = core.parser.counters
    dropped = ", ".join(f"{k} {v}" for k, v in sorted(p.dropped.items())) or "none"
    print(f"\nend of {result.kind}: {result.frames} frames, dropped: {dropped}, "
          f"bytes skipped {p.bytes_skipped}, coasting steps {result.coasts}, "
          f"triggers {result.triggers}, wall {result.wall_s:.2f} s", file=out)
    if result.kind == "recording":
        verdict = ("identical, bit for bit" if result.mismatches == 0
                   else f"{result.mismatches} DIFFER (first at decision "
                        f"{result.first_mismatch})")
        print(f"commands compared with the recording: {result.compared}: {verdict}", file=out)
        if result.recording_truncated_at is not None:
            print(f"recording cut short at byte {result.recording_truncated_at} "
                  "(the run was killed): replayed up to there", file=out)
    print("\n" + core.stats.table(), file=out)
