"""Parse throughput and per-frame latency of the data-port parser, against TI's parser.

Inputs are the real captures (``../shared/captures`` or ``--captures DIR``). The
peer is TI's own Python parser (``parseStandardFrame`` of the Industrial Visualizer /
radar toolbox), driven the way TI's ``readAndParseUartDoubleCOMPort`` drives it from a
serial port (here an in-memory one): read byte by byte until the magic word, read the
version and ``totalPacketLen``, read that many bytes on trust, parse. Both parsers then
get one read per frame; ours is also timed on fixed 64 B and 4 KiB reads. We do not
ship TI's code: pass ``--peer-path DIR`` with a copy of its ``parseFrame.py``,
``parseTLVs.py`` and ``gui_common.py``.

Budget (brief): a 3.125 Mbaud link carries 312,500 B/s (10 bits per byte), so the
parser must sustain >= 6.25 MB/s to stay under 5 % of one core.

    python -m benchmarks.bench_radar_tlv [--quick] [--peer-path DIR] [--captures DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks._harness import time_call, write_result
from doa_daemon.radar_tlv import MAGIC, StreamParser

UART_BAUD = 3_125_000            # AWR294x data port, MCU+ SDK >= 4.4
UART_BITS_PER_BYTE = 10          # 8N1: start + 8 data + stop
FRAME_RATE_HZ = 100.0            # paper IV-A
CORE_BUDGET = 0.05               # the brief: under 5 % of one core
READ_CHUNKS = (64, 4096)         # small low-latency reads, and large buffered ones
LATENCY_TAIL_BYTES = 256         # bytes in the read that completes a frame (~0.8 ms of UART)
CAPTURE_FILES = ("iwr1843-sdk3.5-oob/session-a.bin", "iwr1843-sdk3.5-oob/clean-15-frames.bin")
LOST_BYTE_EVERY = 9973           # damaged-stream test: one byte lost (UART overrun) per this many


def find_captures(given: str | None) -> Path | None:
    if given:
        return Path(given)
    if os.environ.get("DOA_CAPTURES_DIR"):
        return Path(os.environ["DOA_CAPTURES_DIR"])
    here = Path(__file__).resolve().parent
    return next((p / "shared" / "captures" for p in here.parents
                 if (p / "shared" / "captures").is_dir()), None)


def ours_parse_all(data: bytes, cuts: list[int]) -> Callable[[], int]:
    """Our parser fed ``data`` in reads ending at ``cuts``."""
    parser = StreamParser()
    reads = [data[a:b] for a, b in zip([0, *cuts[:-1]], cuts, strict=True)]

    def run() -> int:
        n = 0
        for chunk in reads:
            for _ in parser.feed(chunk, arrival_ns=0):
                n += 1
        return n
    return run


def fixed_cuts(size: int, chunk: int) -> list[int]:
    return [*range(chunk, size, chunk), size]


def frame_cuts(data: bytes) -> list[int]:
    """One read per frame: the reads end where our parser says each frame ends."""
    ends = [f.stream_offset + f.total_packet_len for f in StreamParser().feed(data, 0)]
    return [e for e in ends if e < len(data)] + [len(data)]


def load_peer(path: str | None) -> Callable[[bytes], dict[str, Any]] | None:
    if not path:
        return None
    sys.path.insert(0, str(Path(path).resolve()))
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            module = importlib.import_module("parseFrame")
    except ImportError as exc:
        print(f"peer: cannot import parseFrame from {path}: {exc}", file=sys.stderr)
        return None
    return module.parseStandardFrame


def ti_read_frame(port: io.BytesIO) -> bytes | None:
    """One frame read the way TI's readAndParseUartDoubleCOMPort reads it (None at EOF)."""
    index = 0
    frame = bytearray()
    byte = port.read(1)
    while True:
        if not byte:
            return None  # TI prints "read timed out" and keeps trying; we stop
        if byte[0] == MAGIC[index]:
            index += 1
            frame += byte
            if index == len(MAGIC):
                break
            byte = port.read(1)
        else:
            if index == 0:  # a mismatch is compared again against the first magic byte
                byte = port.read(1)
            index = 0
            frame = bytearray()
    head = port.read(8)  # version, totalPacketLen
    frame += head
    total = int.from_bytes(head[4:8], "little")
    frame += port.read(max(total - len(frame), 0))
    return bytes(frame)


def peer_parse_all(data: bytes, parse: Callable[[bytes], dict[str, Any]]
                   ) -> Callable[[], list[tuple[int, int, int]]]:
    """TI's reading loop over an in-memory port; (offset, frame number, points) kept."""
    def run() -> list[tuple[int, int, int]]:
        out = []
        port = io.BytesIO(data)
        with contextlib.redirect_stdout(io.StringIO()):  # TI prints its warnings
            while (frame := ti_read_frame(port)) is not None:
                start = port.tell() - len(frame)
                try:
                    result = parse(frame)
                except Exception:  # noqa: BLE001 - the peer's failure is a measured outcome
                    continue
                if result.get("error", 1) == 0:
                    out.append((start, result["frameNum"], result.get("numDetectedPoints", 0)))
        return out
    return run


def frame_latency_us(data: bytes, tail: int) -> list[float]:
    """Last byte in -> frame out: time the feed of the read that completes each frame."""
    spans = [(f.stream_offset, f.stream_offset + f.total_packet_len)
             for f in StreamParser().feed(data, arrival_ns=0)]
    parser = StreamParser()
    parser.warm_up()
    fed = 0
    samples = []
    for _, end in spans:
        cut = max(fed, end - tail)
        for _ in parser.feed(data[fed:cut], arrival_ns=0):
            pass
        t0 = time.perf_counter_ns()
        for _ in parser.feed(data[cut:end], arrival_ns=0):
            samples.append((time.perf_counter_ns() - t0) / 1e3)
        fed = end
    return samples


def peer_frame_us(data: bytes, parse: Callable[[bytes], dict[str, Any]],
                  spans: list[tuple[int, int]]) -> list[float]:
    samples = []
    with contextlib.redirect_stdout(io.StringIO()):
        for start, end in spans:
            frame = data[start:end]
            t0 = time.perf_counter_ns()
            parse(frame)
            samples.append((time.perf_counter_ns() - t0) / 1e3)
    return samples


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_radar_tlv",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a short run")
    ap.add_argument("--peer-path", metavar="DIR", default=None,
                    help="folder with TI's parseFrame.py, parseTLVs.py, gui_common.py")
    ap.add_argument("--captures", metavar="DIR", default=None,
                    help="the real captures (default: ../shared/captures)")
    args = ap.parse_args(argv)
    captures = find_captures(args.captures)
    if captures is None or not captures.is_dir():
        print("bench_radar_tlv: real captures not found (pass --captures DIR or set "
              "DOA_CAPTURES_DIR); nothing measured", file=sys.stderr)
        return
    repeats = 3 if args.quick else 15
    peer = load_peer(args.peer_path)
    link_bps = UART_BAUD / UART_BITS_PER_BYTE
    result: dict[str, Any] = {"uart_bytes_per_s": link_bps, "core_budget": CORE_BUDGET,
                              "required_mb_per_s": link_bps / CORE_BUDGET / 1e6,
                              "peer": "TI parseStandardFrame" if peer else None,
                              "captures": {}}
    rows = ["| capture | parser | reads | MB/s | frames/s | frames | core share at "
            "3.125 Mbaud | vs TI |", "|---|---|---|---|---|---|---|---|"]
    StreamParser().warm_up()
    for name in CAPTURE_FILES:
        data = (captures / name).read_bytes()
        short = Path(name).name
        entry: dict[str, Any] = {"bytes": len(data)}
        peer_mbps = None
        if peer:
            peer_run = peer_parse_all(data, peer)
            peer_out = peer_run()
            t = time_call(peer_run, repeats=max(2, repeats // 5), warmup=1)
            peer_mbps = len(data) / t["median_us"]
            entry["ti_one_read_per_frame"] = ti = {
                "mb_per_s": peer_mbps, "frames": len(peer_out), "median_us": t["median_us"],
                "frames_per_s": len(peer_out) / t["median_us"] * 1e6,
                "frames_matching_ours": _matching(peer_out, data)}
            rows.append(f"| {short} | TI | one per frame | {peer_mbps:,.2f} | "
                        f"{ti['frames_per_s']:,.0f} | {ti['frames']} "
                        f"({ti['frames_matching_ours']} right) | "
                        f"{100 * link_bps / (peer_mbps * 1e6):.2f} % | 1x |")
        for label, cuts in (("one per frame", frame_cuts(data)),
                            *((f"{c} B", fixed_cuts(len(data), c)) for c in READ_CHUNKS)):
            run = ours_parse_all(data, cuts)
            frames = run()
            t = time_call(run, repeats=repeats, warmup=2)
            mbps = len(data) / t["median_us"]
            key = "ours_" + label.replace(" ", "_")
            entry[key] = e = {
                "mb_per_s": mbps, "frames_per_s": frames / t["median_us"] * 1e6,
                "frames": frames, "reads": len(cuts), "median_us": t["median_us"],
                "p90_us": t["p90_us"], "core_share_at_link_rate": link_bps / (mbps * 1e6),
                "ratio_vs_ti": (mbps / peer_mbps
                                if peer_mbps and label == "one per frame" else None)}
            ratio = (f"{e['ratio_vs_ti']:,.0f}x faster |" if e["ratio_vs_ti"]
                     else "no peer |" if not peer_mbps else "- |")
            rows.append(f"| {short} | ours | {label} | {mbps:,.1f} | "
                        f"{e['frames_per_s']:,.0f} | {frames} | "
                        f"{100 * e['core_share_at_link_rate']:.3f} % | {ratio}")
        result["captures"][name] = entry
    data = (captures / CAPTURE_FILES[0]).read_bytes()
    lat = frame_latency_us(data, LATENCY_TAIL_BYTES)
    result["latency_us"] = {"tail_bytes": LATENCY_TAIL_BYTES, "frames": len(lat),
                            "median": statistics.median(lat), "p99": quantile(lat, 0.99),
                            "max": max(lat)}
    lines = ["\n".join(rows), "",
             f"Last byte in -> frame out (ours, session-a, the read completing each frame "
             f"holds {LATENCY_TAIL_BYTES} B): median {result['latency_us']['median']:.1f} us, "
             f"p99 {result['latency_us']['p99']:.1f} us, max {result['latency_us']['max']:.1f}"
             f" us over {len(lat)} frames; budget at 5 % of a 10 ms frame: 500 us."]
    if peer:
        spans = [(f.stream_offset, f.stream_offset + f.total_packet_len)
                 for f in StreamParser().feed(data, arrival_ns=0)]
        ti_lat = peer_frame_us(data, peer, spans)
        result["ti_parse_us"] = {"median": statistics.median(ti_lat),
                                 "p99": quantile(ti_lat, 0.99)}
        lines.append(f"TI parseStandardFrame on one whole frame: median "
                     f"{result['ti_parse_us']['median']:.0f} us, p99 "
                     f"{result['ti_parse_us']['p99']:.0f} us.")
    else:
        lines.append("Peer: not available. Pass --peer-path DIR with a copy of TI's "
                     "Industrial Visualizer parser (parseFrame.py, parseTLVs.py, "
                     "gui_common.py) to compare in the same run.")
    dmg = result["damaged_stream"] = damaged_stream(data, peer)
    lines.append(f"Damaged stream (session-a, one byte lost every {LOST_BYTE_EVERY:,} B, "
                 f"{dmg['bytes_lost']} lost, {dmg['frames_untouched']} of "
                 f"{dmg['frames_clean']} frames untouched): ours {dmg['ours_right']} right, "
                 f"{dmg['ours_wrong']} wrong" + (
                     f"; TI {dmg['ti_right']} right, {dmg['ti_wrong']} wrong." if peer
                     else "."))
    required = result["required_mb_per_s"]
    worst = min(e[k]["mb_per_s"] for e in result["captures"].values() for k in e
                if k.startswith("ours_"))
    result["meets_budget"] = worst >= required
    lines.append(f"Requirement: >= {required:.2f} MB/s sustained (5 % of one core at "
                 f"3.125 Mbaud); slowest measured {worst:,.1f} MB/s: "
                 + ("met." if result["meets_budget"] else "NOT MET."))
    write_result("bench_radar_tlv", result, "\n".join(lines))


def damaged_stream(data: bytes, peer: Callable[[bytes], dict[str, Any]] | None
                   ) -> dict[str, Any]:
    """Drop one byte every LOST_BYTE_EVERY bytes; count the frames each parser gets right.

    Right: the frame number and point count of a frame of the clean stream (a byte
    lost in a frame's padding leaves it right); every other frame returned is wrong.
    A parser that keeps its sync returns at least the untouched frames.
    """
    clean = [(f.stream_offset, f.stream_offset + f.total_packet_len, f.frame_number,
              f.n_points) for f in StreamParser().feed(data, 0)]
    cuts = list(range(LOST_BYTE_EVERY, len(data), LOST_BYTE_EVERY))
    damaged = b"".join(data[a + 1 if a else 0:b] for a, b in
                       zip([0, *cuts], [*cuts, len(data)], strict=True))
    untouched = sum(not any(a <= c < b for c in cuts) for a, b, _, _ in clean)
    intact = {(num, n) for _, _, num, n in clean}
    out: dict[str, Any] = {"bytes_lost": len(cuts), "frames_clean": len(clean),
                           "frames_untouched": untouched}
    ours = [(f.frame_number, f.n_points) for f in StreamParser().feed(damaged, 0)]
    out["ours_right"] = sum(k in intact for k in ours)
    out["ours_wrong"] = len(ours) - out["ours_right"]
    if peer:
        theirs = [(num, n) for _, num, n in peer_parse_all(damaged, peer)()]
        out["ti_right"] = sum(k in intact for k in theirs)
        out["ti_wrong"] = len(theirs) - out["ti_right"]
    return out


def _matching(peer_out: list[tuple[int, int, int]], data: bytes) -> int:
    """Peer frames that agree with ours at the same offset (number and point count)."""
    ours = {f.stream_offset: (f.frame_number, f.n_points)
            for f in StreamParser().feed(data, arrival_ns=0)}
    return sum(ours.get(off) == (num, n) for off, num, n in peer_out)


if __name__ == "__main__":
    main(sys.argv[1:])
