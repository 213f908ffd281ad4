"""Log entries to systemd's journal over its native protocol, with structured fields.

Under systemd the service's log lines become journal entries whose fields can be
queried (``journalctl -u doa-daemon DOA_EVENT=trigger``, ``OBSTACLE_ID=3``,
``-p warning``) instead of JSON text in MESSAGE. The protocol is systemd's
"Native Journal Protocol" (docs/JOURNAL_NATIVE_PROTOCOL.md in systemd), written here
without libsystemd or python-systemd:

- one datagram per entry to the ``AF_UNIX``/``SOCK_DGRAM`` socket
  ``/run/systemd/journal/socket``; each field ``NAME=value\\n``, or, when the value
  holds a newline, ``NAME\\n`` + its length as a little-endian 64-bit integer +
  the value + ``\\n`` (binary safe);
- an entry too large for a datagram (``EMSGSIZE``) goes as an empty datagram
  carrying a sealed memfd with the same bytes (``SCM_RIGHTS``), as sd_journal_send
  does; nothing is truncated;
- field names are what journald accepts (``valid_user_field`` in journald): A-Z,
  0-9 and _, not starting with _ or a digit, at most 64 characters
  (:func:`field_name`).

Every entry carries ``MESSAGE`` (the event and its key=value pairs, readable in
``journalctl``), ``PRIORITY`` (the syslog level: error 3, warning 4, info 6, debug
7), ``SYSLOG_IDENTIFIER=doa-daemon``, ``DOA_EVENT`` (the structlog event) and each
other key as an upper-case field. The socket never blocks the daemon: it is
non-blocking, and an entry it does not take at once (journald busy, restarting,
absent) is written to stderr as a JSON line instead (the unit's stderr is the
journal's stream transport), counted in :attr:`JournalWriter.fallbacks`, the first
time with a line saying why. Nothing here raises into the caller.

:func:`connected_to_journal` is systemd's test for "stderr goes to the journal":
``$JOURNAL_STREAM`` holds ``DEVICE:INODE`` of that stream (systemd.exec(5)).
"""

from __future__ import annotations

import array
import errno
import fcntl
import json
import os
import socket
import struct
import sys
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["JOURNAL_SOCKET", "PRIORITIES", "SYSLOG_IDENTIFIER", "JournalLogger",
           "JournalLoggerFactory", "JournalWriter", "connected_to_journal", "encode_entry",
           "encode_field", "field_name", "pass_event_dict"]

JOURNAL_SOCKET = "/run/systemd/journal/socket"
SYSLOG_IDENTIFIER = "doa-daemon"
#: structlog level -> syslog priority (syslog(3): LOG_CRIT 2 ... LOG_DEBUG 7)
PRIORITIES = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "warn": 4,
              "info": 6, "debug": 7}
DEFAULT_PRIORITY = 6
#: the send buffer asked for, as libsystemd's journal client (SNDBUF_SIZE, 8 MiB):
#: the kernel caps it at net.core.wmem_max, and a burst of entries then waits in it
SNDBUF_BYTES = 8 * 1024 * 1024
MAX_FIELD_NAME_CHARS = 64
#: the event dict's keys that are not fields of their own
_NOT_FIELDS = ("event", "level", "timestamp", "exception")
#: fields this module writes itself; a key that would land on one gets a DOA_ prefix
_OWN_FIELDS = frozenset(("MESSAGE", "PRIORITY", "SYSLOG_IDENTIFIER", "DOA_EVENT",
                         "MESSAGE_ID", "CODE_FILE", "CODE_LINE", "CODE_FUNC", "ERRNO",
                         "SYSLOG_FACILITY", "SYSLOG_PID", "SYSLOG_TIMESTAMP",
                         "DOCUMENTATION", "TID", "EXCEPTION"))
_SEALS = (getattr(fcntl, "F_SEAL_SHRINK", 2) | getattr(fcntl, "F_SEAL_GROW", 4)
          | getattr(fcntl, "F_SEAL_WRITE", 8) | getattr(fcntl, "F_SEAL_SEAL", 1))


def connected_to_journal(fds: Iterable[int] = (2,),
                         environ: Mapping[str, str] | None = None) -> bool:
    """Whether one of ``fds`` (stderr by default) is the journal stream systemd gave
    this process: ``$JOURNAL_STREAM`` is ``DEVICE:INODE`` in decimal and matches that
    descriptor's fstat. A redirected stream (a pipe, a file) does not match."""
    value = (os.environ if environ is None else environ).get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep or not (dev.isascii() and dev.isdigit() and ino.isascii() and ino.isdigit()):
        return False
    for fd in fds:
        try:
            info = os.fstat(fd)
        except (OSError, ValueError):
            continue
        if info.st_dev == int(dev) and info.st_ino == int(ino):
            return True
    return False


def field_name(key: str) -> str:
    """``key`` as a journal field name: upper case, any other character than A-Z, 0-9,
    _ made _, leading _ dropped, DOA_ before a leading digit or a name this module
    writes itself, at most 64 characters, DOA_FIELD for nothing left ("obstacle_id" ->
    "OBSTACLE_ID")."""
    name = "".join(c if ("A" <= c <= "Z" or "0" <= c <= "9" or c == "_") else "_"
                   for c in str(key).upper()).lstrip("_")
    if not name:
        return "DOA_FIELD"
    if name[0].isdigit() or name in _OWN_FIELDS:
        name = "DOA_" + name
    return name[:MAX_FIELD_NAME_CHARS]


def encode_field(name: str, value: bytes) -> bytes:
    """One field: ``NAME=value\\n``, or the binary-safe form when ``value`` holds a
    newline (``NAME\\n``, 64-bit little-endian length, value, ``\\n``)."""
    key = name.encode("ascii")
    if b"\n" in value:
        return key + b"\n" + struct.pack("<Q", len(value)) + value + b"\n"
    return key + b"=" + value + b"\n"


def _text(value: Any) -> str:
    if isinstance(value, str):
        return value
    try:
        return json.dumps(value, default=str)
    except ValueError:         # a circular structure
        return repr(value)


def _readable(value: Any) -> str:
    text = _text(value)
    if isinstance(value, str) and (not text or any(c in text for c in ' ="\n')):
        return json.dumps(text)
    return text


def encode_entry(event: Mapping[str, Any]) -> bytes:
    """The datagram of one structlog event dict (after ``add_log_level`` and
    ``format_exc_info``)."""
    name = _text(event.get("event", ""))
    extra = [(k, v) for k, v in event.items() if k not in _NOT_FIELDS]
    message = " ".join([name] + [f"{k}={_readable(v)}" for k, v in extra])
    exception = event.get("exception")
    if exception:
        message += "\n" + _text(exception)
    priority = PRIORITIES.get(str(event.get("level", "")), DEFAULT_PRIORITY)
    parts = [encode_field("MESSAGE", message.encode("utf-8", "replace")),
             encode_field("PRIORITY", str(priority).encode()),
             encode_field("SYSLOG_IDENTIFIER", SYSLOG_IDENTIFIER.encode()),
             encode_field("DOA_EVENT", name.encode("utf-8", "replace"))]
    for key, value in extra:
        data = value if isinstance(value, bytes) else _text(value).encode("utf-8", "replace")
        parts.append(encode_field(field_name(key), data))
    if exception:
        parts.append(encode_field("EXCEPTION", _text(exception).encode("utf-8", "replace")))
    return b"".join(parts)


class JournalWriter:
    """Sends entries to the journal socket without ever blocking or raising.

    ``path`` is the socket (tests give a stand-in's), ``sndbuf_bytes`` the send buffer
    asked for (its size bounds a datagram; a test's small one makes memfds). ``sent`` counts entries the
    socket took (``by_memfd`` of them as a memfd), ``fallbacks`` those written to
    ``fallback`` (stderr when None) instead, ``lost`` those neither took.
    """

    def __init__(self, path: str = JOURNAL_SOCKET, fallback=None,
                 sndbuf_bytes: int = SNDBUF_BYTES) -> None:
        self.path = path
        self._fallback = fallback
        self.sent = self.by_memfd = self.fallbacks = self.lost = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        try:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.setblocking(False)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, sndbuf_bytes)
            except OSError:
                pass                      # the default buffer still works
            self._sock = sock
        except OSError as exc:
            self.last_error = f"cannot make a unix socket: {exc.strerror or exc}"

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def write(self, event: Mapping[str, Any]) -> bool:
        """One entry to the journal, or (False) to the fallback stream."""
        try:
            datagram = encode_entry(event)
        except Exception as exc:  # noqa: BLE001 - a value whose str() raises
            return self._fall_back(event, f"cannot encode the entry: {exc!r}")
        if self._sock is None:
            return self._fall_back(event, self.last_error)
        try:
            self._sock.sendto(datagram, self.path)
        except OSError as exc:
            if exc.errno != errno.EMSGSIZE:
                return self._fall_back(event, f"{self.path}: {exc.strerror or exc}")
            reason = self._send_memfd(datagram)
            if reason:
                return self._fall_back(event, reason)
            self.by_memfd += 1
        self.sent += 1
        return True

    def _send_memfd(self, datagram: bytes) -> str:
        """An entry too large for a datagram, as a sealed memfd; "" when sent."""
        try:
            fd = os.memfd_create("doa-daemon-journal", os.MFD_CLOEXEC | os.MFD_ALLOW_SEALING)
        except (OSError, AttributeError) as exc:
            return f"entry of {len(datagram)} B too large, and no memfd: {exc}"
        try:
            view = memoryview(datagram)
            while view:
                view = view[os.write(fd, view):]
            fcntl.fcntl(fd, fcntl.F_ADD_SEALS, _SEALS)
            self._sock.sendmsg([], [(socket.SOL_SOCKET, socket.SCM_RIGHTS,
                                     array.array("i", [fd]))], 0, self.path)
        except OSError as exc:
            return f"{self.path}: memfd of {len(datagram)} B: {exc.strerror or exc}"
        finally:
            os.close(fd)
        return ""

    def _fall_back(self, event: Mapping[str, Any], reason: str) -> bool:
        stream = self._fallback if self._fallback is not None else sys.stderr
        try:
            if not self.fallbacks:
                stream.write(json.dumps({"event": "journal_unavailable", "level": "warning",
                                         "reason": reason, "fallback": "stderr"}) + "\n")
            stream.write(json.dumps(dict(event), default=str) + "\n")
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed or full stderr: nowhere left to say it
            self.lost += 1
        self.fallbacks += 1
        self.last_error = reason
        return False


class JournalLogger:
    """The structlog logger of the journal: every level method writes one entry."""

    def __init__(self, writer: JournalWriter) -> None:
        self.writer = writer

    def msg(self, event: Mapping[str, Any]) -> None:
        self.writer.write(event)

    debug = info = warn = warning = err = error = critical = exception = fatal = log = msg
    failure = msg


class JournalLoggerFactory:
    """structlog's ``logger_factory``: every logger shares one :class:`JournalWriter`."""

    def __init__(self, writer: JournalWriter) -> None:
        self.writer = writer

    def __call__(self, *args: Any) -> JournalLogger:
        return JournalLogger(self.writer)


def pass_event_dict(_logger, _name, event: dict) -> tuple:
    """The last processor: hands the event dict itself to :class:`JournalLogger`."""
    return (event,), {}
