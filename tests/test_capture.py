"""``inspect``: the summary of a capture, in text and JSON, on the real captures."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

from doa_daemon.capture import add_parser, summarise
from doa_daemon.errors import InputError
from doa_daemon.radar_tlv import encode_frame

OOB = "iwr1843-sdk3.5-oob"
OTHER = "other-dialects"


def inspect(capsys, *argv: str) -> str:
    parser = argparse.ArgumentParser(prog="doa-daemon")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["inspect", *argv])
    assert args.func(args) == 0
    return capsys.readouterr().out


def test_session_a_json_has_frames_drops_points_and_gaps(captures, capsys) -> None:
    path = captures / OOB / "session-a.bin"
    s = json.loads(inspect(capsys, str(path), "--json"))
    with open(captures / OOB / "session-a.index.csv", newline="") as f:
        ok = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    counts = [int(r["numDetectedObj"]) for r in ok]
    assert s["frames"] == 178 and s["dropped"] == {"truncated": 4}
    assert s["magic_words"] == 182 and s["dialect"] == "sdk3" and s["dialect_detected"]
    assert (s["version"], s["platform"]) == ("3.5.0.4", "0xA1843 (xWR18xx)")
    assert s["points_per_frame"] == {"min": min(counts), "median": float(np.median(counts)),
                                     "max": max(counts), "total": sum(counts)}
    assert s["tlv_types"]["1"] == {"count": 178, "name": "detected points", "decoded": True}
    assert s["tlv_types"]["2"]["decoded"] is False
    # the sensor restarted: 549 (cut), 3 (cut), 4, 5 (cut), 24 (cut), 25, ...
    assert s["frame_number_gaps"] == [
        {"after": 548, "next": 4, "offset": 14560, "kind": "restart"},
        {"after": 4, "next": 25, "offset": 18624, "kind": "missing", "missing": 20}]
    assert s["bytes_skipped"] == 1023 + 865 + 1023 + 961
    assert s["bytes_framed"] + s["bytes_skipped"] == path.stat().st_size
    assert s["hint"] is None


def test_session_a_text_reads_like_a_debugging_report(captures, capsys) -> None:
    out = inspect(capsys, str(captures / OOB / "session-a.bin"))
    assert "dialect: sdk3 (40-byte header, detected)" in out
    assert "SDK version 3.5.0.4, platform 0xA1843 (xWR18xx)" in out
    assert "frames: 178 complete, 4 dropped" in out
    assert "dropped by reason: truncated 4" in out
    assert "after 548: the counter restarts at 4" in out
    assert "after 4: next is 25 (20 missing)" in out
    assert "bytes skipped: 3,872" in out
    assert "hint" not in out


@pytest.mark.parametrize(("name", "dialect", "frames", "dropped"), [
    ("awr6843-area-scanner-44B-header.bin", "area_scanner_44", 1, {}),
    ("iwr6843-3d-people-counting-48B-header-3-frames.bin", "people_counting_48", 3, {}),
    ("iwr6843-3d-people-counting-48B-header-4th-truncated.bin", "people_counting_48", 3,
     {"truncated_at_eof": 1}),
    ("iwr6843ods-overhead-52B-header-corrupt-tlv.bin", None, 0, {"tlv_overrun": 1}),
])
def test_other_dialects(captures, capsys, name, dialect, frames, dropped) -> None:
    path = captures / OTHER / name
    s = json.loads(inspect(capsys, str(path), "--json"))
    assert (s["dialect"], s["frames"], s["dropped"]) == (dialect, frames, dropped)
    text = inspect(capsys, str(path))
    assert f"frames: {frames} complete" in text
    if dialect is None:
        assert s["dialect_hint"] == "overhead_52" and "valid overhead_52 header" in text
        assert "no valid frame (dropped: tlv_overrun 1)" in s["hint"]


def test_area_scanner_tlvs_are_named_in_its_own_terms(captures) -> None:
    s = summarise(captures / OTHER / "awr6843-area-scanner-44B-header.bin")
    assert s["tlv_types"]["8"]["name"] == "static points"
    assert s["tlv_types"]["10"]["name"] == "target list"


def test_a_configured_wrong_dialect_says_so(captures, capsys) -> None:
    path = captures / OOB / "clean-15-frames.bin"
    s = json.loads(inspect(capsys, str(path), "--json", "--dialect", "people_counting_48"))
    assert s["frames"] == 0 and s["dropped"] == {"checksum": 15}
    assert s["checksum_failures"] == 15 and "--dialect auto" in s["hint"]


def test_bytes_read_at_the_wrong_baud_get_a_clear_hint(tmp_path, capsys) -> None:
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, 20000, dtype=np.uint8)
    noise[noise == 0x02] = 0x00
    path = tmp_path / "wrong-baud.bin"
    path.write_bytes(noise.tobytes())
    out = inspect(capsys, str(path))
    assert "dialect: not identified" in out and "frames: 0 complete" in out
    assert "no magic word" in out and "DATA port" in out and "115200" in out


def test_an_empty_file_and_a_frame_with_too_many_points(tmp_path, capsys) -> None:
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    assert json.loads(inspect(capsys, str(empty), "--json"))["hint"] == "the file is empty"
    config = tmp_path / "doa.toml"
    config.write_text("[radar]\nmax_points = 2\n")
    capture = tmp_path / "big.bin"
    capture.write_bytes(encode_frame("sdk3", 1, np.ones((5, 4))))
    out = inspect(capsys, str(capture), "--config", str(config))
    assert "points overflow: 3 points beyond radar.max_points in 1 frames" in out


def test_errors_name_the_file(tmp_path) -> None:
    with pytest.raises(InputError, match="no such file") as info:
        summarise(tmp_path / "absent.bin")
    assert str(tmp_path / "absent.bin") in str(info.value)
    with pytest.raises(InputError, match="is a directory"):
        summarise(tmp_path)
