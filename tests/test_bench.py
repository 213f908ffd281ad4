"""``bench --capture``: clear errors for bad captures, the capture's own frame period."""

from __future__ import annotations

import json

import pytest

from doa_daemon.cli import main
from doa_daemon.radar_tlv import encode_frame

OOB = "iwr1843-sdk3.5-oob"


def test_a_missing_capture_is_named(tmp_path, capsys) -> None:
    assert main(["bench", "--capture", str(tmp_path / "absent.bin"), "--repeats", "1"]) == 2
    err = capsys.readouterr().err
    assert "absent.bin: no such file" in err and "Traceback" not in err


def test_a_capture_without_valid_frames_is_named(captures, tmp_path, capsys) -> None:
    corrupt = captures / "other-dialects" / "iwr6843ods-overhead-52B-header-corrupt-tlv.bin"
    assert main(["bench", "--capture", str(corrupt), "--repeats", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{corrupt}: not one radar frame: 1 magic word(s) but no valid frame (dropped: " \
           "tlv_overrun 1)" in err
    noise = tmp_path / "noise.bin"
    noise.write_bytes(bytes(range(3, 256)) * 20)
    assert main(["bench", "--capture", str(noise), "--repeats", "1"]) == 2
    assert "not one radar frame: no magic word" in capsys.readouterr().err


def test_a_capture_whose_frames_carry_no_points_is_refused(tmp_path, capsys) -> None:
    path = tmp_path / "stats-only.bin"
    path.write_bytes(b"".join(encode_frame("sdk3", i, extra_tlvs=[(2, bytes(64))])
                              for i in range(20)))
    assert main(["bench", "--capture", str(path), "--repeats", "1"]) == 2
    assert "its 20 frames carry no points (TLV types 2)" in capsys.readouterr().err


def test_a_100_ms_capture_is_benched_at_100_ms(captures, capsys) -> None:
    path = captures / OOB / "session-a.bin"
    assert main(["bench", "--capture", str(path), "--repeats", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 178 and result["points"] > 0
    assert result["frame_period_s"] == pytest.approx(0.1, rel=1e-3)
    assert "timeCpuCycles" in result["frame_period_source"]
    assert main(["bench", "--capture", str(path), "--repeats", "1", "--json",
                 "--frame-period", "0.05"]) == 0
    assert json.loads(capsys.readouterr().out)["frame_period_s"] == 0.05
