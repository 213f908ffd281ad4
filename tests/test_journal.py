"""Journal entries over journald's native protocol, read back by a stand-in socket: the
simple and the binary-safe field forms, memfds for large entries, field names journald
accepts, and a socket that never blocks nor raises (stderr takes what it refuses)."""

from __future__ import annotations

import array
import fcntl
import io
import json
import os
import re
import socket
import struct
import tempfile
from pathlib import Path

import pytest
import structlog
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from doa_daemon.journal import (
    JournalWriter,
    connected_to_journal,
    encode_entry,
    field_name,
)
from doa_daemon.logs import configure_logging

#: journald's valid_user_field: A-Z, 0-9, _; not starting with _ or a digit; <= 64
VALID_FIELD = re.compile(r"[A-Z][A-Z0-9_]{0,63}")


def parse(datagram: bytes) -> list[tuple[str, bytes]]:
    """The native protocol's fields, decoded here independently of the module:
    NAME=value\\n, or NAME\\n + u64 little-endian length + value + \\n."""
    fields, i = [], 0
    while i < len(datagram):
        nl = datagram.index(b"\n", i)
        eq = datagram.find(b"=", i, nl)
        if eq >= 0:
            fields.append((datagram[i:eq].decode("ascii"), datagram[eq + 1:nl]))
            i = nl + 1
        else:
            (size,) = struct.unpack_from("<Q", datagram, nl + 1)
            start = nl + 9
            assert datagram[start + size:start + size + 1] == b"\n"
            fields.append((datagram[i:nl].decode("ascii"), datagram[start:start + size]))
            i = start + size + 1
    return fields


@pytest.fixture
def journal():
    """A unix datagram socket standing in for /run/systemd/journal/socket (in a short
    directory: a socket path has at most 107 bytes)."""
    directory = tempfile.mkdtemp(prefix="doa-j")
    path = os.path.join(directory, "socket")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5.0)
    yield sock, path
    sock.close()
    Path(path).unlink(missing_ok=True)
    os.rmdir(directory)


@pytest.fixture(autouse=True)
def _restore_structlog():
    yield
    factory = structlog.get_config().get("logger_factory")
    if hasattr(factory, "writer"):
        factory.writer.close()
    structlog.reset_defaults()


def _stderr_stream() -> str:
    info = os.fstat(2)
    return f"{info.st_dev}:{info.st_ino}"


def test_under_systemd_the_service_logs_native_journal_entries(journal, monkeypatch) -> None:
    sock, path = journal
    monkeypatch.setenv("JOURNAL_STREAM", _stderr_stream())
    assert configure_logging(stream=io.StringIO(), journal_socket=path) == "journal"
    log = structlog.get_logger("doa-daemon")
    log.warning("trigger", obstacle_id=3, d_t_m=4.2, accel_ned_mps2=[0.0, 15.0, 0.0],
                output="sent", hint="two\nlines", **{"9lives": 1, "_hidden": "x",
                                                    "priority": "high"})
    fields = parse(sock.recv(65536))
    got = dict(fields)
    assert got["MESSAGE"].startswith(b"trigger obstacle_id=3 d_t_m=4.2")
    assert got["PRIORITY"] == b"4" and got["SYSLOG_IDENTIFIER"] == b"doa-daemon"
    assert got["DOA_EVENT"] == b"trigger" and got["OBSTACLE_ID"] == b"3"
    assert got["D_T_M"] == b"4.2" and json.loads(got["ACCEL_NED_MPS2"]) == [0.0, 15.0, 0.0]
    assert got["OUTPUT"] == b"sent" and got["HINT"] == b"two\nlines"      # binary safe
    assert got["DOA_9LIVES"] == b"1" and got["HIDDEN"] == b"x"
    assert got["DOA_PRIORITY"] == b"high"            # no second PRIORITY
    assert all(VALID_FIELD.fullmatch(name) for name, _ in fields)
    assert [n for n, _ in fields].count("PRIORITY") == 1
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        log.exception("internal_error", site="service")
    got = dict(parse(sock.recv(65536)))
    assert got["PRIORITY"] == b"3" and got["SITE"] == b"service"
    assert b"RuntimeError: boom" in got["EXCEPTION"]
    assert got["MESSAGE"].startswith(b"internal_error site=service\nTraceback")
    log.info("ready", setpoint_rate_hz=200.0)
    log.debug("not_at_info")
    assert dict(parse(sock.recv(65536)))["PRIORITY"] == b"6"
    sock.settimeout(0.2)
    with pytest.raises(TimeoutError):
        sock.recv(65536)                              # debug is below the level


def test_journal_stream_must_match_the_stream(monkeypatch) -> None:
    """A JOURNAL_STREAM inherited by a redirected process does not match: JSON in a pipe."""
    dev, ino = _stderr_stream().split(":")
    for value in (f"{dev}:{int(ino) + 1}", "", "x:y", f"{dev}", f"{dev}:{ino}:0", "٣:٤"):
        monkeypatch.setenv("JOURNAL_STREAM", value)
        assert not connected_to_journal()
        assert configure_logging(stream=io.StringIO()) == "json"
    monkeypatch.setenv("JOURNAL_STREAM", f"{dev}:{ino}")
    assert connected_to_journal() and connected_to_journal(fds=(99999, 2))
    assert not connected_to_journal(fds=(99999,))
    monkeypatch.delenv("JOURNAL_STREAM")
    assert not connected_to_journal()


def test_an_entry_too_large_for_a_datagram_goes_as_a_sealed_memfd(journal) -> None:
    sock, path = journal
    writer = JournalWriter(path, sndbuf_bytes=4096)
    blob = "x" * 100_000 + "\nend"
    assert writer.write({"event": "big", "level": "info", "blob": blob})
    assert (writer.sent, writer.by_memfd, writer.fallbacks) == (1, 1, 0)
    payload, ancillary, _, _ = sock.recvmsg(16, socket.CMSG_SPACE(4))
    assert payload == b"" and len(ancillary) == 1
    level, kind, data = ancillary[0]
    assert (level, kind) == (socket.SOL_SOCKET, socket.SCM_RIGHTS)
    fd = array.array("i", data)[0]
    try:
        seals = fcntl.fcntl(fd, fcntl.F_GET_SEALS)
        assert seals & fcntl.F_SEAL_WRITE and seals & fcntl.F_SEAL_SHRINK
        content = os.pread(fd, os.fstat(fd).st_size, 0)
    finally:
        os.close(fd)
    got = dict(parse(content))
    assert got["BLOB"] == blob.encode() and got["DOA_EVENT"] == b"big"
    writer.close()


def test_a_full_journal_never_blocks_it_falls_back_to_stderr_counted(journal) -> None:
    sock, path = journal
    fallback = io.StringIO()
    writer = JournalWriter(path, fallback=fallback)
    for i in range(100_000):                       # nobody reads: the queue fills
        if not writer.write({"event": "tick", "level": "info", "i": i}):
            break
    assert writer.fallbacks == 1 and writer.sent == i and writer.lost == 0
    first, line = fallback.getvalue().splitlines()
    assert json.loads(first)["event"] == "journal_unavailable"
    assert json.loads(line) == {"event": "tick", "level": "info", "i": i}
    assert sock.recv(65536)                        # journald reads again: entries go there
    assert writer.write({"event": "tick", "level": "info", "i": -1})
    writer.close()


def test_no_journal_socket_costs_a_stderr_line_never_an_exception(tmp_path, capsys) -> None:
    writer = JournalWriter(str(tmp_path / "absent"))
    assert not writer.write({"event": "ready", "level": "info", "n": object()})
    assert not writer.write({"event": "ready", "level": "info"})
    assert writer.fallbacks == 2 and "absent" in writer.last_error
    lines = capsys.readouterr().err.splitlines()
    assert [json.loads(x)["event"] for x in lines] == ["journal_unavailable", "ready", "ready"]

    class Closed(io.StringIO):
        def write(self, _text):
            raise ValueError("I/O operation on closed file")

    dead = JournalWriter(str(tmp_path / "absent"), fallback=Closed())
    assert not dead.write({"event": "ready", "level": "info"}) and dead.lost == 1


@settings(max_examples=300, deadline=None)
@given(key=st.text(max_size=80))
def test_every_key_becomes_a_field_name_journald_accepts(key) -> None:
    assert VALID_FIELD.fullmatch(field_name(key))


def test_field_names_read_as_the_keys() -> None:
    assert field_name("obstacle_id") == "OBSTACLE_ID"
    assert field_name("accel-ned.mps2") == "ACCEL_NED_MPS2"
    assert field_name("__private") == "PRIVATE" and field_name("2nd") == "DOA_2ND"
    assert field_name("message") == "DOA_MESSAGE" and field_name("") == "DOA_FIELD"
    assert len(field_name("k" * 200)) == 64


_VALUES = st.one_of(st.text(), st.integers(), st.floats(allow_nan=False), st.booleans(),
                    st.none(), st.lists(st.integers(), max_size=3))


@settings(max_examples=300, deadline=None)
@given(event=st.text(min_size=1, max_size=20),
       fields=st.dictionaries(st.from_regex(r"[a-z][a-z0-9_]{0,20}", fullmatch=True),
                              _VALUES, max_size=6))
def test_any_event_encodes_to_fields_that_parse_back(event, fields) -> None:
    fields = {k: v for k, v in fields.items()
              if k not in ("event", "level", "timestamp", "exception")}
    assume(len({field_name(k) for k in fields}) == len(fields))    # no two on one name
    got = parse(encode_entry({"event": event, "level": "warning", **fields}))
    names = [n for n, _ in got]
    assert names[:4] == ["MESSAGE", "PRIORITY", "SYSLOG_IDENTIFIER", "DOA_EVENT"]
    values = dict(got)
    assert values["DOA_EVENT"] == event.encode("utf-8", "replace")
    for key, value in fields.items():
        text = value if isinstance(value, str) else json.dumps(value)
        assert values[field_name(key)] == text.encode("utf-8", "replace")
