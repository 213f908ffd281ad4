"""A frame schedule written into a pty by its own process (see ``hil.RadarPty.play``).

``python -m doa_daemon.sim.pty_writer FD BAUD`` reads, from stdin, a count and then
``(t_s: f64, length: u32, bytes)`` per frame; writes each frame into file
descriptor FD (inherited) at t_s after it has read them all, paced at BAUD (8N1,
sleeping between 256-byte writes); and prints, per frame, the CLOCK_REALTIME ns
read just before the frame's final write. A process of its own has no GIL to
share: its timestamps are not delayed by the test's other threads.
"""

from __future__ import annotations

import os
import struct
import sys
import time

__all__ = ["encode_schedule", "write_frame"]

_HEADER = struct.Struct("<I")
_FRAME = struct.Struct("<dI")


def encode_schedule(frames: list[tuple[float, bytes]]) -> bytes:
    parts = [_HEADER.pack(len(frames))]
    for t_s, data in frames:
        parts += [_FRAME.pack(t_s, len(data)), data]
    return b"".join(parts)


def write_frame(fd: int, data: bytes, baud: int, chunk: int = 256) -> tuple[int, int]:
    """Write ``data`` at ``baud``; (realtime ns before the last write, bytes dropped)."""
    bytes_per_s = baud / 10.0
    t0 = time.monotonic()
    offset = dropped = t_last = 0
    while offset < len(data):
        piece = data[offset:offset + chunk]
        delay = t0 + (offset + len(piece)) / bytes_per_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t_last = time.time_ns()
        try:
            written = os.write(fd, piece)
        except BlockingIOError:          # nobody reads the pty: a UART overrun
            written = 0
        dropped += len(piece) - written
        offset += len(piece)
    return t_last, dropped


def _read_exact(stream, n: int) -> bytes:
    data = stream.read(n)
    if len(data) != n:
        raise SystemExit("pty_writer: the schedule was cut short")
    return data


def main(argv: list[str]) -> int:
    fd, baud = int(argv[0]), int(argv[1])
    stdin = sys.stdin.buffer
    (count,) = _HEADER.unpack(_read_exact(stdin, _HEADER.size))
    frames = []
    for _ in range(count):
        t_s, length = _FRAME.unpack(_read_exact(stdin, _FRAME.size))
        frames.append((t_s, _read_exact(stdin, length)))
    start = time.monotonic()
    out = []
    for t_s, data in frames:
        delay = start + t_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t_last, dropped = write_frame(fd, data, baud)
        out.append(f"{t_last} {dropped}")
    sys.stdout.write("\n".join(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
