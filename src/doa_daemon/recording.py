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
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import msgpack

from doa_daemon import __version__
from doa_daemon.errors import InputError

__all__ = ["FORMAT", "RECORD_FIELDS", "Recorder", "RecordingInfo", "is_recording",
           "read_recording"]

FORMAT = "doa-daemon-recording/1"
_MAX_RECORD_BYTES = 1 << 26  # the reader's largest record (64 MiB); bigger is malformed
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
        self.started_unix_s = time.time()
        self._write(["header", 0, FORMAT, __version__, config_toml, self.started_unix_s])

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

    def ego(self, t_ns: int, pos, vel, q, pos_valid_ns: int | None = None,
            att_valid_ns: int | None = None) -> None:
        record = ["ego", t_ns, [float(v) for v in pos], [float(v) for v in vel],
                  [float(v) for v in q]]
        if pos_valid_ns is not None and att_valid_ns is not None:
            record.append([int(pos_valid_ns), int(att_valid_ns)])
        self._write(record)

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


def _is_int(v: Any) -> bool:
    return type(v) is int  # noqa: E721 - bool is an int subclass, and is not a number here


def _is_number(v: Any) -> bool:
    return (type(v) is float and math.isfinite(v)) or _is_int(v)  # noqa: E721


def _vector(n: int) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        return isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)
    check.__doc__ = f"a list of {n} finite numbers"
    return check


def _int_list(v: Any) -> bool:
    """a list of integers"""
    return isinstance(v, list) and all(_is_int(x) for x in v)


def _track_rows(v: Any) -> bool:
    """a list of [track_id, x, y, z, vx, vy, vz] rows"""
    return isinstance(v, list) and all(
        isinstance(r, list) and len(r) >= 7 and _is_int(r[0])
        and all(_is_number(x) for x in r[1:7]) for r in v)


def _described(check: Callable[[Any], bool], what: str) -> Callable[[Any], bool]:
    check.__doc__ = what
    return check


_BYTES = _described(lambda v: isinstance(v, bytes), "bytes")
_STR = _described(lambda v: isinstance(v, str), "a string")
_BOOL = _described(lambda v: isinstance(v, bool), "true or false")
_INT = _described(_is_int, "an integer")
_NUMBER = _described(_is_number, "a finite number")
_T_NS_MAX = 1 << 63

#: The fields after [kind, t_ns] of every record kind the Recorder writes. A record may
#: carry more fields after these (a newer writer); a kind not listed is passed through.
RECORD_FIELDS: dict[str, tuple[tuple[str, Callable[[Any], bool]], ...]] = {
    "raw": (("data", _BYTES),),
    "ego": (("pos_ned_m", _vector(3)), ("vel_ned_mps", _vector(3)),
            ("q_ned_from_body", _vector(4))),
    "coast": (),
    "anchor": (),
    "decision": (("frame_number", _INT), ("accel_ned_mps2", _vector(3)), ("active", _BOOL),
                 ("triggered", _BOOL), ("d_t_m", _NUMBER), ("d_crit_m", _NUMBER),
                 ("fallback", _BOOL), ("obstacle_id", _INT)),
    "tracks": (("rows", _track_rows),),
    "latency": (("stage_ns", _described(_int_list, "a list of integers")),
                ("t_cm_ns", _INT)),
    "event": (("name", _STR), ("detail", _STR)),
}


def _record_problem(record: Any) -> str | None:
    """Why ``record`` is not a well-formed record (RECORD_FIELDS), or None."""
    if not isinstance(record, list) or len(record) < 2 or not isinstance(record[0], str):
        return "record is not [kind, t_ns, ...]"
    kind, t_ns = record[0], record[1]
    if not _is_int(t_ns) or not 0 <= t_ns < _T_NS_MAX:
        return f"{kind!r} record: t_ns is {t_ns!r}, not an integer in 0..2^63"
    fields = RECORD_FIELDS.get(kind)
    if fields is None:
        return None
    if len(record) < 2 + len(fields):
        names = ", ".join(name for name, _ in fields)
        return f"{kind!r} record has {len(record) - 2} of its {len(fields)} fields ({names})"
    for (name, check), value in zip(fields, record[2:], strict=False):
        if not check(value):
            shown = repr(value)
            return (f"{kind!r} record: {name} is {shown[:60]}{'...' if len(shown) > 60 else ''}"
                    f", not {check.__doc__}")
    return None


def read_recording(path: str | Path, info: RecordingInfo | None = None
                   ) -> Iterator[list[Any]]:
    """Yield the records after the header, one at a time; fill ``info`` from the header.

    The file is streamed (msgpack's Unpacker reads it in blocks), so memory does not
    grow with its size. Every record is checked against :data:`RECORD_FIELDS`: a bad
    header or a malformed record, even one that is valid msgpack (a field of the wrong
    type, a missing field, a non-finite number), raises :class:`InputError` naming the
    file, the byte offset and the record number. A file cut inside its last record ends
    the iteration and sets ``info.truncated_at``.
    """
    info = info if info is not None else RecordingInfo()
    source = str(path)
    try:
        f = open(path, "rb")  # noqa: SIM115
        size = os.fstat(f.fileno()).st_size
    except OSError as exc:
        raise InputError(source, f"cannot read: {exc.strerror or exc}") from None
    with f:
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=_MAX_RECORD_BYTES,
                                    strict_map_key=False)
        offset = 0
        try:
            header = unpacker.unpack()
        except msgpack.OutOfData:
            raise InputError(source, "empty or cut before its header", offset=0) from None
        except (ValueError, TypeError, msgpack.UnpackException) as exc:
            # TypeError: a map keyed by a list or a map (msgpack cannot hash it)
            raise InputError(source, f"not a recording ({exc})", offset=0) from None
        if (not isinstance(header, list) or len(header) < 6 or header[0] != "header"
                or header[2] != FORMAT):
            raise InputError(source, f"not a {FORMAT} file", offset=0)
        for index, name, check in ((3, "version", _STR), (4, "config_toml", _STR),
                                   (5, "started_unix_s", _NUMBER)):
            if not check(header[index]):
                raise InputError(source, f"header record: {name} is {header[index]!r:.60}, "
                                 f"not {check.__doc__}", offset=0)
        info.version, info.config_toml, info.started_unix_s = header[3], header[4], header[5]
        info.records = 1
        while True:
            offset = unpacker.tell()
            try:
                record = unpacker.unpack()
            except msgpack.OutOfData:
                if size > offset:
                    info.truncated_at = offset
                return
            except (ValueError, TypeError, msgpack.UnpackException) as exc:
                raise InputError(source, f"record {info.records}: malformed ({exc})",
                                 offset=offset) from None
            problem = _record_problem(record)
            if problem is not None:
                raise InputError(source, f"record {info.records}: {problem}", offset=offset)
            info.records += 1
            yield record
