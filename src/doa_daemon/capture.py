"""``doa-daemon inspect FILE``: what a capture of the radar's data port contains.

For someone debugging a radar: which dialect it speaks, the header's SDK version and
platform, how many frames are complete, points per frame, the TLV types seen, where
the frame counter jumps, and which bytes were skipped or frames dropped and why. When
nothing parses at all it says what usually causes that (the CLI port instead of the
data port, or the wrong baud rate).

    summary = summarise("session.bin")        # a JSON-ready dict
    doa-daemon inspect session.bin --json     # the same on stdout
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from doa_daemon.config import RadarConfig, load_config
from doa_daemon.errors import InputError

__all__ = ["add_parser", "format_summary", "run_inspect", "summarise"]

READ_CHUNK_BYTES = 65536   # file read size; the parser accepts any chunking

PLATFORMS = {0xA1443: "xWR14xx", 0xA1642: "xWR16xx", 0xA1843: "xWR18xx", 0xA6843: "xWR68xx",
             0xA6432: "xWRL6432", 0x2944: "AWR2944", 0x2943: "AWR2943"}
SDK_TLV_NAMES = {1: "detected points", 2: "range profile", 3: "noise profile",
                 4: "azimuth static heat map", 5: "range-Doppler heat map", 6: "stats",
                 7: "side info", 8: "azimuth-elevation heat map", 9: "temperature stats",
                 1020: "compressed points"}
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


def summarise(path: str | Path, dialect: str | None = None, *,
              chunk: int = READ_CHUNK_BYTES, config: str | Path | None = None) -> dict[str, Any]:
    """Parse the capture at ``path`` and describe it (a JSON-ready dict).

    ``dialect`` overrides the configuration's ``radar.dialect`` (``auto`` detects it).
    Raises :class:`InputError` naming the file when it cannot be read.
    """
    from doa_daemon.radar_tlv import HEADER_BYTES, MAGIC, StreamParser  # Numba: load late

    radar = load_config(config).radar
    path = Path(path)
    effective = radar.dialect if dialect is None else dialect
    parser = StreamParser(
        effective, max_points=radar.max_points,
        max_frame_bytes=radar.max_frame_bytes, max_tlvs=radar.max_tlvs,
        sdk1_velocity_resolution_mps=radar.sdk1_velocity_resolution_mps, slots=1)
    numbers: list[int] = []
    offsets: list[int] = []
    points: list[int] = []
    overflow_frames = 0
    first: dict[str, Any] | None = None
    with _open(path) as f:
        while block := f.read(chunk):
            for frame in parser.feed(block, arrival_ns=0):
                if first is None:
                    first = frame.header()
                numbers.append(frame.frame_number)
                offsets.append(frame.stream_offset)
                points.append(frame.n_points)
                overflow_frames += frame.points_overflow > 0
    parser.flush()
    c = parser.counters
    names = TLV_NAMES.get(c.dialect or "", SDK_TLV_NAMES)
    summary: dict[str, Any] = {
        "file": str(path),
        "bytes": c.bytes_in,
        "dialect": c.dialect,
        "dialect_detected": effective == "auto",
        "header_bytes": HEADER_BYTES.get(c.dialect) if c.dialect else None,
        "version": version_text(first["version"]) if first else None,
        "platform": platform_text(first["platform"]) if first else None,
        "magic_words": c.magic_words,
        "frames": c.frames,
        "dropped": c.dropped,
        "points_per_frame": ({"min": min(points), "median": statistics.median(points),
                              "max": max(points), "total": sum(points)} if points else None),
        "tlv_types": {str(t): {"count": n, "name": names.get(t, "unknown"),
                               "decoded": t not in c.tlvs_skipped}
                      for t, n in sorted(c.tlvs_seen.items())},
        "frame_numbers": {"first": numbers[0], "last": numbers[-1]} if numbers else None,
        "frame_number_gaps": _gaps(numbers, offsets),
        "bytes_framed": c.bytes_framed,
        "bytes_skipped": c.bytes_skipped,
        "checksum_failures": c.checksum_failures,
        "points_overflow": c.points_overflow,
        "frames_with_overflow": overflow_frames,
        "points_nonfinite": c.points_nonfinite,
        "hint": None,
    }
    if c.dialect is None and c.dialect_hint:
        summary["dialect_hint"] = c.dialect_hint
    if c.bytes_in == 0:
        summary["hint"] = "the file is empty"
    elif c.magic_words == 0:
        summary["hint"] = NO_MAGIC_HINT.format(magic=MAGIC.hex(" "), n=c.bytes_in)
    elif c.frames == 0:
        reasons = ", ".join(f"{k} {v}" for k, v in c.dropped.items())
        summary["hint"] = ALL_DROPPED_HINT.format(m=c.magic_words, reasons=reasons) + (
            CONFIGURED_DIALECT_HINT.format(d=effective) if effective != "auto" else "")
    return summary


def format_summary(s: dict[str, Any]) -> str:
    """The summary as lines a person reads while debugging a radar."""
    lines = [f"{s['file']}: {s['bytes']:,} bytes"]
    if s["dialect"]:
        how = "detected" if s["dialect_detected"] else "configured"
        lines.append(f"dialect: {s['dialect']} ({s['header_bytes']}-byte header, {how})")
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
                     f"max {ppf['max']} ({ppf['total']:,} in all)")
    if s["tlv_types"]:
        lines.append("TLV types: " + ", ".join(
            f"{t} {v['name']} x{v['count']:,}" + ("" if v["decoded"] else " (skipped)")
            for t, v in s["tlv_types"].items()))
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
    lines.append(f"bytes skipped: {s['bytes_skipped']:,} (outside complete frames)")
    lines.append(f"checksum failures: {s['checksum_failures']:,}")
    if s["points_overflow"]:
        lines.append(f"points overflow: {s['points_overflow']:,} points beyond "
                     f"radar.max_points in {s['frames_with_overflow']:,} frames")
    if s["points_nonfinite"]:
        lines.append(f"non-finite points dropped: {s['points_nonfinite']:,}")
    if s["hint"]:
        lines.append(f"hint: {s['hint']}")
    return "\n".join(lines) + "\n"


def run_inspect(args: argparse.Namespace) -> int:
    """The ``inspect`` command: print the summary (``--json``: as JSON)."""
    summary = summarise(args.file, args.dialect, config=args.config)
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        sys.stdout.write(format_summary(summary))
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``inspect FILE [--json] [--dialect D] [--config FILE]``."""
    p = subparsers.add_parser(
        "inspect", help="summarise a capture of the radar's data port",
        description="Parse a capture of the radar's data UART and summarise it: dialect, "
                    "frames, points per frame, TLV types, frame-number gaps, bytes "
                    "skipped and frames dropped by reason.")
    p.add_argument("file", metavar="FILE", help="raw bytes read from the data port")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    dialects = next(f.metadata["choices"] for f in dataclasses.fields(RadarConfig)
                    if f.name == "dialect")
    p.add_argument("--dialect", choices=dialects, default=None,
                   help="header dialect (default: radar.dialect of the configuration)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML configuration (default: the paper's values)")
    p.set_defaults(func=run_inspect)
    return p
