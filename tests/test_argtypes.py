"""argtypes: numbers, and outputs checked before a command's work starts (issue 21 items
4 and 5: no traceback for a path, a format or a missing extra, at parse time)."""

from __future__ import annotations

import argparse
import sys

import pytest

from doa_daemon import argtypes
from doa_daemon.cli import main


def test_an_output_file_needs_a_writable_directory(tmp_path) -> None:
    assert argtypes.output_file(str(tmp_path / "x.md")) == str(tmp_path / "x.md")
    with pytest.raises(argparse.ArgumentTypeError, match="is a directory, not a file"):
        argtypes.output_file(str(tmp_path))
    with pytest.raises(argparse.ArgumentTypeError, match=r"cannot write into .* \(no such "
                                                           "directory\\)"):
        argtypes.output_file(str(tmp_path / "absent" / "x.md"))
    (tmp_path / "f").write_text("")
    with pytest.raises(argparse.ArgumentTypeError, match=r"\(not a directory\)"):
        argtypes.output_file(str(tmp_path / "f" / "x.md"))


def test_an_output_dir_may_be_created_but_not_over_a_file(tmp_path) -> None:
    assert argtypes.output_dir(str(tmp_path / "a" / "b")) == str(tmp_path / "a" / "b")
    assert not (tmp_path / "a").exists()           # checked, not created
    (tmp_path / "f").write_text("")
    with pytest.raises(argparse.ArgumentTypeError, match="exists and is not a directory"):
        argtypes.output_dir(str(tmp_path / "f"))
    with pytest.raises(argparse.ArgumentTypeError, match="not a directory"):
        argtypes.output_dir(str(tmp_path / "f" / "sub"))


def test_a_plot_is_a_format_matplotlib_writes(tmp_path) -> None:
    assert argtypes.plot_file(str(tmp_path / "d.png")) == str(tmp_path / "d.png")
    assert argtypes.plot_file(str(tmp_path / "d.PDF"))
    with pytest.raises(argparse.ArgumentTypeError, match=r"matplotlib writes .*\.png.*, "
                                                           r"not \.txt"):
        argtypes.plot_file(str(tmp_path / "d.txt"))
    with pytest.raises(argparse.ArgumentTypeError, match="a file without a suffix"):
        argtypes.plot_file(str(tmp_path / "d"))


def test_an_mcap_export_is_named_mcap(tmp_path) -> None:
    assert argtypes.mcap_file(str(tmp_path / "f.mcap"))
    with pytest.raises(argparse.ArgumentTypeError, match=r"is named \*\.mcap"):
        argtypes.mcap_file(str(tmp_path / "f.txt"))


@pytest.mark.parametrize(("argv", "message"), [
    (["demo", "--plot", "{d}/x.png"], "--plot: a plot needs matplotlib: pip install "
                                     "'doa-daemon[plots]'"),
    (["evaluate", "{d}/r.rec", "--plots", "{d}/p"], "--plots: plots needs matplotlib"),
    (["export", "{d}/r.rec", "--mcap", "{d}/x.mcap"], "--mcap: an MCAP export needs "
                                                     "foxglove-sdk: pip install "
                                                     "'doa-daemon[foxglove]'"),
])
def test_a_missing_extra_stops_the_command_before_it_starts(argv, message, tmp_path,
                                                           monkeypatch, capsys) -> None:
    """Item 5: `demo --plot` and `evaluate --plots` without matplotlib ran to the end,
    then failed; now the options are refused as they are parsed."""
    for module in ("matplotlib", "foxglove"):
        monkeypatch.setitem(sys.modules, module, None)     # import raises ImportError
    with pytest.raises(SystemExit) as stop:
        main([a.format(d=tmp_path) for a in argv])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(("argv", "message"), [
    (["export", "{rec}", "--mcap", "/nonexistent/dir/x.mcap"],
     "/nonexistent/dir/x.mcap: cannot write into /nonexistent/dir (no such directory)"),
    (["export", "{rec}", "--mcap", "{d}"], "is named *.mcap"),
    (["export", "{rec}", "--mcap", "{d}/x.txt"], "is named *.mcap"),
    (["demo", "--plot", "/nonexistent/d/x.png"], "cannot write into /nonexistent/d"),
    (["demo", "--plot", "{d}/x.txt"], "matplotlib writes"),
    (["evaluate", "{rec}", "--out", "/nonexistent/d/x.md"], "cannot write into"),
    (["evaluate", "{rec}", "--out", "{d}"], "is a directory, not a file"),
    (["evaluate", "{rec}", "--plots", "{d}/file"], "exists and is not a directory"),
    (["sim", "--throws", "1", "--record", "{d}/file"], "exists and is not a directory"),
])
def test_an_output_that_cannot_be_written_is_refused_at_once(argv, message, tmp_path,
                                                             capsys) -> None:
    """Item 4: `export REC --mcap /nonexistent/dir/x.mcap` was a FileNotFoundError,
    `demo --plot` failed after the whole run."""
    (tmp_path / "file").write_text("")
    rec = tmp_path / "r.rec"
    with pytest.raises(SystemExit) as stop:
        main([a.format(d=tmp_path, rec=rec) for a in argv])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
