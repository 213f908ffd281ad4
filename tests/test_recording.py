"""Recording format: round trip, cut files, malformed files named with offsets."""

from __future__ import annotations

import msgpack
import pytest

from doa_daemon.errors import InputError
from doa_daemon.recording import Recorder, RecordingInfo, is_recording, read_recording


def _write(path) -> None:
    with Recorder(path, "[radar]\n") as rec:
        rec.raw(10, b"\x02\x01\x04\x03")
        rec.ego(11, (1.0, 2.0, 3.0), (0.0, 0.1, 0.0), (1.0, 0.0, 0.0, 0.0))
        rec.coast(12)
        rec.decision(13, 7, (0.1, 0.2, 0.3), True, False, 3.0, 2.0, False, 4)


def test_round_trip(tmp_path) -> None:
    path = tmp_path / "run.rec"
    _write(path)
    info = RecordingInfo()
    records = list(read_recording(path, info))
    assert [r[0] for r in records] == ["raw", "ego", "coast", "decision"]
    assert records[0][2] == b"\x02\x01\x04\x03" and records[3][3] == [0.1, 0.2, 0.3]
    assert info.config_toml == "[radar]\n" and info.truncated_at is None
    assert is_recording(path)


def test_cut_file_ends_cleanly_with_offset(tmp_path) -> None:
    path = tmp_path / "run.rec"
    _write(path)
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    info = RecordingInfo()
    records = list(read_recording(path, info))
    assert [r[0] for r in records] == ["raw", "ego", "coast"]
    assert info.truncated_at is not None and 0 < info.truncated_at < len(data)


def test_not_a_recording(tmp_path) -> None:
    raw = tmp_path / "capture.bin"
    raw.write_bytes(b"\x02\x01\x04\x03\x06\x05\x08\x07" + bytes(100))
    assert not is_recording(raw)
    with pytest.raises(InputError, match="capture.bin"):
        list(read_recording(raw))
    bad = tmp_path / "bad.rec"
    bad.write_bytes(msgpack.packb(["header", 0, "doa-daemon-recording/1", "x", "", 0.0])
                    + msgpack.packb(42))
    with pytest.raises(InputError, match="byte offset"):
        list(read_recording(bad))
    with pytest.raises(InputError, match="cannot read"):
        list(read_recording(tmp_path / "absent.rec"))


# ------------------------------------------------- issue 11: valid msgpack, bad records
def _header(config: object = "[radar]\n", version: object = "x") -> bytes:
    return msgpack.packb(["header", 0, "doa-daemon-recording/1", version, config, 0.0],
                         use_bin_type=True)


@pytest.mark.parametrize(("record", "message"), [
    (["raw", 10], "'raw' record has 0 of its 1 fields (data)"),
    (["raw", 10, "not bytes"], "'raw' record: data is 'not bytes', not bytes"),
    (["raw", -1, b""], "'raw' record: t_ns is -1"),
    (["raw", 2 ** 64 - 1, b""], "t_ns is 18446744073709551615"),
    (["raw", 1.5, b""], "t_ns is 1.5"),
    (["raw", True, b""], "t_ns is True"),
    (["ego", 1, [0.0, 0.0], [0.0] * 3, [1.0, 0, 0, 0]],
     "'ego' record: pos_ned_m is [0.0, 0.0], not a list of 3 finite numbers"),
    (["ego", 1, [0.0] * 3, [0.0, float("nan"), 0.0], [1.0, 0, 0, 0]], "vel_ned_mps is"),
    (["decision", 1, 7, [0.1, 0.2, 0.3], "yes", False, 3.0, 2.0, False, 4],
     "'decision' record: active is 'yes', not true or false"),
    (["tracks", 1, [[1, 0.0, 0.0]]], "rows is"),
    (["latency", 1, [1, 2.5], 3], "stage_ns is [1, 2.5], not a list of integers"),
    (["event", 1, None, ""], "'event' record: name is None, not a string"),
    ([3, 1], "record is not [kind, t_ns, ...]"),
    ({"raw": 1}, "record is not [kind, t_ns, ...]"),
])
def test_a_malformed_record_is_named_with_its_offset_and_number(tmp_path, record,
                                                                message) -> None:
    good = msgpack.packb(["coast", 5], use_bin_type=True)
    path = tmp_path / "bad.rec"
    path.write_bytes(_header() + good + msgpack.packb(record, use_bin_type=True))
    with pytest.raises(InputError) as info:
        list(read_recording(path))
    text = str(info.value)
    assert str(path) in text and message in text
    assert f"(byte offset {len(_header()) + len(good)})" in text and "record 2:" in text


def test_a_bad_header_field_is_named(tmp_path) -> None:
    path = tmp_path / "bad.rec"
    path.write_bytes(_header(config=7))
    with pytest.raises(InputError, match="header record: config_toml is 7, not a string"):
        list(read_recording(path))
    path.write_bytes(_header(version=[1]))
    with pytest.raises(InputError, match="header record: version is"):
        list(read_recording(path))


def test_unknown_kinds_and_extra_fields_pass_for_newer_writers(tmp_path) -> None:
    path = tmp_path / "new.rec"
    path.write_bytes(_header() + msgpack.packb(["coast", 5, "extra"]) +
                     msgpack.packb(["covariance", 6, [[1.0]]]))
    assert [r[0] for r in read_recording(path)] == ["coast", "covariance"]


def test_a_big_recording_is_streamed_not_read_whole(tmp_path) -> None:
    """Issue 11 item 6: --replay read a 200 MB recording whole (408 MB RSS)."""
    import tracemalloc

    path = tmp_path / "big.rec"
    chunk = bytes(range(256)) * 16                  # 4 KiB
    with Recorder(path, "") as rec:
        for k in range(8000):                       # 32 MiB of raw records
            rec.raw(k, chunk)
    tracemalloc.start()
    n = sum(len(r[2]) for r in read_recording(path))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n == 8000 * len(chunk)
    # msgpack's Unpacker keeps a buffer of about 4 MB whatever the file size
    assert peak < 8 * 1024 * 1024, f"peak {peak / 1e6:.1f} MB while reading a 32 MiB file"
def test_a_full_disk_disables_the_recorder_once_and_never_raises() -> None:
    """Issue 10 item 1: ENOSPC in a write must not reach the caller (the flight path).
    /dev/full fails every flush with ENOSPC, as a full disk does."""
    errors: list[str] = []
    rec = Recorder("/dev/full", "[radar]\n", on_error=errors.append)
    for i in range(5000):              # > the 64 KiB buffer: the flushes fail
        rec.raw(i, bytes(100))
        rec.ego(i, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    rec.flush()
    rec.close()
    assert len(errors) == 1 and "No space left on device" in errors[0]
    assert rec.failed == errors[0]
    assert rec.records_dropped > 0 and rec.records + rec.records_dropped == 1 + 2 * 5000


def test_a_recording_cut_by_a_full_disk_reads_back_to_its_last_complete_record(
        tmp_path) -> None:
    import resource
    import signal

    path = tmp_path / "run.rec"
    # RLIMIT_FSIZE: writes past the limit fail with EFBIG (SIGXFSZ ignored, as
    # CPython does by default) -- a full disk without mounting one.
    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, old[1]))
    try:
        errors: list[str] = []
        rec = Recorder(path, "", on_error=errors.append)
        for i in range(5000):
            rec.raw(i, bytes(100))
        rec.close()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
        signal.signal(signal.SIGXFSZ, previous)
    assert len(errors) == 1 and "errno 27" in errors[0]   # EFBIG
    info = RecordingInfo()
    records = list(read_recording(path, info))
    assert 0 < len(records) < 5000 and all(r[0] == "raw" for r in records)


def test_a_header_keyed_by_a_list_is_a_clear_error(tmp_path) -> None:
    """Found by the bounded fuzzer: a map keyed by an array raised TypeError out of
    msgpack for the header (a record's was already caught)."""
    path = tmp_path / "bad.rec"
    path.write_bytes(b"\x81\x91\x00\x00")      # {[0]: 0}
    with pytest.raises(InputError, match="not a recording"):
        list(read_recording(path))
