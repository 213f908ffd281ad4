"""radar_cli: the paper's profile, the UART budget, the cfg grammar, the CLI port protocol.

The profile maths is checked against the letter's numbers (section IV-A), against
TI's own mmWave Visualizer figures in the header of the real xWR18xx cfg, and the
UART frame size against the real capture byte for byte. Sending is checked against
a simulated radar on a pseudo-terminal (echo, Done, errors, silence).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from doa_daemon import radar_cli as rc
from doa_daemon.commands import radar as radar_command
from doa_daemon.sim.hil import FakeRadarCli as FakeRadar
from doa_daemon.sim.hil import cli_done as done
from doa_daemon.config import Config
from doa_daemon.errors import DoaError, InputError

ROOT = Path(__file__).resolve().parents[1]
PAPER_CFG = ROOT / "configs" / "awr2944_paper.cfg"
C = rc.SPEED_OF_LIGHT_MPS


# ------------------------------------------------------------------ paper profile
def test_paper_profile_reproduces_section_iv_a() -> None:
    p = rc.load_profile(PAPER_CFG)
    assert (p.n_tx, p.n_rx, p.num_loops, p.chirps_per_frame, p.n_d) == (3, 4, 110, 330, 110)
    assert p.mimo == "tdm" and p.cli_dialect == "mcuplus"
    assert p.carrier_frequency_hz == 77e9
    assert p.chirp_period_s == pytest.approx(20e-6)
    assert p.frame_period_s == pytest.approx(0.010)
    assert (p.cfar_range_db, p.cfar_doppler_db) == (15.0, 15.0)
    # The letter's equations, written out independently of the module.
    f_s, slope, n = 11130e3, 57e12, 128
    assert p.range_resolution_m == pytest.approx(C * f_s / (2 * slope * n), rel=1e-12)
    assert p.max_range_m == pytest.approx(C * f_s / (2 * slope), rel=1e-12)
    dv = C / (2 * 77e9 * 20e-6 * 110 * 3)
    assert p.velocity_resolution_mps == pytest.approx(dv, rel=1e-12)
    assert p.max_radial_velocity_mps == pytest.approx(dv * 110 / 2, rel=1e-12)
    # ... and the letter's rounded figures.
    assert round(p.range_resolution_m, 2) == 0.23
    assert round(p.max_range_m, 1) == 29.3
    assert round(p.velocity_resolution_mps, 3) == 0.295
    assert round(p.max_radial_velocity_mps, 1) == 16.2
    assert p.chirping_time_s == pytest.approx(6.6e-3)
    assert p.problems == ()
    assert p.real_sampling and p.if_max_range_m == pytest.approx(p.max_range_m / 2)
    assert p.range_bins == 64 and p.doppler_fft_bins == 128
    assert p.doppler_bin_mps == pytest.approx(C / (2 * 77e9 * 20e-6 * 128 * 3))


def _run(argv: list[str], config: Config | None = None) -> int:
    parser = argparse.ArgumentParser(prog="doa-daemon")
    radar_command.add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.handler(args, config or Config())


def test_radar_profile_command_prints_the_letters_numbers(capsys) -> None:
    assert _run(["radar-profile", str(PAPER_CFG)]) == 0
    out = capsys.readouterr().out
    for figure in ("0.23 m", "29.3 m", "0.295 m/s", "+-16.2 m/s", "10 ms",
                   "range 15 dB, Doppler 15 dB", "3 x 4 (TDM-MIMO)"):
        assert figure in out, figure
    # The default point budget radar.max_points = 152 just fits 10 ms at 3.125 Mbaud...
    assert "152 points: 3104 B/frame" in out and "fits" in out
    assert "at most 152 points fit" in out
    # ...and 256 points would not.
    assert _run(["radar-profile", str(PAPER_CFG), "--points", "256"]) == 0
    out = capsys.readouterr().out
    assert "256 points: 5184 B/frame" in out and "DOES NOT FIT" in out


def test_radar_profile_options_and_json(capsys) -> None:
    assert _run(["radar-profile", str(PAPER_CFG), "--points", "42", "--baud", "921600",
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["uart"]["points"] == 42 and data["uart"]["baud"] == 921600
    assert data["uart"]["bytes_per_frame"] == 896 and data["uart"]["fits"] is True
    assert data["uart"]["max_points"] == 42
    assert data["profile"]["max_radial_velocity_mps"] == pytest.approx(16.22, abs=0.01)
    assert data["profile"]["gui"]["detected_objects"] == 1


def test_radar_profile_defaults_come_from_the_config(capsys) -> None:
    cfg = Config()
    cfg = dataclasses.replace(cfg, radar=dataclasses.replace(cfg.radar, max_points=10,
                                                             data_baud=852272))
    assert _run(["radar-profile", str(PAPER_CFG), "--json"], cfg) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["uart"]["points"], out["uart"]["baud"]) == (10, 852272)
    assert out["baud_note"] is None      # a rate the AWR294x demos send at


def test_radar_profile_prices_the_frame_at_the_rate_the_platform_sends(captures, capsys
                                                                        ) -> None:
    """Issue 21 item 7: an SDK 3.x (xWR18xx) profile is priced at 921,600 baud, not at
    the AWR2944's 3.125 Mbaud of the default configuration; an asked rate is kept
    and noted."""
    cfg18 = captures / "iwr1843-sdk3.5-oob" / "xwr18xx_profile.cfg"
    assert _run(["radar-profile", str(cfg18), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["uart"]["baud"] == 921600
    assert "radar.data_baud = 3,125,000 is not a rate" in out["baud_note"]
    assert _run(["radar-profile", str(cfg18), "--baud", "3125000"]) == 0
    text = capsys.readouterr().out
    assert "at 3125000 baud" in text and "--baud 3,125,000: the data port of an mmWave " \
        "SDK 1.x-3.x radar (xWR14xx/16xx/18xx/68xx) runs at 921,600 baud" in text


def test_radar_profile_says_when_a_profile_cannot_serve_the_avoidance(captures, capsys
                                                                       ) -> None:
    """Issue 21 item 7: the xWR18xx profile's +-1.0 m/s and 100 ms frames cannot serve
    a thrown ball; the letter's AWR2944 profile can (up to 14.7 m/s here)."""
    cfg18 = captures / "iwr1843-sdk3.5-oob" / "xwr18xx_profile.cfg"
    assert _run(["radar-profile", str(cfg18)]) == 0
    text = capsys.readouterr().out
    assert "serves obstacles closing at up to 1.0 m/s" in text
    assert ("CANNOT SERVE THE AVOIDANCE: its maximum radial velocity +-1.0 m/s cannot "
            "measure an obstacle closing at 8.4 m/s") in text
    assert "CANNOT SERVE THE AVOIDANCE: its frame period 100 ms" in text
    assert _run(["radar-profile", str(PAPER_CFG), "--json"]) == 0
    limits = json.loads(capsys.readouterr().out)["avoidance"]
    assert limits["problems"] == [] and limits["served_speed_mps"] == pytest.approx(
        14.7, abs=0.1)             # its real-sampled ADC resolves 14.6 m


def test_avoidance_limits_follow_their_rules() -> None:
    """d_need = v (T_f + t_end + k_t (t_d + t_lag + sqrt(2 R_sum / a_lat))), within
    min(R, detection.max_range_m); v <= v_rad; T_f + t_end <= decision latency."""
    from doa_daemon.radar_cli import avoidance_limits

    cfg = Config()
    av = cfg.avoidance
    per_mps = 0.010 + cfg.bounds.t_end_s + av.timing_margin * (
        av.actuation_delay_s + av.actuation_lag_s
        + math.sqrt(2 * av.r_sum_m / av.lateral_accel_mps2))
    ok = avoidance_limits(cfg, 0.010, 16.2, 29.3)
    assert ok.problems == () and ok.seen_to_m == cfg.detection.max_range_m
    assert ok.track_from_m == pytest.approx(8.4 * per_mps)
    assert ok.served_speed_mps == pytest.approx(cfg.detection.max_range_m / per_mps)
    short = avoidance_limits(cfg, 0.010, 16.2, 8.4 * per_mps - 0.01)
    assert len(short.problems) == 1 and "beyond its maximum range" in short.problems[0]
    assert avoidance_limits(cfg, 0.010, 16.2, 8.4 * per_mps + 0.01).problems == ()
    slow = avoidance_limits(cfg, 0.010, 8.3, 29.3)
    assert len(slow.problems) == 1 and "+-8.3 m/s" in slow.problems[0]
    assert slow.served_speed_mps == 8.3
    late = avoidance_limits(cfg, 0.030, None, None)     # 45 ms > 25 ms (+5 %)
    assert len(late.problems) == 1 and "frame period 30 ms" in late.problems[0]
    assert late.served_speed_mps is None


def test_radar_profile_bad_options_are_argparse_errors() -> None:
    with pytest.raises(SystemExit):
        _run(["radar-profile", str(PAPER_CFG), "--points", "-3"])
    with pytest.raises(SystemExit):
        _run(["radar-profile", str(PAPER_CFG), "--baud", "fast"])


# -------------------------------------------------------------------- UART budget
def test_uart_budget_reproduces_the_point_limits() -> None:
    p = rc.load_profile(PAPER_CFG)
    # 40 B header + (8 + 16 n) + (8 + 4 n), padded to 32.
    for n in (1, 7, 42, 152, 400):
        raw = 40 + 8 + 16 * n + 8 + 4 * n
        assert rc.frame_bytes(p, n) == -(-raw // 32) * 32
    assert rc.frame_bytes(p, 0) == 64           # header only, padded: no TLV 1/7 when empty
    assert rc.uart_budget(p, 42, 921_600).max_points == 42
    assert rc.uart_budget(p, 152, 3_125_000).max_points == 152
    assert rc.uart_budget(p, 152, 3_125_000).fits
    assert not rc.uart_budget(p, 153, 3_125_000).fits
    assert not rc.uart_budget(p, 43, 921_600).fits
    b = rc.uart_budget(p, 100, 3_125_000)
    assert b.transfer_s == pytest.approx(b.bytes_per_frame * 10 / 3_125_000)
    assert b.fraction_of_frame == pytest.approx(b.transfer_s / 0.010)
    assert sum(size for _, size in b.items) == b.bytes_per_frame


def test_uart_budget_without_room_for_an_empty_frame() -> None:
    p = rc.load_profile(PAPER_CFG)
    b = rc.uart_budget(p, 0, 1200)            # 64 B * 10 / 1200 baud = 0.53 s > 10 ms
    assert b.max_points is None and not b.fits
    with pytest.raises(ValueError):
        rc.uart_budget(p, 1, 0)


def test_frame_bytes_match_every_frame_of_the_real_capture(captures) -> None:
    """The xWR18xx capture was made with this cfg: guiMonitor -1 1 1 0 0 0 1 sends TLVs
    1, 7, 2 (256 bins), 6 and 9; our size must equal every frame's totalPacketLen."""
    folder = captures / "iwr1843-sdk3.5-oob"
    p = rc.load_profile(folder / "xwr18xx_profile.cfg")
    assert p.range_bins == 256 and not p.real_sampling
    rows = [r for r in csv.DictReader((folder / "session-a.index.csv").open())
            if r["status"] == "ok"]
    assert len(rows) == 178
    for row in rows:
        assert row["tlv_types"] == "1/7/2/6/9"
        assert rc.frame_bytes(p, int(row["numDetectedObj"])) == int(row["totalPacketLen"]), row


def test_real_xwr18xx_cfg_matches_the_visualizer_header(captures) -> None:
    """TI's mmWave Visualizer wrote its own figures into the cfg's header comments."""
    p = rc.load_profile(captures / "iwr1843-sdk3.5-oob" / "xwr18xx_profile.cfg")
    assert p.cli_dialect == "sdk3" and p.mimo == "tdm" and (p.n_tx, p.n_rx) == (3, 4)
    assert round(p.range_resolution_m, 3) == 0.044         # "Range Resolution(m):0.044"
    assert round(p.max_radial_velocity_mps) == 1           # "Maximum Radial Velocity(m/s):1"
    assert round(p.velocity_resolution_mps, 2) == 0.13     # "Radial velocity resolution":0.13
    assert p.frame_period_s == pytest.approx(0.100)        # "Frame Duration(msec):100"
    assert p.problems == ()


# -------------------------------------------------------------- sanity problems
PAPER_TEXT = PAPER_CFG.read_text()
PAPER = rc.parse_cfg(PAPER_CFG)


def line_of(where: str | tuple[str, int] | None) -> int | None:
    """The paper cfg's line of the first command called ``where`` (or ``(name, offset)``
    lines after it); None for None."""
    if where is None:
        return None
    name, offset = where if isinstance(where, tuple) else (where, 0)
    return PAPER.named(name)[0].line + offset


def _edit(old: str, new: str, text: str = PAPER_TEXT) -> str:
    """``text`` with ``old`` replaced by ``new`` in the one command line holding ``old``."""
    lines = text.split("\n")
    hits = [i for i, line in enumerate(lines) if not line.startswith("%") and old in line]
    assert len(hits) == 1, old
    lines[hits[0]] = lines[hits[0]].replace(old, new)
    return "\n".join(lines)


def _profile(text: str) -> rc.RadarProfile:
    return rc.derive_profile(rc.parse_cfg_text(text, "t.cfg"))


@pytest.mark.parametrize(("old", "new", "expect"), [
    # ADC window 2.5 + 128/11.13 = 14.0 us does not fit a 12 us ramp.
    ("profileCfg 0 77 5 2.5 15 ", "profileCfg 0 77 5 2.5 12 ", "past the ramp end"),
    # 330 chirps x 35 us = 11.55 ms > 10 ms.
    ("profileCfg 0 77 5 2.5 15 ", "profileCfg 0 77 20 2.5 15 ", "exceed the frame period"),
    # 80.5 GHz + 57 MHz/us x 15 us = 81.355 GHz.
    ("profileCfg 0 77 ", "profileCfg 0 80.5 ", "outside 76-81 GHz"),
    ("profileCfg 0 77 ", "profileCfg 0 75.5 ", "outside 76-81 GHz"),
    # TX3 used by chirp 2 but channelCfg enables TX0-TX2 only.
    ("channelCfg 15 11 0 0 0", "channelCfg 15 7 0 0 0", "enables only"),
    # Two TX in one chirp without DDM.
    ("chirpCfg 2 2 0 0 0 0 0 8", "chirpCfg 2 2 0 0 0 0 0 12", "one TX per chirp"),
    ("cfarCfg -1 0 2 8 4 3 0 15 1", "cfarCfg -1 0 2 8 4 3 0 5120 1", "not a dB value"),
    ("guiMonitor -1 1 0 0 0 0 0", "", "no guiMonitor line"),
])
def test_sanity_problems_name_the_line(old: str, new: str, expect: str) -> None:
    p = _profile(_edit(old, new))
    assert any(expect in text for text in p.problems), p.problems


def test_profile_problems_give_exit_status_1(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.cfg"
    bad.write_text(_edit("profileCfg 0 77 5 2.5 15 ", "profileCfg 0 77 5 2.5 12 "))
    assert _run(["radar-profile", str(bad)]) == 1
    assert f"PROBLEM: line {line_of('profileCfg')}:" in capsys.readouterr().out


def test_ddm_cfg_uses_doppler_sub_bands() -> None:
    """An AWR2x44P DDM-style cfg: 4 TX on every chirp, 6 slots per loop, DDM fields."""
    text = "\n".join([
        "sensorStop", "flushCfg", "dfeDataOutputMode 1", "channelCfg 15 15 0 0 0",
        "adcCfg 2 0", "adcbufCfg -1 1 0 1 1", "lowPower 0 0",
        "profileCfg 0 77 7 7 20.81 0 0 8.883 0 256 30000 0 0 36",
        "chirpCfg 0 5 0 0 0 0 0 15", "frameCfg 0 5 128 0 256 100 1 0",
        "guiMonitor -1 2 0 0 0 0 0",
        "cfarCfg -1 0 3 16 0 0 1 15.0 0 7 0 1",
        "cfarCfg -1 1 3 16 0 0 1 12.0 0 7 0 1 0",
        "compressionCfg -1 1 0 0.5 8", "intfMitigCfg -1 15 18", "localMaxCfg -1 4 40",
        "ddmPhaseShiftAntOrder 0 1 2 3",
        "antennaCalibParams " + " ".join(["0 1"] * 16), "sensorStart"])
    p = _profile(text)
    assert p.mimo == "ddm" and p.n_tx == 4 and p.doppler_slots == 6 and p.n_d == 128
    t_c = (7 + 20.81) * 1e-6
    assert p.velocity_resolution_mps == pytest.approx(C / (2 * 77e9 * t_c * 768))
    assert p.max_radial_velocity_mps == pytest.approx(C / (4 * 77e9 * t_c * 6))
    assert (p.cfar_range_db, p.cfar_doppler_db) == (15.0, 12.0)
    assert p.problems == () and any("DDM" in n for n in p.notes)
    # points only (detectedObjects 2): no side info TLV.
    assert rc.frame_bytes(p, 10) == -(-(40 + 8 + 160) // 32) * 32


# ------------------------------------------------------------ cfg grammar errors
@pytest.mark.parametrize(("old", "new", "where", "expect"), [
    ("sensorStart", "sensorStrat", "sensorStart", "sensorStrat is not a command"),
    ("lowPower 0 0", "lowPower 0 0\nprofilecfg 1 2", ("lowPower", 1), "not a command"),
    ("profileCfg 0 77 5 2.5 15 0 0 57 1 128 11130 0 0 30", "profileCfg 0 77 5 2.5 15 0 0 57",
     "profileCfg", "has 8 fields, expected 14"),
    (" 57 1 128 11130 ", " 57 1 128 11.13k ", "profileCfg",
     "field 11 (digOutSampleRate): '11.13k' is not an integer"),
    ("frameCfg 0 2 110 ", "frameCfg 0 2 110.5 ", "frameCfg",
     "numLoops): '110.5' is not an integer"),
    ("frameCfg 0 2 110 0 64 10 ", "frameCfg 0 2 110 0 64 1e999 ", "frameCfg", "not finite"),
    ("frameCfg 0 2 110 ", "frameCfg 0 2 9999999999 ", "frameCfg", "32-bit"),
    ("frameCfg 0 2 110 0 64 10 1 0", "frameCfg 0 2 110 0 64 10", "frameCfg",
     "has 6 fields, expected 7 or 8"),
    ("cfarCfg -1 0 2 8 4 3 0 15 1", "cfarCfg -1 0 2 8 4 3 0 15 1 4", "cfarCfg",
     "expected 9 or 11 or 12 or 13"),
    ("guiMonitor -1 1 0 0 0 0 0", "guiMonitor -1 1 0 0 0 0 0 0", "guiMonitor",
     "expected 6 or 7"),
    ("channelCfg 15 11 0 0 0", "channelCfg 15 11 0 0", "channelCfg", "expected 3 or 5"),
    ("adcCfg 2 0", "adcCfg 2 \u00b5", "adcCfg", "not printable ASCII"),
])
def test_malformed_lines_are_input_errors_naming_the_line(old, new, where, expect) -> None:
    line = line_of(where)
    with pytest.raises(InputError) as info:
        _profile(_edit(old, new))
    assert info.value.line == line and info.value.source == "t.cfg"
    assert expect in str(info.value) and str(info.value).startswith(f"t.cfg:{line}: ")


@pytest.mark.parametrize(("text", "expect", "where"), [
    ("", "no commands", None),
    ("% only a comment\n\n", "no commands", None),
    ("sensorStop\nflushCfg\n", "no frameCfg line", None),
    (_edit("chirpCfg 2 2 0 0 0 0 0 8", ""), "uses chirp 2, which no chirpCfg defines",
     "frameCfg"),
    (_edit("chirpCfg 2 2 0 0 0 0 0 8", "chirpCfg 2 2 1 0 0 0 0 8"), "profiles [0, 1]",
     "frameCfg"),
    (_edit("frameCfg 0 2 110 ", "frameCfg 0 2 0 "), "numLoops must be positive", "frameCfg"),
    (_edit("frameCfg 0 2 110 ", "frameCfg 2 0 110 "), "not a range", "frameCfg"),
    (_edit("frameCfg 0 2 110 ", "frameCfg 0 600 110 "), "not a range", "frameCfg"),
    (_edit(" 57 1 128 ", " 0 1 128 "), "freqSlopeConst must be positive", "profileCfg"),
    (_edit("profileCfg 0 77 5 ", "profileCfg 0 77 -5 "), "must not be negative", "profileCfg"),
    (_edit("dfeDataOutputMode 1", "dfeDataOutputMode 3"), "only frame mode",
     "dfeDataOutputMode"),
    (_edit("lowPower 0 0", "lowPower 0 0\nadvFrameCfg 1 0 0 1 0"), "advanced", ("lowPower", 1)),
    (_edit("cfarCfg -1 0 2", "cfarCfg -1 2 2"), "procDirection must be 0", "cfarCfg"),
    (_edit("channelCfg 15 11", "channelCfg 0 11"), "enables no receiver", "channelCfg"),
])
def test_unusable_profiles_are_input_errors(text, expect, where) -> None:
    with pytest.raises(InputError) as info:
        _profile(text)
    assert expect in str(info.value) and info.value.line == line_of(where)


def test_comment_bytes_are_free_and_crlf_is_accepted() -> None:
    text = PAPER_TEXT.replace("\n", "\r\n").encode() + b"% \xff\xfe latin-1 \xb5s\r\n"
    p = rc.derive_profile(rc.parse_cfg_text(text, "t.cfg"))
    assert p.range_resolution_m == rc.load_profile(PAPER_CFG).range_resolution_m


def test_missing_file_is_an_input_error(tmp_path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        rc.load_profile(tmp_path / "nope.cfg")


# ------------------------------------------------------- property tests (parser)
BASELINE = rc.derive_profile(PAPER)


def _comparable(p: rc.RadarProfile) -> rc.RadarProfile:
    """The profile without what depends on the layout (source, line numbers in texts)."""
    return dataclasses.replace(p, source="", notes=(len(p.notes),), problems=(len(p.problems),))


_SPACE = st.text(alphabet=" \t\v\f", min_size=1, max_size=3)
_COMMENT = st.text(alphabet=st.characters(blacklist_characters="\n\r",
                                          blacklist_categories=("Cs",)), max_size=20)


_FILLER = st.one_of(st.text(" \t", max_size=3), _COMMENT.map(lambda c: "%" + c))


@st.composite
def _layout(draw) -> tuple[str, list[int]]:
    """The paper cfg's commands in a random whitespace/comment layout; their lines."""
    newline = draw(st.sampled_from(["\n", "\r\n"]))
    out: list[str] = []
    lines: list[int] = []
    for cmd in PAPER.commands:
        out += draw(st.lists(_FILLER, max_size=2))          # blank and comment lines
        tokens = cmd.text.split()
        body = tokens[0] + "".join(draw(_SPACE) + t for t in tokens[1:])
        lead, trail = draw(st.text(" \t", max_size=3)), draw(st.text(" \t", max_size=3))
        comment = draw(st.one_of(st.just(""), _COMMENT.map(lambda c: "%" + c)))
        out.append(lead + body + trail + comment)
        lines.append(len(out))
    return newline.join(out) + draw(st.sampled_from(["", newline])), lines


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_layout())
def test_any_layout_parses_to_the_same_profile(layout) -> None:
    text, lines = layout
    cfg = rc.parse_cfg_text(text, "x.cfg")
    assert [c.text for c in cfg.commands] == [c.text for c in PAPER.commands]
    assert [c.line for c in cfg.commands] == lines
    assert _comparable(rc.derive_profile(cfg)) == _comparable(BASELINE)


_KNOWN = set(rc._SPECS) | set(rc._PASS_THROUGH)
_WORD = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,12}", fullmatch=True)
_NUMBER = st.one_of(st.integers(-1000, 100000).map(str),
                    st.floats(-1e6, 1e6, allow_nan=False).map(lambda f: f"{f:.3f}"))


@st.composite
def _garbage(draw) -> str:
    kind = draw(st.sampled_from(["unknown", "arity", "field", "ascii"]))
    if kind == "unknown":
        name = draw(_WORD.filter(lambda w: w not in _KNOWN))
        return " ".join([name, *draw(st.lists(_NUMBER, max_size=5))])
    name = draw(st.sampled_from(sorted(rc._SPECS)))
    if kind == "arity":
        count = draw(st.integers(0, 16).filter(lambda k: k not in rc._SPECS[name]))
        return " ".join([name, *draw(st.lists(_NUMBER, min_size=count, max_size=count))])
    count = draw(st.sampled_from(sorted(rc._SPECS[name])))
    args = draw(st.lists(st.integers(0, 9).map(str), min_size=count, max_size=count))
    where = draw(st.integers(0, count - 1))
    if kind == "field":
        args[where] = draw(st.from_regex(r"[A-Za-z_][A-Za-z0-9_.]{0,6}", fullmatch=True))
    else:
        args[where] += draw(st.characters(min_codepoint=0x80, max_codepoint=0x2FFF,
                                          blacklist_categories=("Cs", "Zs", "Zl", "Zp")))
    return " ".join([name, *args])


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_a_garbage_line_is_an_input_error_with_its_line_number(data) -> None:
    lines = PAPER_TEXT.split("\n")
    at = data.draw(st.integers(0, len(lines)))
    lines.insert(at, data.draw(_garbage()))
    with pytest.raises(InputError) as info:
        rc.derive_profile(rc.parse_cfg_text("\n".join(lines), "g.cfg"))
    assert info.value.line == at + 1


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_arbitrary_bytes_parse_or_raise_input_error(data) -> None:
    try:
        p = rc.derive_profile(rc.parse_cfg_text(data, "b.cfg"))
    except InputError:
        return
    rc.uart_budget(p, 10, 921_600)


_MUTANT = st.one_of(st.sampled_from(["0", "-1", "1", "2", "511", "512", "0.0", "1e-300",
                                     "1e300", "2147483647"]),
                    st.integers(-5, 600).map(str),
                    st.floats(-1e3, 1e5, allow_nan=False).map(lambda f: f"{f:g}"))


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_mutated_numbers_never_crash_the_profile_maths(data) -> None:
    """Any field values in the paper's structure: a profile, or an InputError."""
    out = []
    for cmd in PAPER.commands:
        args = list(cmd.args)
        if cmd.values and data.draw(st.booleans()):
            i = data.draw(st.integers(0, len(args) - 1))
            args[i] = data.draw(_MUTANT)
        out.append(" ".join([cmd.name, *args]))
    try:
        p = rc.derive_profile(rc.parse_cfg_text("\n".join(out), "m.cfg"))
    except InputError:
        return
    b = rc.uart_budget(p, data.draw(st.integers(0, 1000)), data.draw(st.integers(1, 10**7)))
    assert b.bytes_per_frame % rc.PACKET_ALIGN_BYTES == 0


# ---------------------------------------------------- the CLI port (simulated)
PROMPT = rc.CLI_PROMPT.encode()
Reply = bytes | list[bytes] | None


@pytest.fixture
def radar_factory() -> Iterator[Callable[..., FakeRadar]]:
    made: list[FakeRadar] = []

    def make(*args, **kwargs) -> FakeRadar:
        made.append(FakeRadar(*args, **kwargs))
        return made[-1]

    yield make
    for radar in made:
        radar.close()


@pytest.fixture
def small_cfg(tmp_path) -> Path:
    path = tmp_path / "small.cfg"
    path.write_text("% a test profile\nsensorStop\n\nflushCfg   % clear\n"
                    "dfeDataOutputMode 1\nguiMonitor -1 1 0 0 0 0 0\n")
    return path


def test_configure_sends_the_paper_cfg_and_waits_for_each_done(radar_factory) -> None:
    radar = radar_factory(banner=b"*** AWR2X44P MMW Demo 04.07.00.01 ***\r\n" + PROMPT)
    seen: list[tuple[int, list[str]]] = []
    count = rc.configure_radar(radar.path, PAPER_CFG, 1.0,
                               progress=lambda cmd, answer: seen.append((cmd.line, answer)))
    assert count == len(PAPER.commands)
    assert radar.received == [c.text for c in PAPER.commands]
    assert [line for line, _ in seen] == [c.line for c in PAPER.commands]
    assert all(answer == ["Done"] for _, answer in seen)


def test_configure_stops_at_the_first_refusal(radar_factory) -> None:
    def script(line: str) -> Reply:
        if line.startswith("frameCfg"):
            return (line.encode() + b"\r\nError: Invalid usage of the CLI command\r\n"
                    b"Error -1\r\n" + PROMPT)
        return done(line)

    radar = radar_factory(script)
    with pytest.raises(DoaError) as info:
        rc.configure_radar(radar.path, PAPER_CFG, 1.0)
    msg = str(info.value)
    assert msg.startswith(f"{PAPER_CFG}:{line_of('frameCfg')}: 'frameCfg 0 2 110 0 64 10 1 0': "
                          "the radar refused")
    assert "Error: Invalid usage of the CLI command | Error -1" in msg
    assert radar.received[-1].startswith("frameCfg")      # nothing sent after the refusal


def test_configure_reports_an_unknown_command(radar_factory, small_cfg) -> None:
    def script(line: str) -> Reply:
        if line == "dfeDataOutputMode 1":
            return (line.encode() + b"\r\n'dfeDataOutputMode' is not recognized as a CLI "
                    b"command\r\n" + PROMPT)
        return done(line)

    radar = radar_factory(script)
    with pytest.raises(DoaError, match=r"small.cfg:5: .*not recognized"):
        rc.configure_radar(radar.path, small_cfg, 1.0)


def _silent_after_flush(radar_factory, small_cfg) -> tuple[float, DoaError, object]:
    radar = radar_factory(lambda line: None if line == "flushCfg" else done(line))
    t0 = time.monotonic()
    with pytest.raises(DoaError) as info:
        rc.configure_radar(radar.path, small_cfg, 0.2, baud=115200)
    return time.monotonic() - t0, info.value, radar


@pytest.mark.timing
def test_configure_gives_up_after_the_timeout_asked(radar_factory, small_cfg) -> None:
    elapsed_s, _, _ = _silent_after_flush(radar_factory, small_cfg)
    assert elapsed_s < 2.0          # 0.2 s asked, not the 2 s default


def test_configure_times_out_on_silence(radar_factory, small_cfg) -> None:
    _, error, radar = _silent_after_flush(radar_factory, small_cfg)
    assert str(error) == (f"{small_cfg}:4: 'flushCfg': no answer within 0.2 s: is "
                               f"{radar.path} the radar's CLI port at 115200 baud?")
    assert radar.received == ["sensorStop", "flushCfg"]


def test_a_stale_prompt_before_the_answer_does_not_end_it(radar_factory, small_cfg) -> None:
    radar = radar_factory(lambda line: [PROMPT, b"\r\n", done(line)])
    assert rc.configure_radar(radar.path, small_cfg, 1.0) == 4


def test_configure_rejects_an_answer_without_done(radar_factory, small_cfg) -> None:
    radar = radar_factory(lambda line: line.encode() + b"\r\nbusy\r\n" + PROMPT)
    with pytest.raises(DoaError, match=r"small.cfg:2: 'sensorStop': the radar answered "
                                       r"'busy' but not 'Done'"):
        rc.configure_radar(radar.path, small_cfg, 0.5)


def test_configure_accepts_slow_answers_without_echo_or_prompt(radar_factory,
                                                               small_cfg) -> None:
    # byte by byte, no echo, no prompt: the Done line decides, the grace period ends it.
    radar = radar_factory(lambda line: [bytes([b]) for b in b"Ignored: fine\r\nDone\r\n"])
    assert rc.configure_radar(radar.path, small_cfg, 1.0, prompt_grace_s=0.02) == 4
    assert radar.received == ["sensorStop", "flushCfg", "dfeDataOutputMode 1",
                              "guiMonitor -1 1 0 0 0 0 0"]


def test_configure_validates_the_file_before_opening_the_port(tmp_path) -> None:
    bad = tmp_path / "bad.cfg"
    bad.write_text("sensorStop\nprofileCfg 0 77\n")
    with pytest.raises(InputError, match=r"bad.cfg:2: profileCfg has 2 fields"):
        rc.configure_radar("/dev/does-not-exist", bad, 0.1)


def test_configure_names_a_port_it_cannot_open(small_cfg) -> None:
    with pytest.raises(DoaError, match="cannot open the radar's CLI port /dev/does-not-exist"):
        rc.configure_radar("/dev/does-not-exist", small_cfg, 0.1)


def test_configure_radar_command_uses_config_defaults(radar_factory, small_cfg,
                                                      capsys) -> None:
    radar = radar_factory()
    cfg = Config()
    cfg = dataclasses.replace(cfg, radar=dataclasses.replace(cfg.radar, cli_port=radar.path,
                                                             command_timeout_s=0.5))
    assert _run(["configure-radar", str(small_cfg)], cfg) == 0
    out = capsys.readouterr().out
    assert "   2  sensorStop" in out and "   6  guiMonitor -1 1 0 0 0 0 0" in out
    assert out.endswith(f"radar configured: 4 commands acknowledged on {radar.path}\n")


def test_config_mismatches_name_the_key_and_both_values() -> None:
    import dataclasses

    from doa_daemon.config import Config
    from doa_daemon.radar_cli import config_mismatches, load_profile

    profile = load_profile(PAPER_CFG)
    assert config_mismatches(profile, Config()) == []   # the defaults describe the paper
    cfg = Config()
    cfg = dataclasses.replace(
        cfg, detection=dataclasses.replace(cfg.detection, range_resolution_m=0.044),
        radar=dataclasses.replace(cfg.radar, max_points=400))
    found = config_mismatches(profile, cfg)
    assert any(m.startswith("detection.range_resolution_m = 0.044 m") and "0.2287" in m
               for m in found), found
    assert any(m.startswith("radar.max_points = 400") and "at most 152" in m for m in found)
