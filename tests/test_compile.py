"""``doa-daemon compile``: groups compiled once, in parallel, visibly; then quiet."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from doa_daemon import compile as kernels
from doa_daemon.config import Config

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _run(code: str, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "DOA_NUMBA_CACHE_BASE": "",
           "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=240)


COMPILE = ("import json, sys; from doa_daemon.config import Config; "
           "from doa_daemon.compile import compile_kernels; "
           "r = compile_kernels(Config(), groups={groups!r}, jobs={jobs}); "
           "print(json.dumps([[g.group, g.kernels, g.functions, g.error] for g in r.results]))")


def test_a_cold_cache_compiles_with_progress_then_a_warm_one_is_quiet(tmp_path) -> None:
    first = _run(COMPILE.format(groups=("statistics",), jobs=1), tmp_path)
    assert first.returncode == 0, first.stderr
    lines = first.stderr.splitlines()
    # the first thing said is what is about to happen, before anything compiles
    assert lines[0].startswith("doa-daemon: compiling the Numba kernels (1 group: statistics")
    assert "statistics: 1 kernel (pipeline.latency._bank_record)" in first.stderr
    (group, names, functions, error) = json.loads(first.stdout)[0]
    assert group == "statistics" and names == ["pipeline.latency._bank_record"]
    assert functions >= 1 and not error
    second = _run(COMPILE.format(groups=("statistics",), jobs=1), tmp_path)
    assert second.returncode == 0 and second.stderr == "" and json.loads(second.stdout) == []


def test_groups_compile_in_worker_processes_at_once(tmp_path) -> None:
    result = _run(COMPILE.format(groups=("statistics", "vehicle"), jobs=2), tmp_path)
    assert result.returncode == 0, result.stderr
    assert "2 processes" in result.stderr.splitlines()[0]
    # the longer share in the calling process itself, the other in a worker
    assert "compiling vehicle (this process)" in result.stderr
    assert "compiling statistics (process " in result.stderr
    done = {g: (names, error) for g, names, _, error in json.loads(result.stdout)}
    assert done == {"statistics": (["pipeline.latency._bank_record"], ""),
                    "vehicle": (["sim.vehicle._advance"], "")}
    marked = sorted(p.name for p in tmp_path.glob("*/doa-compiled/*"))
    assert marked == ["statistics", "vehicle"]


def test_a_marker_from_another_host_does_not_count(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    marker = tmp_path / "doa-compiled" / "parser"
    marker.parent.mkdir()
    marker.write_text(json.dumps({"numba": "0.0", "python": "0", "cpu": "other"}))
    assert kernels.cached_groups(["parser"]) == []
    marker.write_text(kernels._host_tag())
    assert kernels.cached_groups(["parser"]) == ["parser"]


def test_compile_events_names_the_top_level_kernels() -> None:
    import numba

    @numba.njit
    def callee(x):
        return x + 1.0

    @numba.njit
    def kernel(x):
        return callee(x) * 2.0

    with kernels.compile_events() as seen:
        assert kernel(1.0) == 4.0
    assert len(seen.kernels) == 1 and seen.kernels[0].endswith("kernel")
    assert seen.functions == 2          # the kernel and its callee


def test_a_failing_worker_is_reported_not_raised(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    report = kernels.compile_kernels(Config(), groups=("nonexistent", "other"), jobs=2,
                                     stream=None)
    assert not report.ok
    assert all("unknown kernel group" in r.error for r in report.results)


def test_the_command_compiles_then_reports_the_warm_start(capsys) -> None:
    from doa_daemon.cli import main

    assert main(["compile"]) == 0
    err = capsys.readouterr().err
    assert "kernels ready in" in err and "the service loads them in" in err
    assert "were not in the cache" not in err


@pytest.mark.parametrize("argv", [["compile", "--jobs", "0"], ["compile", "--jobs", "x"]])
def test_jobs_must_be_a_positive_integer(argv, capsys) -> None:
    from doa_daemon.cli import main

    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2 and "--jobs" in capsys.readouterr().err


def test_the_groups_are_shared_out_evenly_and_each_once() -> None:
    shares = kernels.partition(kernels.SERVICE_GROUPS + kernels.SIM_GROUPS, 2)
    assert sorted(g for share in shares for g in share) == sorted(
        kernels.SERVICE_GROUPS + kernels.SIM_GROUPS)
    assert shares[0][0] == "tracking" and shares[1][0] == "avoidance"   # longest first
    assert len(kernels.partition(["parser"], 4)) == 1                 # no idle process
    assert [len(s) for s in kernels.partition(list(kernels.SERVICE_GROUPS), 8)] == [1] * 5
