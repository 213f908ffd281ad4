"""``inspect``: the summary of a capture, in text and JSON, on the real captures."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

from doa_daemon.capture import summarise
from doa_daemon.commands.inspect import add_parser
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
    stats_only = tmp_path / "stats-only.bin"
    stats_only.write_bytes(b"".join(encode_frame("sdk3", i, extra_tlvs=[(6, bytes(24))])
                                    for i in range(12)))
    out = inspect(capsys, str(stats_only))
    assert "warning: no point cloud in 12 frames (TLV types seen: 6)" in out


def test_errors_name_the_file(tmp_path) -> None:
    with pytest.raises(InputError, match="no such file") as info:
        summarise(tmp_path / "absent.bin")
    assert str(tmp_path / "absent.bin") in str(info.value)
    with pytest.raises(InputError, match="is a directory"):
        summarise(tmp_path)


# ------------------------------------------------------- issue 11: recordings, table, stats
def test_session_a_frame_period_stats_and_temperatures(captures, capsys) -> None:
    s = json.loads(inspect(capsys, str(captures / OOB / "session-a.bin"), "--json"))
    assert s["frame_period"]["ms"] == pytest.approx(100.0, abs=0.1)
    assert s["frame_period"]["clock_checked"] and s["frame_period"]["clock_mhz"] == 200
    stats = s["radar_stats"]
    assert stats["inter_frame_processing_margin_us"]["n"] == 178
    assert 0 <= stats["inter_frame_cpu_load_pct"]["max"] <= 100
    temps = s["temperatures_c"]
    assert set(temps) == {"rx0", "rx1", "rx2", "rx3", "tx0", "tx1", "tx2", "pm", "dig0", "dig1"}
    assert 20 < temps["rx0"]["median"] < 90
    text = inspect(capsys, str(captures / OOB / "session-a.bin"))
    assert "frame period: 100" in text and "ms from timeCpuCycles" in text
    assert "radar stats: inter frame processing time us" in text
    assert "temperatures [deg C]: rx0" in text


def test_the_per_frame_table(captures, capsys) -> None:
    path = captures / OOB / "clean-15-frames.bin"
    s = json.loads(inspect(capsys, str(path), "--json", "--frames"))
    table = s["frames_table"]
    assert [r["frame_number"] for r in table] == list(range(138, 153))
    assert all(r["tlv_types"] == [1, 7, 2, 6, 9] for r in table)
    assert table[0]["period_ms"] is None
    assert all(r["period_ms"] == pytest.approx(100.0, abs=0.5) for r in table[1:])
    text = inspect(capsys, str(path), "--frames")
    assert "points period ms  TLV types" in text and "1 7 2 6 9" in text


def test_the_lsdk_capture_has_points_and_its_own_stats(captures, capsys) -> None:
    s = json.loads(inspect(capsys, str(captures / OTHER / "iwrl6432-lsdk5.3-100-frames.bin"),
                           "--json"))
    assert s["frames"] == 100 and s["points_per_frame"]["total"] == 404
    assert s["tlv_types"]["301"] == {"count": 96, "name": "L-SDK point cloud", "decoded": True}
    assert s["tlv_types"]["302"]["decoded"] is False
    assert s["frame_period"] is None and s["warning"] is None
    st = s["radar_stats"]
    assert "temp_rx_c" in st and "power_1v8_100uw" not in st    # 0xFFFF: not measured
    assert st["inter_frame_processing_time_us"]["n"] == 100


def test_stats_and_temperature_tlvs_from_encoder_bytes(tmp_path, capsys) -> None:
    from doa_daemon.radar_tlv import ext_stats_payload, sdk_stats_payload, temperature_payload

    frames = [encode_frame("sdk3", i, [[0.0, 2.0, 0.0, 0.5]], platform=0x2944,
                           version=0x04070000, time_cpu_cycles=3_000_000 * i,
                           extra_tlvs=[(6, sdk_stats_payload(900, 300, 8000 + i, 0, 40, 3)),
                                       (9, temperature_payload([50 + i] * 10))])
              for i in range(1, 6)]
    path = tmp_path / "awr2944.bin"
    path.write_bytes(b"".join(frames))
    s = json.loads(inspect(capsys, str(path), "--json"))
    assert s["radar_stats"]["inter_frame_processing_margin_us"] == {
        "min": 8001.0, "median": 8003.0, "max": 8005.0, "n": 5}
    assert s["radar_stats"]["active_frame_cpu_load_pct"]["max"] == 40
    assert s["temperatures_c"]["tx2"] == {"min": 51.0, "median": 53.0, "max": 55.0, "n": 5}
    assert s["frame_period"]["ms"] == pytest.approx(10.0) and not s["frame_period"][
        "clock_checked"]
    lsdk = tmp_path / "lsdk.bin"
    lsdk.write_bytes(encode_frame("sdk3", 1, point_tlv="ext", extra_tlvs=[
        (306, ext_stats_payload(12000, 4000, (10, 20, 30, 40), (25, 28, 27, -3)))]))
    s = json.loads(inspect(capsys, str(lsdk), "--json"))
    assert s["radar_stats"]["temp_dig_c"]["min"] == -3
    assert s["radar_stats"]["power_3v3_100uw"]["max"] == 20


def test_a_recording_is_read_as_its_data_port_bytes(tmp_path, captures, capsys) -> None:
    """Issue 11 item 6: inspect read a --record recording as TLV bytes (62 of 200)."""
    from doa_daemon.recording import Recorder

    data = (captures / OOB / "session-a.bin").read_bytes()
    path = tmp_path / "run.rec"
    with Recorder(path, "") as rec:
        for k, i in enumerate(range(0, len(data), 3000)):
            rec.ego(k * 100, (0, 0, -1), (0, 0, 0), (1, 0, 0, 0))
            rec.raw(1_000_000_000 + k * 7_400_000, data[i:i + 3000])
    s = json.loads(inspect(capsys, str(path), "--json", "--frames"))
    assert s["kind"] == "recording" and s["frames"] == 178
    assert s["dropped"] == {"truncated": 4} and s["bytes"] == len(data)
    assert s["frame_period"]["ms"] == pytest.approx(100.0, abs=0.1)
    assert s["arrival_period_ms"] > 0 and "arrival_gap_ms" in s["frames_table"][1]
    assert "of data-port bytes in a doa-daemon recording" in inspect(capsys, str(path))


def test_points_beyond_the_limits_get_a_hint(tmp_path, capsys) -> None:
    path = tmp_path / "far.bin"
    path.write_bytes(b"".join(encode_frame("sdk3", i, [[0.0, 60.0 if i == 2 else 6.0, 0.0, 0.0]])
                              for i in range(4)))
    s = json.loads(inspect(capsys, str(path), "--json"))
    assert s["frames"] == 3 and s["dropped"] == {"point_out_of_limits": 1}
    assert "radar.max_point_range_m = 50 m" in s["hint"]


def test_inspect_says_when_a_profile_cannot_serve_the_avoidance(captures, capsys) -> None:
    """Issue 21 item 7: from the stream alone, the frame period; with the .cfg, its
    maximum radial velocity and range too."""
    from doa_daemon.cli import main

    session = captures / "iwr1843-sdk3.5-oob" / "session-a.bin"
    assert main(["inspect", str(session)]) == 0
    text = capsys.readouterr().out
    assert "cannot serve the avoidance: its frame period 100 ms" in text
    assert "not in the stream: --radar-profile FILE.cfg" in text
    cfg18 = captures / "iwr1843-sdk3.5-oob" / "xwr18xx_profile.cfg"
    assert main(["inspect", str(session), "--radar-profile", str(cfg18), "--json"]) == 0
    av = json.loads(capsys.readouterr().out)["avoidance"]
    assert av["served_speed_mps"] == pytest.approx(1.0, abs=0.01)
    assert any("+-1.0 m/s cannot measure" in p for p in av["problems"])
