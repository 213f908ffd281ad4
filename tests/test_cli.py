"""The command line: every command is there, bench reports t_det and t_avoid."""

from __future__ import annotations

import json

import pytest

from doa_daemon import __version__
from doa_daemon.cli import build_parser, main


def test_every_command_is_registered() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == {"config", "inspect", "bounds", "bench", "radar-profile",
                                "configure-radar", "evaluate", "export", "sim", "identify"}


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
