"""``doa-daemon inspect FILE``: what a capture of the radar's data port contains.

For someone debugging a radar: which dialect it speaks, the header's SDK version and
platform, how many frames are complete, points per frame, the TLV types seen, where
the frame counter jumps, the frame period (derived from timeCpuCycles and the
platform's clock), the radar's own processing margins, CPU load and temperatures (the
stats and temperature TLVs), and which bytes were skipped or frames dropped and why.
``--frames`` adds a table of every frame (number, points, TLV types, period). When
nothing parses at all it says what usually causes that (the CLI port instead of the
data port, or the wrong baud rate). A ``--record`` recording is read as the data-port
bytes it holds, with their recorded arrival times.

    summary = summarise("session.bin")        # a JSON-ready dict
    doa-daemon inspect session.bin --json     # the same on stdout

Frame period from timeCpuCycles: the header's u32 counter of the CPU that built the
frame, so T_f = ((c_k+1 - c_k) mod 2**32) / f_clk over consecutive frame numbers, the
median of all such pairs. :data:`CPU_CLOCK_HZ` gives f_clk per platform; only the
IWR1843 value is checked against a real capture (20.0e6 cycles per 100 ms frame at
200 MHz), the others follow TI's demo sources and are marked as such in the output.
"""

from __future__ import annotations

import dataclasses
import statistics
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doa_daemon.config import RadarConfig, load_config
from doa_daemon.errors import InputError

__all__ = ["CPU_CLOCK_HZ", "FramePeriod", "capture_frame_period",
           "format_summary", "frame_period_from_cycles", "iter_capture_bytes",
           "summarise"]

READ_CHUNK_BYTES = 65536   # file read size; the parser accepts any chunking

PLATFORMS = {0xA1443: "xWR14xx", 0xA1642: "xWR16xx", 0xA1843: "xWR18xx", 0xA6843: "xWR68xx",
             0xA6432: "xWRL6432", 0x2944: "AWR2944", 0x2943: "AWR2943"}
SDK_TLV_NAMES = {1: "detected points", 2: "range profile", 3: "noise profile",
                 4: "azimuth static heat map", 5: "range-Doppler heat map", 6: "stats",
                 7: "side info", 8: "azimuth-elevation heat map", 9: "temperature stats",
                 301: "L-SDK point cloud", 302: "L-SDK range profile (major)",
                 303: "L-SDK range profile (minor)", 304: "L-SDK range-azimuth map (major)",
                 305: "L-SDK range-azimuth map (minor)", 306: "L-SDK stats",
                 307: "L-SDK presence", 308: "L-SDK target list", 309: "L-SDK target index",
                 1000: "spherical points", 1010: "target list", 1011: "target index",
                 1012: "target height", 1020: "compressed points", 1021: "presence"}
AREA_SCANNER_TLV_NAMES = {**SDK_TLV_NAMES, 8: "static points", 9: "static side info",
                          10: "target list", 11: "target index"}
PEOPLE_COUNTING_TLV_NAMES = {6: "point cloud", 7: "target list", 8: "target index",
                             9: "side info / classifier", 1020: "compressed points"}
TLV_NAMES = {"sdk1": SDK_TLV_NAMES, "sdk3": SDK_TLV_NAMES,
             "area_scanner_44": AREA_SCANNER_TLV_NAMES,
             "people_counting_48": PEOPLE_COUNTING_TLV_NAMES,
             "overhead_52": PEOPLE_COUNTING_TLV_NAMES}
NO_MAGIC_HINT = (
    "no magic word ({magic}) in {n:,} bytes: this is not a TI data-port "
    "stream. Check that it was read from the DATA port (not the CLI port) at the data "
    "baud rate (921600 for xWR18xx/68xx, 3125000 for AWR294x with MCU+ SDK >= 4.4, "
    "852272 before), not 115200, and that the radar was started (sensorStart).")
ALL_DROPPED_HINT = (
    "{m:,} magic word(s) but no valid frame (dropped: {reasons}): a TI stream in another "
    "dialect, or damaged on the wire (baud rate, UART wiring, a reset while sending).")
CONFIGURED_DIALECT_HINT = " The dialect was configured as {d}: try --dialect auto."
#: The same for a command whose dialect comes from the configuration only.
CONFIG_DIALECT_HINT = (" radar.dialect is {d}: set radar.dialect = \"auto\" to detect the "
                       "dialect from the stream.")
LIMITS_HINT = (
    "{n:,} frame(s) dropped for points beyond radar.max_point_range_m = {r:g} m or "
    "radar.max_point_speed_mps = {v:g} m/s: damage on the wire, or a radar profile that "
    "reaches further (raise them to its limits, see doa-daemon radar-profile).")


def version_text(version: int) -> str:
    """TI packs the SDK version as major.minor.bugfix.build, one byte each."""
    return ".".join(str((version >> shift) & 0xFF) for shift in (24, 16, 8, 0))


def platform_text(platform: int) -> str:
    name = PLATFORMS.get(platform)
    return f"0x{platform:X}" + (f" ({name})" if name else "")


def _open(path: Path) -> Any:
    if path.is_dir():
        raise InputError(str(path), "is a directory, expected a capture file")
    try:
        return path.open("rb")
    except FileNotFoundError:
        raise InputError(str(path), "no such file") from None
    except OSError as exc:
        raise InputError(str(path), f"cannot read: {exc.strerror or exc}") from None


def _gaps(numbers: list[int], offsets: list[int]) -> list[dict[str, int | str]]:
    """Where the frame counter does not advance by one between complete frames."""
    gaps: list[dict[str, int | str]] = []
    for i in range(1, len(numbers)):
        before, after = numbers[i - 1], numbers[i]
        if after == before + 1:
            continue
        gap: dict[str, int | str] = {"after": before, "next": after, "offset": offsets[i]}
        if after > before:
            gap["kind"] = "missing"
            gap["missing"] = after - before - 1
        else:
            gap["kind"] = "restart"
        gaps.append(gap)
    return gaps


#: CPU clock that counts a platform's timeCpuCycles [Hz], by (platform, SDK major or
#: None for any) -> (Hz, what, checked against a real capture)
CPU_CLOCK_HZ: dict[tuple[int, int | None], tuple[float, str, bool]] = {
    (0xA1443, None): (200e6, "xWR14xx R4F", False),
    (0xA1642, 1): (600e6, "xWR16xx C674x DSP (SDK 1.x/2.x: the DSS builds the header)", False),
    (0xA1642, 2): (600e6, "xWR16xx C674x DSP (SDK 1.x/2.x: the DSS builds the header)", False),
    (0xA1642, None): (200e6, "xWR16xx R4F", False),
    (0xA1843, None): (200e6, "xWR18xx R4F", True),
    (0xA6843, None): (200e6, "xWR68xx R4F", False),
    (0x2944, None): (300e6, "AWR294x R5F", False),
    (0x2943, None): (300e6, "AWR294x R5F", False),
}
_PERIOD_MIN_S, _PERIOD_MAX_S = 1e-3, 10.0   # a derived period outside this is not one
_PERIOD_PROBE_FRAMES = 64                     # frames read to derive a capture's period


@dataclass(frozen=True)
class FramePeriod:
    """A frame period derived from timeCpuCycles (module docstring)."""

    period_s: float
    clock_hz: float
    clock: str            # which CPU's counter
    checked: bool         # the clock is confirmed by a real capture
    pairs: int            # consecutive frame pairs it is the median of
    spread_s: float       # median absolute deviation of those pairs' periods

    def describe(self) -> str:
        """Where the period comes from (the clock's check is :attr:`checked`)."""
        return (f"from timeCpuCycles: {self.pairs} frame pairs, {self.clock} at "
                f"{self.clock_hz / 1e6:g} MHz")


def cpu_clock(platform: int, version: int) -> tuple[float, str, bool] | None:
    major = (version >> 24) & 0xFF
    return CPU_CLOCK_HZ.get((platform, major)) or CPU_CLOCK_HZ.get((platform, None))


def frame_period_from_cycles(frames: Iterable[tuple[int, int, int, int]]
                             ) -> FramePeriod | None:
    """The frame period from (frame_number, time_cpu_cycles, platform, version) rows.

    Uses pairs of consecutive frame numbers with non-zero cycle counts on a platform of
    known clock; None when there are none (L-SDK xWRL6432 frames carry 0) or the median
    is not a plausible frame period.
    """
    periods: list[float] = []
    clock = None
    prev: tuple[int, int, int, int] | None = None
    for row in frames:
        number, cycles, platform, version = row
        if (prev is not None and number == prev[0] + 1 and cycles > 0 and prev[1] > 0
                and platform == prev[2]):
            found = cpu_clock(platform, version)
            if found is not None:
                clock = found
                periods.append(((cycles - prev[1]) % (1 << 32)) / found[0])
        prev = row
    if not periods or clock is None:
        return None
    median = statistics.median(periods)
    if not _PERIOD_MIN_S <= median <= _PERIOD_MAX_S:
        return None
    spread = statistics.median(abs(p - median) for p in periods)
    return FramePeriod(median, clock[0], clock[1], clock[2], len(periods), spread)


def iter_capture_bytes(path: str | Path, chunk: int = READ_CHUNK_BYTES
                       ) -> Iterator[tuple[bytes, int | None]]:
    """(bytes, arrival_ns) of a raw capture (arrival None) or of a recording's raw
    records, streamed. Raises :class:`InputError` naming the file."""
    from doa_daemon.recording import is_recording, read_recording

    path = Path(path)
    if is_recording(path):
        for record in read_recording(path):
            if record[0] == "raw":
                yield record[2], record[1]
        return
    with _open(path) as f:
        while block := f.read(chunk):
            yield block, None


@dataclass(frozen=True)
class CaptureProbe:
    """The first frames of a capture: enough to replay it right, or to say why not."""

    frames: int                   # complete frames read (at most the probe's)
    period: FramePeriod | None    # from their timeCpuCycles
    platform: int | None          # the first frame's header
    version: int | None
    hint: str | None              # why nothing parses, when no frame did


def probe_capture(path: str | Path, radar: RadarConfig | None = None,
                  max_frames: int = _PERIOD_PROBE_FRAMES,
                  auto_hint: str = CONFIGURED_DIALECT_HINT) -> CaptureProbe:
    """Parse the first ``max_frames`` frames of a raw capture (the whole file when it has
    fewer): its frame period and platform, and the hint :func:`unparsed_hint` gives
    when not one frame parses."""
    from doa_daemon.radar_tlv import StreamParser

    radar = radar or RadarConfig()
    parser = StreamParser.from_config(radar)
    rows: list[tuple[int, int, int, int]] = []
    for block, _ in iter_capture_bytes(path):
        for frame in parser.feed(block, arrival_ns=0):
            rows.append((frame.frame_number, frame.time_cpu_cycles, frame.platform,
                         frame.version))
        if len(rows) >= max_frames:
            break
    else:
        rows += [(f.frame_number, f.time_cpu_cycles, f.platform, f.version)
                 for f in parser.flush()]
    hint = None if rows else unparsed_hint(parser.counters, radar.dialect, auto_hint)
    return CaptureProbe(len(rows), frame_period_from_cycles(rows),
                        rows[0][2] if rows else None, rows[0][3] if rows else None, hint)


def capture_frame_period(path: str | Path, radar: RadarConfig | None = None,
                         max_frames: int = _PERIOD_PROBE_FRAMES) -> FramePeriod | None:
    """Derive the frame period from the first ``max_frames`` frames of a raw capture."""
    return probe_capture(path, radar, max_frames).period


def unparsed_hint(c: Any, dialect: str, auto_hint: str = CONFIGURED_DIALECT_HINT
                  ) -> str | None:
    """Why a stream yielded no frame (parser counters ``c``, the ``dialect`` it was
    parsed as), in words that say what to check; None when it yielded frames.
    ``auto_hint`` says how to ask for dialect detection (``{d}``: the dialect)."""
    from doa_daemon.radar_tlv import MAGIC

    if c.frames:
        return None
    if c.bytes_in == 0:
        return "the file is empty"
    if c.magic_words == 0:
        return NO_MAGIC_HINT.format(magic=MAGIC.hex(" "), n=c.bytes_in)
    reasons = ", ".join(f"{k} {v}" for k, v in c.dropped.items()) or "none"
    return ALL_DROPPED_HINT.format(m=c.magic_words, reasons=reasons) + (
        auto_hint.format(d=dialect) if dialect != "auto" else "")


class _Spread:
    """min / median / max of a quantity over the frames that carried it."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = {}

    def add(self, fields: dict[str, Any], prefix: str = "") -> None:
        for key, value in fields.items():
            if isinstance(value, dict):
                self.add(value, f"{prefix}{key}.")
            elif isinstance(value, bool) or value is None:
                continue
            else:
                self.values.setdefault(prefix + key, []).append(float(value))

    def summary(self) -> dict[str, dict[str, float]]:
        return {k: {"min": min(v), "median": statistics.median(v), "max": max(v), "n": len(v)}
                for k, v in self.values.items()}


def summarise(path: str | Path, dialect: str | None = None, *,
              chunk: int = READ_CHUNK_BYTES, config: str | Path | None = None,
              frames_table: bool = False, radar_profile: str | None = None) -> dict[str, Any]:
    """Parse the capture (or recording) at ``path`` and describe it (a JSON-ready dict).

    ``dialect`` overrides the configuration's ``radar.dialect`` (``auto`` detects it).
    ``frames_table`` adds ``frames_table``, one row per frame. ``radar_profile`` (the
    radar's ``.cfg``) adds its maximum radial velocity and range to the frame period
    in ``avoidance``, the check of whether the profile serves the avoidance
    (:func:`doa_daemon.radar_cli.avoidance_limits`). Raises :class:`InputError`
    naming the file when it cannot be read.
    """
    from doa_daemon.radar_cli import avoidance_limits, load_profile
    from doa_daemon.radar_tlv import (HEADER_BYTES, StreamParser, decode_stats_tlv,
                                      point_tlv_warning, tlv_payloads)
    from doa_daemon.recording import is_recording

    cfg = load_config(config)
    radar = cfg.radar
    profile = load_profile(radar_profile) if radar_profile is not None else None
    path = Path(path)
    if path.is_dir():
        raise InputError(str(path), "is a directory, expected a capture file")
    if not path.exists():
        raise InputError(str(path), "no such file")
    effective = radar.dialect if dialect is None else dialect
    parser = StreamParser(
        effective, max_points=radar.max_points,
        max_frame_bytes=radar.max_frame_bytes, max_tlvs=radar.max_tlvs,
        sdk1_velocity_resolution_mps=radar.sdk1_velocity_resolution_mps, slots=1,
        max_point_range_m=radar.max_point_range_m,
        max_point_speed_mps=radar.max_point_speed_mps)
    recording = is_recording(path)
    numbers: list[int] = []
    offsets: list[int] = []
    points: list[int] = []
    cycles: list[tuple[int, int, int, int]] = []
    arrivals: list[int] = []
    table: list[dict[str, Any]] = []
    stats = _Spread()
    temperature = _Spread()
    overflow_frames = 0
    first: dict[str, Any] | None = None
    clock = None

    def take(frame: Any) -> None:
        nonlocal first, overflow_frames, clock
        if first is None:
            first = frame.header()
        numbers.append(frame.frame_number)
        offsets.append(frame.stream_offset)
        points.append(frame.n_points)
        cycles.append((frame.frame_number, frame.time_cpu_cycles, frame.platform,
                       frame.version))
        arrivals.append(frame.arrival_ns)
        overflow_frames += frame.points_overflow > 0
        raw = parser.frame_bytes(frame)
        types: list[int] = []
        for tlv_type, payload in tlv_payloads(raw, frame.dialect) if raw else ():
            types.append(tlv_type)
            decoded = decode_stats_tlv(tlv_type, payload, frame.dialect)
            if decoded is None:
                continue
            if tlv_type == 9:
                if decoded["report_valid"]:
                    temperature.add(decoded["temperatures_c"])
            else:
                stats.add(decoded)
        if frames_table:
            if clock is None:
                clock = cpu_clock(frame.platform, frame.version)
            row: dict[str, Any] = {"index": len(numbers) - 1,
                                   "frame_number": frame.frame_number,
                                   "offset": frame.stream_offset, "points": frame.n_points,
                                   "tlv_types": types, "period_ms": None}
            if len(cycles) > 1 and clock is not None:
                prev = cycles[-2]
                if frame.frame_number == prev[0] + 1 and prev[1] > 0 < frame.time_cpu_cycles:
                    row["period_ms"] = round(
                        ((frame.time_cpu_cycles - prev[1]) % (1 << 32)) / clock[0] * 1e3, 3)
            if recording and len(arrivals) > 1:
                row["arrival_gap_ms"] = round((arrivals[-1] - arrivals[-2]) / 1e6, 3)
            table.append(row)

    for block, arrival_ns in iter_capture_bytes(path, chunk):
        for frame in parser.feed(block, arrival_ns=0 if arrival_ns is None else arrival_ns):
            take(frame)
    for frame in parser.flush():
        take(frame)
    c = parser.counters
    names = TLV_NAMES.get(c.dialect or "", SDK_TLV_NAMES)
    period = frame_period_from_cycles(cycles)
    summary: dict[str, Any] = {
        "file": str(path),
        "kind": "recording" if recording else "capture",
        "bytes": c.bytes_in,
        "dialect": c.dialect,
        "dialect_detected": effective == "auto",
        "frames_by_dialect": c.frames_by_dialect,
        "header_bytes": HEADER_BYTES.get(c.dialect) if c.dialect else None,
        "version": version_text(first["version"]) if first else None,
        "platform": platform_text(first["platform"]) if first else None,
        "magic_words": c.magic_words,
        "frames": c.frames,
        "dropped": c.dropped,
        "points_per_frame": ({"min": min(points), "median": statistics.median(points),
                              "max": max(points), "total": sum(points)} if points else None),
        "frames_without_points": c.frames_without_points,
        "tlv_types": {str(t): {"count": n, "name": names.get(t, "unknown"),
                               "decoded": t not in c.tlvs_skipped}
                      for t, n in sorted(c.tlvs_seen.items())},
        "frame_numbers": {"first": numbers[0], "last": numbers[-1]} if numbers else None,
        "frame_number_gaps": _gaps(numbers, offsets),
        "frame_period": (None if period is None else {
            "ms": round(period.period_s * 1e3, 3), "spread_ms": round(period.spread_s * 1e3, 3),
            "pairs": period.pairs, "clock_mhz": period.clock_hz / 1e6, "clock": period.clock,
            "clock_checked": period.checked}),
        "arrival_period_ms": (round(statistics.median(
            b - a for a, b in zip(arrivals, arrivals[1:])) / 1e6, 3)
            if recording and len(arrivals) > 1 else None),
        "radar_stats": stats.summary() or None,
        "temperatures_c": temperature.summary() or None,
        "bytes_framed": c.bytes_framed,
        "bytes_skipped": c.bytes_skipped,
        "checksum_failures": c.checksum_failures,
        "points_overflow": c.points_overflow,
        "frames_with_overflow": overflow_frames,
        "points_nonfinite": c.points_nonfinite,
        "points_out_of_limits": c.points_out_of_limits,
        "warning": point_tlv_warning(c),
        "hint": None,
    }
    if period is not None or profile is not None:
        limits = avoidance_limits(
            cfg, period.period_s if period is not None else profile.frame_period_s,
            profile.max_radial_velocity_mps if profile else None,
            profile.if_max_range_m if profile else None)
        summary["avoidance"] = {"radar_profile": radar_profile,
                                **dataclasses.asdict(limits)}
    if frames_table:
        summary["frames_table"] = table
    if c.dialect is None and c.dialect_hint:
        summary["dialect_hint"] = c.dialect_hint
    summary["hint"] = unparsed_hint(c, effective)
    if summary["hint"] is None and c.points_out_of_limits:
        summary["hint"] = LIMITS_HINT.format(
            n=c.dropped.get("point_out_of_limits", 0), r=radar.max_point_range_m,
            v=radar.max_point_speed_mps)
    return summary


def _spread_text(values: dict[str, float], unit: str) -> str:
    if values["min"] == values["max"]:
        return f"{values['min']:g}{unit}"
    return f"{values['min']:g}..{values['max']:g}{unit} (median {values['median']:g})"


def format_summary(s: dict[str, Any]) -> str:
    """The summary as lines a person reads while debugging a radar."""
    lines = [f"{s['file']}: {s['bytes']:,} bytes" + (
        " of data-port bytes in a doa-daemon recording" if s.get("kind") == "recording"
        else "")]
    if s["dialect"]:
        how = "detected" if s["dialect_detected"] else "configured"
        lines.append(f"dialect: {s['dialect']} ({s['header_bytes']}-byte header, {how})")
        if len(s.get("frames_by_dialect") or {}) > 1:
            lines.append("frames by dialect: " + ", ".join(
                f"{d} {n:,}" for d, n in s["frames_by_dialect"].items()))
    else:
        hint = s.get("dialect_hint")
        lines.append("dialect: not identified" + (
            f" (a rejected frame had a valid {hint} header checksum)" if hint else ""))
    if s["version"]:
        lines.append(f"header: SDK version {s['version']}, platform {s['platform']}")
    dropped = sum(s["dropped"].values())
    lines.append(f"frames: {s['frames']:,} complete, {dropped:,} dropped "
                 f"(magic words found: {s['magic_words']:,})")
    if s["dropped"]:
        lines.append("dropped by reason: " + ", ".join(
            f"{reason} {n:,}" for reason, n in sorted(s["dropped"].items())))
    ppf = s["points_per_frame"]
    if ppf:
        lines.append(f"points per frame: min {ppf['min']}, median {ppf['median']:g}, "
                     f"max {ppf['max']} ({ppf['total']:,} in all; "
                     f"{s['frames_without_points']:,} frames without a point TLV)")
    if s["tlv_types"]:
        lines.append("TLV types: " + ", ".join(
            f"{t} {v['name']} x{v['count']:,}" + ("" if v["decoded"] else " (skipped)")
            for t, v in s["tlv_types"].items()))
    fp = s.get("frame_period")
    if fp:
        lines.append(f"frame period: {fp['ms']:g} ms from timeCpuCycles (spread "
                     f"{fp['spread_ms']:g} ms over {fp['pairs']:,} frame pairs; "
                     f"{fp['clock']} at {fp['clock_mhz']:g} MHz"
                     + ("" if fp["clock_checked"] else ", clock not checked on a real capture")
                     + ")")
    elif s["frames"]:
        lines.append("frame period: not in the stream (timeCpuCycles 0 or of an unknown "
                     "clock): replay uses --frame-period or radar.frame_period_s")
    if s.get("arrival_period_ms") is not None:
        lines.append(f"recorded arrival period: median {s['arrival_period_ms']:g} ms")
    fn = s["frame_numbers"]
    if fn:
        lines.append(f"frame numbers: {fn['first']} .. {fn['last']}, "
                     f"{len(s['frame_number_gaps'])} gap(s)")
    for gap in s["frame_number_gaps"]:
        if gap["kind"] == "missing":
            lines.append(f"  after {gap['after']}: next is {gap['next']} "
                         f"({gap['missing']} missing), at byte {gap['offset']:,}")
        else:
            lines.append(f"  after {gap['after']}: the counter restarts at {gap['next']} "
                         f"(radar reset?), at byte {gap['offset']:,}")
    rs = s.get("radar_stats")
    if rs:
        lines.append("radar stats: " + "; ".join(
            f"{k.replace('_', ' ')} {_spread_text(v, '')}" for k, v in rs.items()))
    tc = s.get("temperatures_c")
    if tc:
        lines.append("temperatures [deg C]: " + "; ".join(
            f"{k} {_spread_text(v, '')}" for k, v in tc.items()))
    lines.append(f"bytes skipped: {s['bytes_skipped']:,} (outside complete frames)")
    lines.append(f"checksum failures: {s['checksum_failures']:,}")
    if s["points_overflow"]:
        lines.append(f"points overflow: {s['points_overflow']:,} points beyond "
                     f"radar.max_points in {s['frames_with_overflow']:,} frames")
    if s["points_nonfinite"]:
        lines.append(f"non-finite points: {s['points_nonfinite']:,} (their frames dropped)")
    if s.get("points_out_of_limits"):
        lines.append(f"points out of limits: {s['points_out_of_limits']:,} (their frames "
                     "dropped)")
    av = s.get("avoidance")
    if av:
        lines += [f"warning: this capture's profile cannot serve the avoidance: {p}"
                  for p in av["problems"]]
        if av["served_speed_mps"] is not None:
            lines.append(f"avoidance: {av['radar_profile']} serves obstacles closing at up "
                         f"to {av['served_speed_mps']:.1f} m/s")
        else:
            lines.append("avoidance: the maximum radial velocity and range are not in the "
                         "stream: --radar-profile FILE.cfg (the radar's .cfg) checks them")
    if s.get("warning"):
        lines.append(f"warning: {s['warning']}")
    if s["hint"]:
        lines.append(f"hint: {s['hint']}")
    table = s.get("frames_table")
    if table is not None:
        lines.append("")
        lines.append(f"{'#':>6} {'frame':>8} {'offset':>10} {'points':>6} {'period ms':>9}"
                     + ("  gap ms" if s.get("kind") == "recording" else "") + "  TLV types")
        for row in table:
            period = "" if row["period_ms"] is None else f"{row['period_ms']:.3f}"
            gap = (f"  {row['arrival_gap_ms']:6.2f}" if "arrival_gap_ms" in row
                   else ("        " if s.get("kind") == "recording" else ""))
            lines.append(f"{row['index']:>6} {row['frame_number']:>8} {row['offset']:>10} "
                         f"{row['points']:>6} {period:>9}{gap}  "
                         + " ".join(str(t) for t in row["tlv_types"]))
    return "\n".join(lines) + "\n"


