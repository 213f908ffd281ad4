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
