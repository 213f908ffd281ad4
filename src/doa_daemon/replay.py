"""``doa-daemon --replay FILE``: the service's frame path on a capture or a recording.

Two kinds of input, told apart by their first bytes:

- a raw capture of the data port (TI TLV bytes, e.g. from ``cat /dev/ttyACM1``):
  cut into one read per frame (each read ends 7 bytes into the next magic word, so the
  parser sees at once that no magic word began inside the frame), frame k is delivered
  at t_k = (k + 1) T_f, the ego state is the configured hover
  (``daemon.replay_hover_ned_m``). T_f is ``--frame-period`` when given, else the period
  the frames' timeCpuCycles show (``capture.capture_frame_period``: the IWR1843
  captures run at 100 ms), else ``radar.frame_period_s``;
- a recording of the daemon's own (``--record``): every input is applied in its
  recorded order with its recorded time, under the recorded configuration, so the
  commands come out bit for bit as they did; replay checks that and says so.

Both are streamed: a file is read a block at a time and a recording's records one at a
time, so memory does not grow with the file (the decisions, a few dozen bytes a frame,
are kept for the comparison and the result).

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
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from doa_daemon.config import Config, config_from_mapping, to_toml
from doa_daemon.core import Core
from doa_daemon.errors import InputError
from doa_daemon.mcap_recorder import McapRecorder, recording_paths
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED
from doa_daemon.radar_tlv import MAGIC, point_tlv_warning
from doa_daemon.recording import Recorder, RecordingInfo, is_recording, read_recording

__all__ = ["INPUT_KINDS", "ReplayResult", "apply_input", "capture_period", "check_source",
           "iter_frame_chunks", "recorded_config", "replay", "split_frames"]

READ_BLOCK_BYTES = 1 << 16
_CUT_AFTER_MAGIC = len(MAGIC) - 1   # a read ends this far into the next magic word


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
    frame_period_s: float | None = None   # captures: the period used
    frame_period_source: str = ""         # where it came from
    warnings: list[str] = field(default_factory=list)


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
                 mavlink: _MavlinkOutput | None = None, flush: bool = False) -> None:
        self.out = out
        self.flush = flush   # a paced replay: each line when it happens, not in blocks
        self.mavlink = mavlink
        self.t0_ns = t0_ns
        self.quiet = quiet
        self.known: set[int] = set()
        self.decisions: list[tuple] = []
        self.was_active = False
        self._run_text = ""       # the event line repeated on consecutive frames
        self._run_head = ""       # the head of its latest frame
        self._run_count = 0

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
        # the command line of a manoeuvre repeats frame after frame: it is folded
        repeat = events[-1] if cmd.active else None
        if repeat is None or repeat != self._run_text:
            self.end_run()
        elif events:
            events.pop()
            self._run_head = head
            self._run_count += 1
        for e in events:
            print(f"{head}  {e}", file=self.out, flush=self.flush)
        if repeat is not None and not self._run_count:
            self._run_text, self._run_head, self._run_count = repeat, head, 1

    def end_run(self) -> None:
        """Close a run of one command line repeated on consecutive frames (other lines
        may come between): it was printed at its first frame; its last frame gets it
        again with the count (``x N``, frames in all)."""
        if self._run_count > 1:
            print(f"{self._run_head}  {self._run_text}  x {self._run_count}", file=self.out,
                  flush=self.flush)
        self._run_text, self._run_count = "", 0


def _cut(blocks: Iterable[bytes]) -> Iterator[bytes]:
    """One chunk per frame: a chunk ends 7 bytes into the magic word after the one it
    starts with (bytes before the first magic word stay with the first chunk)."""
    pending = bytearray()
    scan = 0
    first = True
    for block in blocks:
        pending += block
        while True:
            p = pending.find(MAGIC, scan)
            if p < 0:
                scan = max(0, len(pending) - len(MAGIC) + 1)
                break
            if first:
                first = False
                scan = p + 1
                continue
            cut = p + _CUT_AFTER_MAGIC
            yield bytes(pending[:cut])
            del pending[:cut]
            scan = 0
    if pending:
        yield bytes(pending)


def split_frames(data: bytes) -> list[bytes]:
    """A raw capture in memory cut into one chunk per frame (as :func:`iter_frame_chunks`)."""
    return list(_cut([data]))


def iter_frame_chunks(path: str | Path, block: int = READ_BLOCK_BYTES) -> Iterator[bytes]:
    """A raw capture file cut into one chunk per frame, read a block at a time."""
    with open(path, "rb") as f:
        yield from _cut(iter(lambda: f.read(block), b""))


def capture_period(cfg: Config, path: str | Path, frame_period_s: float | None
                   ) -> tuple[float, str]:
    """(T_f, where it came from) for replaying a raw capture: ``--frame-period``, else
    the timeCpuCycles of its frames, else ``radar.frame_period_s``. A file in which
    not one frame parses is an :class:`InputError` saying what to check."""
    return _period(cfg, probe_frames(cfg, path), frame_period_s)


def _period(cfg: Config, found, frame_period_s: float | None) -> tuple[float, str]:
    if frame_period_s is not None:
        return frame_period_s, "--frame-period"
    if found.period is not None:
        return found.period.period_s, found.period.describe()
    return cfg.radar.frame_period_s, "radar.frame_period_s (the frames carry no timeCpuCycles)"


def probe_frames(cfg: Config, path: str | Path):
    """The capture's first frames (:func:`doa_daemon.capture.probe_capture`), or an
    :class:`InputError` with the reason when not one frame parses."""
    from doa_daemon.capture import CONFIG_DIALECT_HINT, probe_capture

    found = probe_capture(path, cfg.radar, auto_hint=CONFIG_DIALECT_HINT)
    if found.hint is not None:
        raise InputError(str(path), f"not one radar frame: {found.hint}")
    return found


#: At ``--speed 0`` the replay yields to the event loop once every this many frames:
#: the only moment a Ctrl-C (asyncio cancels the replay) can take effect.
_YIELD_EVERY_FRAMES = 16


async def _pace(start_wall: float, virtual_s: float, speed: float, k: int) -> None:
    """Wait until frame ``k``'s time at ``speed`` (none at 0); yield to the loop either
    way now and then, so that Ctrl-C stops a replay that runs behind or unpaced."""
    delay = start_wall + virtual_s / speed - time.perf_counter() if speed > 0 else 0.0
    if delay > 0:
        await asyncio.sleep(delay)
    elif speed > 0 or k % _YIELD_EVERY_FRAMES == 0:
        await asyncio.sleep(0)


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


async def _replay_capture(core: Core, chunks: Iterable[bytes], cfg: Config, speed: float,
                          frame_period_s: float) -> None:
    d = cfg.daemon
    yaw = math.radians(d.replay_hover_yaw_deg)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    t0_ns = 1_000_000_000  # virtual clock starts at 1 s (0 means "never" for ego ages)
    core.set_ego(t0_ns, d.replay_hover_ned_m, (0.0, 0.0, 0.0), q)
    start = time.perf_counter()
    t_ns = t0_ns
    for k, chunk in enumerate(chunks):
        t_ns = t0_ns + int(round((k + 1) * frame_period_s * 1e9))
        await _pace(start, (t_ns - t0_ns) / 1e9, speed, k)
        core.feed(chunk, t_ns)
    core.flush(t_ns)


class _Comparison:
    """The recorded decisions against the replayed ones, as both arrive."""

    def __init__(self, produced: list[tuple]) -> None:
        self.produced = produced
        self.recorded = 0
        self.pending: list[tuple[int, tuple]] = []
        self.mismatches = 0
        self.first_mismatch: int | None = None

    def add(self, key: tuple) -> None:
        i = self.recorded
        self.recorded += 1
        if i < len(self.produced):
            self._check(i, key)
        else:
            self.pending.append((i, key))

    def _check(self, i: int, key: tuple) -> None:
        if self.produced[i] != key:
            self.mismatches += 1
            if self.first_mismatch is None:
                self.first_mismatch = i

    def finish(self, cut: bool = False) -> tuple[int, int, int | None]:
        """(compared, mismatches, first mismatch) once the input is done. In a recording
        ``cut`` short, the inputs before the cut may have made decisions whose records
        came after it: those are not mismatches."""
        for i, key in self.pending:
            if i < len(self.produced):
                self._check(i, key)
        self.pending.clear()
        compared = min(self.recorded, len(self.produced))
        extra = len(self.produced) - self.recorded   # < 0: recorded decisions not made
        if cut and extra > 0:
            extra = 0
        return compared, self.mismatches + abs(extra), self.first_mismatch


async def _replay_recording(core: Core, records: Iterable[list[Any]], speed: float,
                            printer: _Printer, comparison: _Comparison) -> None:
    start = time.perf_counter()
    t_first: int | None = None
    for k, record in enumerate(records):
        kind, t_ns = record[0], record[1]
        if kind == "decision":
            comparison.add(_decision_key(record[3], record[4], record[5]))
            continue
        if kind not in INPUT_KINDS:
            continue
        if t_first is None:
            t_first = t_ns
            printer.t0_ns = t_ns
        await _pace(start, (t_ns - t_first) / 1e9, speed, k)
        apply_input(core, record)
    # the recorded run never saw an end of stream: no held frame is processed here
    core.parser.flush()


INPUT_KINDS = ("raw", "ego", "coast", "anchor")


def apply_input(core: Core, record: list[Any]) -> bool:
    """Apply one recorded input record (INPUT_KINDS) to ``core`` as the run applied it;
    False for a record that is not an input."""
    kind, t_ns = record[0], record[1]
    if kind == "raw":
        core.feed(record[2], t_ns)
    elif kind == "ego":
        valid = record[5] if len(record) > 5 else None
        if _valid_times(valid):
            core.set_ego(t_ns, record[2], record[3], record[4], valid[0], valid[1])
        else:                          # a recording from before the samples' times
            core.set_ego(t_ns, record[2], record[3], record[4])
    elif kind == "coast":
        core.coast(t_ns)
    elif kind == "anchor":
        core.nominal.anchor(core.ego, t_ns * 1e-9)
    else:
        return False
    return True


def _valid_times(v: Any) -> bool:
    """An ego record's optional sixth field: [pos_valid_ns, att_valid_ns], integers."""
    return (isinstance(v, list) and len(v) == 2
            and all(type(x) is int and 0 <= x < (1 << 63) for x in v))  # noqa: E721


def recorded_config(source: str, toml_text: str) -> Config:
    """The configuration in a recording's header, or an InputError naming the file."""
    try:
        mapping = tomllib.loads(toml_text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, f"header record: its configuration is not valid TOML ({exc})",
                         offset=0) from None
    return config_from_mapping(mapping, f"{source} (header)")


def check_source(path: str | Path) -> None:
    """Raise :class:`InputError` unless ``path`` is a file (the command line asks this
    before compiling anything: a mistyped name costs no cold compile)."""
    if not Path(path).is_file():
        raise InputError(str(path), "no such file" if not Path(path).exists()
                         else "not a file")


def replay(cfg: Config, path: str | Path, *, speed: float = 0.0,
           frame_period_s: float | None = None, record_dir: str | None = None,
           out: TextIO | None = None, quiet: bool = False,
           use_recorded_config: bool = True, mavlink: str | None = None,
           radar_profile: str | None = None) -> ReplayResult:
    """Run the frame path on ``path``; print events and the latency table to ``out``.

    A capture is replayed with its own frame period and, given its ``.cfg``
    (``radar_profile``), its resolutions and point limits
    (:func:`capture_config`); where its profile cannot serve the avoidance
    (:func:`~doa_daemon.radar_cli.avoidance_limits`) replay says so first.
    A bad file raises :class:`InputError` (a malformed recording names the byte offset
    and the record; a file without one radar frame says what to check), never
    another exception.
    """
    out = out or sys.stdout
    source = str(path)
    check_source(path)
    kind = "recording" if is_recording(path) else "capture"
    info = RecordingInfo()
    records: Iterator[list[Any]] = iter(())
    period = how = None
    notes: list[str] = []
    if kind == "recording":
        if radar_profile is not None:
            raise InputError(f"--radar-profile {radar_profile}", "only for a raw capture: a "
                             "recording is replayed under its recorded configuration")
        records = read_recording(path, info)
        first = next(records, None)   # reads (and checks) the header
        if first is not None:
            records = _prepend(first, records)
        if use_recorded_config and info.config_toml:
            cfg = recorded_config(source, info.config_toml)
    else:
        found = probe_frames(cfg, path)
        period, how = _period(cfg, found, frame_period_s)
        cfg, notes = capture_config(cfg, found, period, frame_period_s is not None,
                                    radar_profile)
    recorder = mcap = None
    if record_dir:
        stamp = time.strftime("%Y%m%dT%H%M%S")
        rec_path, mcap_path = recording_paths(record_dir,
                                              f"replay-{Path(source).stem}-{stamp}.rec")
        recorder = Recorder(rec_path, to_toml(cfg))
        if mcap_path is not None:
            mcap = McapRecorder.for_config(mcap_path, cfg, recorder.started_unix_s, wait=True)
    output = _MavlinkOutput(cfg, mavlink) if mavlink else None
    printer = _Printer(out, 0, quiet, output, flush=speed > 0)
    core = Core(cfg, recorder=recorder, observer=printer, live_clock=False, mcap=mcap)
    core.warm_up()
    result = ReplayResult(source, kind, frame_period_s=period, frame_period_source=how or "")
    result.warnings += [n.removeprefix("warning: ") for n in notes if n.startswith("warning")]
    timing = (f"frame period {period * 1e3:.1f} ms ({how})" if period is not None
              else "recorded timing")
    print(f"replay {source}: {kind}, {timing}, "
          f"speed {'as fast as possible' if speed <= 0 else f'{speed:g}x'}"
          + (f", MAVLink to {mavlink}" if mavlink else ""), file=out, flush=True)
    for note in notes:
        print(note, file=out)
    if recorder is not None:
        print(f"recording to {recorder.path}"
              + (f" and {mcap.path}" if mcap is not None else ""), file=out, flush=True)
    comparison = _Comparison(printer.decisions)
    t0 = time.perf_counter()
    try:
        if kind == "capture":
            printer.t0_ns = 1_000_000_000
            asyncio.run(_with_output(output, _replay_capture(
                core, iter_frame_chunks(path), cfg, speed, period)))
        else:
            asyncio.run(_with_output(output, _replay_recording(
                core, records, speed, printer, comparison)))
    finally:
        printer.end_run()
        if recorder is not None:
            recorder.close()
        if mcap is not None:
            mcap.close()

    result.wall_s = time.perf_counter() - t0
    result.frames, result.coasts, result.triggers = core.frames, core.coasts, core.triggers
    result.decisions = printer.decisions
    result.recording_truncated_at = info.truncated_at
    if kind == "recording":
        result.compared, result.mismatches, result.first_mismatch = comparison.finish(
            cut=info.truncated_at is not None)
    warning = point_tlv_warning(core.parser.counters)
    if warning:
        result.warnings.append(warning)
    _print_summary(core, result, out)
    return result


#: Platforms whose profile the shipped configuration describes (the letter's AWR2944).
_CONFIGURED_PLATFORMS = (0x2944, 0x2943)


def capture_config(cfg: Config, found, period_s: float, period_given: bool,
                   radar_profile: str | None) -> tuple[Config, list[str]]:
    """The configuration to replay a raw capture with, and what to say about it.

    ``radar.frame_period_s`` becomes the capture's period; with the capture's ``.cfg``
    (``radar_profile``), the resolutions and point limits become its
    (:func:`~doa_daemon.radar_cli.profile_overrides`) and ``detection.max_range_m``
    no more than its range. The lines returned say what changed, and (``warning:``)
    where the profile cannot serve the avoidance (``radar_cli.avoidance_limits``).
    """
    from doa_daemon.capture import PLATFORMS
    from doa_daemon.radar_cli import avoidance_limits, load_profile, profile_overrides

    notes = []
    data = tomllib.loads(to_toml(cfg))
    applied: dict[str, float] = {}
    v_rad = max_range = None
    if radar_profile is not None:
        profile = load_profile(radar_profile)
        if not period_given and not math.isclose(period_s, profile.frame_period_s,
                                                 rel_tol=0.05):
            notes.append(f"warning: {radar_profile} has a frame period of "
                         f"{profile.frame_period_s * 1e3:g} ms, this capture's frames "
                         f"{period_s * 1e3:.1f} ms: is it this capture's .cfg?")
        v_rad, max_range = profile.max_radial_velocity_mps, profile.if_max_range_m
        for table, values in profile_overrides(profile).items():
            for key, value in values.items():
                applied[f"{table}.{key}"] = value
        applied["detection.max_range_m"] = min(cfg.detection.max_range_m, max_range)
    applied["radar.frame_period_s"] = period_s
    changed = []
    for dotted, value in applied.items():
        table, key = dotted.split(".")
        if data[table][key] != value:
            data[table][key] = value
            changed.append(f"{dotted} = {value:.4g}")
    cfg = config_from_mapping(data, radar_profile or "the capture's frame period")
    if changed:
        unchecked = (found.period is not None and not period_given
                     and not found.period.checked)
        notes.append("note: replayed with this capture's "
                     + ("frame period" if radar_profile is None else f"profile ({radar_profile})")
                     + ": " + ", ".join(changed)
                     + (f" ({found.period.clock}'s clock is TI's documented one, not yet "
                        "checked on a real capture: --frame-period overrides)"
                        if unchecked else " (--frame-period overrides)"))
    limits = avoidance_limits(cfg, period_s, v_rad, max_range)
    notes += [f"warning: this capture's profile cannot serve the avoidance: {problem}"
              for problem in limits.problems]
    if radar_profile is None:
        if found.platform is not None and found.platform not in _CONFIGURED_PLATFORMS:
            name = PLATFORMS.get(found.platform, f"0x{found.platform:X}")
            notes.append(f"note: a capture of an {name}; its maximum radial velocity and "
                         "range are not in the stream, and the configuration's resolutions "
                         "and point limits describe the letter's AWR2944 unless changed: "
                         "--radar-profile FILE.cfg (the radar's .cfg) replays it with its "
                         "own and checks them")
    return cfg, notes


def _prepend(first: list[Any], rest: Iterator[list[Any]]) -> Iterator[list[Any]]:
    yield first
    yield from rest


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
    for warning in result.warnings:
        print(f"warning: {warning}", file=out)
    if core.recorder is not None:
        print(f"recording written: {core.recorder.path}", file=out)
    m = core.mcap
    if m is not None:
        print(f"MCAP recording failed: {m.failed} ({m.path}: {m.steps} steps handed over)"
              if m.failed is not None else
              f"MCAP written: {m.path} ({m.steps} steps, {m.messages} messages)", file=out)
    print("\n" + core.stats.table(), file=out)
