"""Recording a run, and reading it back: a msgpack stream of typed records.

A recording holds everything needed to reproduce a run: the raw data-port bytes
with their arrival times, every ego-state sample, the tracker's coasting steps
during radar silence, and, for comparison, what the run decided (tracks,
trigger decisions, commands, latencies). Inputs are replayed in file order, which
is the order the event loop saw them in, so the pipeline (deterministic: kernels
read no clock) reproduces the same commands bit for bit.

File layout: one msgpack array per record, ``[kind, t_ns, ...]``; the first is
``["header", 0, FORMAT, version, config_toml, started_unix_s]``. Floats are
float64. A recording cut short (the daemon was killed) ends at the last complete
record; the reader reports the cut, never raises on it.

    with Recorder(path, config_toml) as rec:
        rec.raw(t_ns, data); rec.ego(t_ns, ego); rec.decision(...)
    for record in read_recording(path): ...
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import msgpack

from doa_daemon import __version__
from doa_daemon.errors import InputError

__all__ = ["FORMAT", "Recorder", "RecordingInfo", "is_recording", "read_recording"]

FORMAT = "doa-daemon-recording/1"
_HEADER_KIND = msgpack.packb("header")  # b"\xa6header", after the fixarray marker


class Recorder:
    """Appends records to ``path``; buffered, one msgpack array per record.

    Recording is optional: it must never take the flight path down. Opening the
    file can raise ``OSError`` (the caller decides: the service logs it and runs
    without a recording); after that nothing raises. The first failed write (a
    full disk, ENOSPC; a file size limit, EFBIG; an I/O error) closes the file,
    disables the recorder and is reported once through ``on_error(reason)``;
    every record offered after that is counted in :attr:`records_dropped`. The
    file then ends at its last complete record (the reader reports the cut).
    """

    def __init__(self, path: str | Path, config_toml: str,
                 on_error: Callable[[str], None] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "wb", buffering=1 << 16)  # noqa: SIM115
        self._packer = msgpack.Packer(use_bin_type=True)
        self.records = 0
        self.records_dropped = 0
        self.failed: str | None = None   # the reason recording stopped, once it did
        self.on_error = on_error
        self._write(["header", 0, FORMAT, __version__, config_toml, time.time()])

    def _write(self, record: list[Any]) -> None:
        if self.failed is not None:
            self.records_dropped += 1
            return
        try:
            self._file.write(self._packer.pack(record))
        except (OSError, ValueError) as exc:  # ValueError: a closed file
            self._fail(exc)
            self.records_dropped += 1
            return
        self.records += 1

    def _fail(self, exc: BaseException) -> None:
        reason = (f"{exc.strerror} (errno {exc.errno})" if isinstance(exc, OSError)
                  and exc.strerror else str(exc) or type(exc).__name__)
        self.failed = reason
        # BufferedWriter.close() closes the descriptor even when its flush fails
        with contextlib.suppress(OSError, ValueError):
            self._file.close()
        if self.on_error is not None:
            self.on_error(reason)

    def raw(self, t_ns: int, data: bytes) -> None:
        self._write(["raw", t_ns, data])

    def ego(self, t_ns: int, pos, vel, q) -> None:
        self._write(["ego", t_ns, [float(v) for v in pos], [float(v) for v in vel],
                     [float(v) for v in q]])

    def coast(self, t_ns: int) -> None:
        self._write(["coast", t_ns])

    def anchor(self, t_ns: int) -> None:
        """The nominal path was anchored at the ego state current at ``t_ns``."""
        self._write(["anchor", t_ns])

    def decision(self, t_ns: int, frame_number: int, accel, active: bool, triggered: bool,
                 d_t_m: float, d_crit_m: float, fallback: bool, obstacle_id: int) -> None:
        self._write(["decision", t_ns, frame_number, [float(v) for v in accel], bool(active),
                     bool(triggered), float(d_t_m), float(d_crit_m), bool(fallback),
                     int(obstacle_id)])

    def tracks(self, t_ns: int, rows: list[list[float]]) -> None:
        self._write(["tracks", t_ns, rows])

    def latency(self, t_ns: int, stage_ns: list[int], t_cm_ns: int) -> None:
        self._write(["latency", t_ns, stage_ns, t_cm_ns])

    def event(self, t_ns: int, name: str, detail: str = "") -> None:
        self._write(["event", t_ns, name, detail])

    def flush(self) -> None:
        if self.failed is None:
            try:
                self._file.flush()
            except (OSError, ValueError) as exc:
                self._fail(exc)

    def close(self) -> None:
        """Flush and close; never raises (a failure is reported like a write's)."""
        if self.failed is None and not self._file.closed:
            try:
                self._file.close()
            except (OSError, ValueError) as exc:
                self._fail(exc)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class RecordingInfo:
    """What the header says, and how the file ended."""

    version: str = ""
    config_toml: str = ""
    started_unix_s: float = 0.0
    records: int = 0
    truncated_at: int | None = None  # byte offset of an incomplete last record


def is_recording(path: str | Path) -> bool:
    """True when ``path`` starts like a doa-daemon recording (not raw TLV bytes)."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError:
        return False
    return len(head) > 8 and head[0] & 0xF0 == 0x90 and head[1:8] == _HEADER_KIND


def read_recording(path: str | Path, info: RecordingInfo | None = None
                   ) -> Iterator[list[Any]]:
    """Yield the records after the header; fill ``info`` from the header.

    A bad header or a malformed record raises :class:`InputError` naming the file
    and the byte offset; a file cut inside its last record ends the iteration and
    sets ``info.truncated_at``.
    """
    info = info if info is not None else RecordingInfo()
    source = str(path)
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise InputError(source, f"cannot read: {exc.strerror or exc}") from None
    with f:
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=1 << 26)
        offset = 0
        try:
            header = unpacker.unpack()
        except msgpack.OutOfData:
            raise InputError(source, "empty or cut before its header", offset=0) from None
        except (ValueError, msgpack.UnpackException) as exc:
            raise InputError(source, f"not a recording ({exc})", offset=0) from None
        if (not isinstance(header, list) or len(header) < 6 or header[0] != "header"
                or header[2] != FORMAT):
            raise InputError(source, f"not a {FORMAT} file", offset=0)
        info.version, info.config_toml, info.started_unix_s = header[3], header[4], header[5]
        info.records = 1
        while True:
            offset = unpacker.tell()
            try:
                record = unpacker.unpack()
            except msgpack.OutOfData:
                if Path(path).stat().st_size > offset:
                    info.truncated_at = offset
                return
            except (ValueError, msgpack.UnpackException) as exc:
                raise InputError(source, f"malformed record ({exc})", offset=offset) from None
            if not isinstance(record, list) or len(record) < 2 or not isinstance(record[0], str):
                raise InputError(source, "record is not [kind, t_ns, ...]", offset=offset)
            info.records += 1
            yield record
