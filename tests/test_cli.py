"""The command line: every command is there, bench reports t_det and t_avoid."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from doa_daemon import __version__
from doa_daemon.cli import build_parser, main
from doa_daemon.sim.sample import SAMPLE_PATH

ROOT = Path(__file__).resolve().parents[1]


def test_every_command_is_registered() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"config", "inspect", "bounds", "bench", "radar-profile", "configure-radar",
            "compile", "demo", "evaluate", "export", "sim", "identify", "keygen",
            "signing-key"} <= set(sub.choices)


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and __version__ in capsys.readouterr().out


def test_bench_reports_t_det_and_t_avoid_per_stage(capsys) -> None:
    assert main(["bench", "--throws", "1", "--repeats", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 200 and result["triggers"] >= 1
    for stage in ("clustering", "candidates", "boxes", "tracker", "trigger", "acbf",
                  "projection", "t_det", "t_avoid", "t_end"):
        assert result["stages"][stage]["n"] == 200, stage
    s = result["stages"]
    assert s["t_end"]["mean_ms"] == pytest.approx(
        s["t_det"]["mean_ms"] + s["t_avoid"]["mean_ms"], rel=1e-9)
    assert main(["bench", "--throws", "1", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "t_det" in text and "letter laptop ms" in text


def test_bad_config_stops_every_command_with_its_key(tmp_path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[tracker]\ndelete_misses = 0\n")
    for argv in (["--config", str(path), "--replay", "x"], ["bench", "--config", str(path)],
                 ["bounds", "--config", str(path)]):
        assert main(argv) == 2
        assert "tracker.delete_misses" in capsys.readouterr().err


# ---------------------------------------------------- --config before the command
@pytest.fixture
def bad_config(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[tracker]\ndelete_misses = 0\n")
    return str(path)


PAPER_CFG = str(Path(__file__).resolve().parents[1] / "configs" / "awr2944_paper.cfg")


@pytest.mark.parametrize("command", [
    ["config"], ["bounds"], ["bench", "--throws", "1", "--repeats", "1"],
    ["radar-profile", PAPER_CFG], ["configure-radar", PAPER_CFG],
    ["inspect", PAPER_CFG], ["compile"], ["demo"]])
def test_a_config_before_the_command_is_the_one_it_uses(command, bad_config, capsys) -> None:
    assert main(["--config", bad_config, *command]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: tracker.delete_misses" in err and "Traceback" not in err


def test_a_good_config_before_the_command_shows_in_its_output(tmp_path, capsys) -> None:
    path = tmp_path / "good.toml"
    path.write_text("[detection]\neps_m = 0.75\n")
    assert main(["--config", str(path), "config"]) == 0
    assert "eps_m = 0.75" in capsys.readouterr().out
    other = tmp_path / "other.toml"
    other.write_text("[detection]\neps_m = 0.6\n")
    assert main(["--config", str(path), "config", "--config", str(other)]) == 0
    assert "eps_m = 0.6" in capsys.readouterr().out           # the command's own wins


# ---------------------------------------------------------------- option edges
@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "x"])
def test_frame_period_must_be_a_positive_finite_number(value, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--replay", str(SAMPLE_PATH), "--frame-period", value])
    assert info.value.code == 2 and "--frame-period" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "nan", "inf"])
def test_speed_must_be_a_finite_number_not_below_zero(value, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--replay", str(SAMPLE_PATH), "--speed", value])
    assert info.value.code == 2 and "--speed" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["bench", "--throws", "0"], ["bench", "--repeats", "0"],
                                  ["bench", "--throws", "-2"],
                                  ["bench", "--frame-period", "0"]])
def test_bench_refuses_what_it_used_to_replace_silently(argv, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2 and argv[1] in capsys.readouterr().err


@pytest.mark.parametrize("option", [["--speed", "1"], ["--frame-period", "0.1"],
                                    ["--mavlink", "udpout:127.0.0.1:14580"], ["--quiet"]])
def test_the_service_refuses_replay_options_instead_of_ignoring_them(option, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(option)
    err = capsys.readouterr().err
    assert info.value.code == 2 and option[0] in err and "only with --replay" in err


def test_service_options_are_refused_with_a_command(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--replay", str(SAMPLE_PATH), "config"])
    assert info.value.code == 2 and "--replay" in capsys.readouterr().err


def test_the_main_frame_period_reaches_bench(monkeypatch) -> None:
    from doa_daemon import bench

    seen = {}
    monkeypatch.setattr(bench, "chain_frames",
                        lambda throws, capture, period: seen.setdefault("period", period) and [])
    monkeypatch.setattr(bench, "run_chain_bench", lambda cfg, frames, repeats: {})
    monkeypatch.setattr(bench, "format_report", lambda result: "")
    assert main(["--frame-period", "0.05", "bench"]) == 0
    assert seen["period"] == 0.05


# ---------------------------------------------------------------------- --record
def test_record_onto_a_file_is_an_error_not_a_traceback(tmp_path, capsys) -> None:
    target = tmp_path / "taken"
    target.write_text("x")
    assert main(["--replay", str(SAMPLE_PATH), "--record", str(target)]) == 2
    err = capsys.readouterr().err
    assert "taken: --record: exists and is not a directory" in err
    assert target.read_text() == "x"


def test_record_where_nothing_can_be_written_is_an_error(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["--replay", str(SAMPLE_PATH), "--record", str(blocker / "sub")]) == 2
    assert "--record: cannot write there" in capsys.readouterr().err


def test_the_service_is_not_refused_for_its_configured_record_dir(tmp_path) -> None:
    """daemon.record_dir is optional: an unwritable one must not keep the service from
    flying (issue 10 item 1). The CLI leaves it to the daemon, which logs
    `recording_unavailable` and runs without (tests/test_faults.py runs that)."""
    import doa_daemon.cli as cli

    blocker = tmp_path / "file"
    blocker.write_text("x")
    cfg = tmp_path / "doa.toml"
    cfg.write_text(f'[daemon]\nrecord_dir = "{blocker / "rec"}"\n')
    started = []
    orig_compiled = cli.ensure_compiled
    try:
        cli.ensure_compiled = lambda cfg, groups=None: started.append("compiled")
        import doa_daemon.daemon as daemon

        orig = daemon.run_service
        daemon.run_service = lambda cfg, **kw: started.append("service") or 0
        try:
            assert main(["--config", str(cfg)]) == 0
        finally:
            daemon.run_service = orig
    finally:
        cli.ensure_compiled = orig_compiled
    assert started == ["compiled", "service"]


# --------------------------------------------------------------------- --mavlink
def _doa(*argv, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-W", "default", "-m", "doa_daemon", *argv],
                          capture_output=True, text=True, timeout=120, **kw)


def test_a_mavlink_port_that_cannot_open_is_named_without_a_traceback() -> None:
    run = _doa("--replay", str(SAMPLE_PATH), "--quiet", "--mavlink", "serial:/dev/nope:57600")
    assert run.returncode == 2
    assert "--mavlink serial:/dev/nope:57600: cannot open" in run.stderr
    assert "Traceback" not in run.stderr and "never awaited" not in run.stderr


# ---------------------------------------------------------------------- Ctrl-C
# A shell ignores SIGINT for the commands it runs in the background, and Python keeps an
# inherited SIG_IGN: under `make test &` the child would not see the Ctrl-C at all. The
# child starts with the SIGINT of a terminal, whoever runs the test.
_WITH_TERMINAL_SIGINT = ("import signal, sys; signal.signal(signal.SIGINT, "
                         "signal.default_int_handler); from doa_daemon.cli import main; "
                         "sys.exit(main(sys.argv[1:]))")


def test_ctrl_c_during_a_replay_says_so() -> None:
    proc = subprocess.Popen([sys.executable, "-c", _WITH_TERMINAL_SIGINT, "--replay",
                             str(SAMPLE_PATH), "--speed", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("replay ")   # running, paced at 1x
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err


def test_configure_radar_talks_to_the_port_of_the_config_given_before_it(tmp_path) -> None:
    from doa_daemon.sim.hil import FakeRadarCli

    cli = FakeRadarCli()
    try:
        cfg = tmp_path / "doa.toml"
        cfg.write_text(f'[radar]\ncli_port = "{cli.path}"\ncommand_timeout_s = 1.0\n')
        assert main(["--config", str(cfg), "configure-radar", PAPER_CFG]) == 0
        assert cli.received[0] == "sensorStop" and cli.received[-1] == "sensorStart"
    finally:
        cli.close()


# ------------------------------------------- issue 21 item 4: no traceback, any command
_INPUT_COMMANDS = [
    ["--replay", "{f}"], ["--replay", "{sample}", "--radar-profile", "{f}"],
    ["inspect", "{f}"], ["inspect", "{sample}", "--radar-profile", "{f}"],
    ["evaluate", "{f}"], ["evaluate", "{rec}", "--truth", "{f}"],
    ["export", "{f}", "--mcap", "{d}/o.mcap", "--force"], ["identify", "{f}"],
    ["radar-profile", "{f}"], ["configure-radar", "{f}", "--port", "{d}/no-tty"],
    ["config", "--config", "{f}"], ["bench", "--capture", "{f}", "--repeats", "1"],
    ["bounds", "--config", "{f}"], ["compile", "--config", "{f}"],
]


@pytest.fixture(scope="module")
def a_recording(tmp_path_factory) -> Path:
    from doa_daemon.config import Config
    from doa_daemon.replay import replay

    d = tmp_path_factory.mktemp("rec")
    replay(Config(), SAMPLE_PATH, record_dir=str(d), out=io.StringIO(), quiet=True)
    (rec,) = d.glob("*.rec")
    return rec


@pytest.mark.parametrize("bad", ["missing", "directory", "text", "binary noise", "empty"])
@pytest.mark.parametrize("argv", _INPUT_COMMANDS, ids=lambda a: " ".join(a[:2]))
def test_no_command_answers_a_bad_input_path_with_a_traceback(argv, bad, tmp_path,
                                                              a_recording, capsys) -> None:
    """Every command that reads a file, given a missing one, a directory, a text file,
    noise or an empty file: exit 2 and one line naming the file, never a traceback.
    Two answers are no error: `inspect` describes a file that is no capture (exit 0,
    with the hint), and an empty TOML file is the default configuration."""
    f = {"missing": tmp_path / "absent.bin", "directory": tmp_path,
         "text": ROOT / "README.md", "binary noise": tmp_path / "noise.bin",
         "empty": tmp_path / "empty.bin"}[bad]
    (tmp_path / "noise.bin").write_bytes(bytes(range(3, 256)) * 40)
    (tmp_path / "empty.bin").write_bytes(b"")
    args = [a.format(f=f, d=tmp_path, sample=SAMPLE_PATH, rec=a_recording) for a in argv]
    try:
        code = main(args)
    except SystemExit as stop:       # an argparse refusal
        code = stop.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out, err
    if argv[0] == "inspect" and "--radar-profile" not in argv and bad in (
            "text", "binary noise", "empty"):
        assert code == 0 and "hint: " in out, (code, out)
    elif "--config" in argv and bad == "empty":
        assert code == 0, (code, err)
    else:
        assert code == 2, (code, err)
        assert str(f) in err or f.name in err, err
