"""The Numba cache directory is keyed by the package's sources."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from doa_daemon import _numba_cache


def test_key_changes_with_any_source(tmp_path, monkeypatch) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "pipeline").mkdir(parents=True)
    (pkg / "config.py").write_text("X = 1\n")
    (pkg / "pipeline" / "b.py").write_text("Y = 2\n")
    monkeypatch.setattr(_numba_cache, "_PACKAGE", pkg)
    k1 = _numba_cache.source_key()
    (pkg / "pipeline" / "b.py").write_text("Y = 3\n")
    k2 = _numba_cache.source_key()
    (pkg / "pipeline" / "b.py").rename(pkg / "pipeline" / "c.py")
    k3 = _numba_cache.source_key()
    (pkg / "daemon.py").write_text("Z = 4\n")   # wiring code: no effect on kernels
    (pkg / "sim").mkdir()
    (pkg / "sim" / "sitl.py").write_text("W = 5\n")
    k4 = _numba_cache.source_key()
    (pkg / "sim" / "vehicle.py").write_text("V = 6\n")    # the vehicle model's kernel
    k5 = _numba_cache.source_key()
    assert len({k1, k2, k3, k5}) == 4 and k4 == k3
    assert all(len(k) == 16 for k in (k1, k2, k3, k5))


def test_every_module_that_defines_kernels_is_in_the_key() -> None:
    """A module that compiles code (njit, jit, structref) must key the cache; one that
    only listens to Numba's events (compile.py) need not."""
    package = Path(_numba_cache.__file__).resolve().parent
    covered = set(_numba_cache.kernel_sources())
    users = {p for p in package.rglob("*.py")
             if p.name != "__init__.py" and any(word in p.read_text() for word in
                                                ("njit", "numba.jit", "structref"))}
    assert users and users <= covered, sorted(str(p) for p in users - covered)


def test_child_processes_key_from_the_same_base(tmp_path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "DOA_NUMBA_CACHE_BASE": ""}
    code = "import doa_daemon, os; print(os.environ['NUMBA_CACHE_DIR'])"
    src = str(Path(__file__).resolve().parents[1] / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True).stdout.strip()
    assert Path(first).parent == tmp_path
    env2 = {**env, "NUMBA_CACHE_DIR": first, "DOA_NUMBA_CACHE_BASE": str(tmp_path)}
    second = subprocess.run([sys.executable, "-c", code], env=env2, capture_output=True,
                            text=True, check=True).stdout.strip()
    assert second == first  # not nested


def test_an_explicit_cache_dir_for_a_child_wins_over_the_inherited_base(tmp_path) -> None:
    code = "import doa_daemon, os; print(os.environ['NUMBA_CACHE_DIR'])"
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "DOA_NUMBA_CACHE_BASE": str(tmp_path / "parent"),
           "NUMBA_CACHE_DIR": str(tmp_path / "fresh")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert Path(out).parent == tmp_path / "fresh"


def test_an_unwritable_cache_dir_falls_back_to_a_keyed_temporary_one(tmp_path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(blocker / "numba"), "DOA_NUMBA_CACHE_BASE": "",
           "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = ("import doa_daemon, os; from doa_daemon import _numba_cache as c; "
            "print(os.environ['NUMBA_CACHE_DIR']); print(c.PROBLEM)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.splitlines()
    used, problem = Path(out[0]), out[1]
    assert str(blocker) in problem and "a-file" not in str(used)
    assert used.name == _numba_cache.source_key()       # still keyed by the sources
    assert not used.exists()                            # removed at exit
    # the command line says so, once, naming the variable
    cli = subprocess.run([sys.executable, "-m", "doa_daemon", "--replay", str(tmp_path / "x")],
                         env=env, capture_output=True, text=True)
    assert cli.returncode == 2
    assert "warning: cannot use the Numba cache" in cli.stderr and "NUMBA_CACHE_DIR" in cli.stderr


# ------------------------------------------------ issue 21 item 1: one cache, any install
def _installed_twice(dist: Path, tmp_path: Path) -> list[Path]:
    """The wheel installed twice, in two places (as the wheel and another clone are)."""
    (wheel,) = dist.glob("*.whl")
    targets = []
    for name in ("first", "second"):
        target = tmp_path / name
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                        "--no-index", "--target", str(target), str(wheel)], check=True,
                       timeout=120)
        targets.append(target)
    return targets


def _from(target: Path, *argv: str, **kw) -> subprocess.Popen:
    """``python -m doa_daemon ARGV`` of the install in ``target``, on this session's
    cache base (which ``make test`` compiled: the sources are the same)."""
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.Popen([sys.executable, "-m", "doa_daemon", *argv], env=env,
                            cwd=target, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


@pytest.fixture(scope="module")
def two_installs(dist, tmp_path_factory) -> list[Path]:
    first, second = _installed_twice(dist, tmp_path_factory.mktemp("installs"))
    # the first install compiles whatever the cache lacks, with progress
    proc = _from(first, "compile")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "doa_daemon/__init__.py" not in err   # no traceback
    return [first, second]


def test_a_second_install_loads_the_first_ones_kernels(two_installs) -> None:
    """The wheel installed elsewhere compiles nothing: Numba's files are found by their
    path inside the package and their source's hash, not the install's absolute path
    (before, its markers said "compiled" while Numba compiled everything silently)."""
    first, second = two_installs
    proc = _from(second, "compile")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "groups already cached" in err and "compiling" not in err, err
    assert "were not in the cache and compiled now" not in err, err
    probe = ("import doa_daemon, sys; print(doa_daemon.__file__); "
             "print(doa_daemon.NUMBA_CACHE_DIR)")
    paths = {}
    for target in two_installs:
        result = subprocess.run([sys.executable, "-c", probe], capture_output=True,
                                text=True, check=True, cwd=target,
                                env={**os.environ, "PYTHONPATH": str(target)})
        module, cache = result.stdout.split()
        assert Path(module).is_relative_to(target)
        paths[target] = cache
    assert paths[first] == paths[second] == os.environ["NUMBA_CACHE_DIR"]
    assert list(Path(paths[first]).glob("doa_daemon/pipeline/*.nbi"))   # by package path


@pytest.mark.timing
def test_a_second_install_replays_its_first_line_within_3_s(two_installs) -> None:
    """Issue 21's figure: the second install's first replay line within 3 s (it was
    110 s of silence on a loaded machine)."""
    import time

    sample = "doa_daemon/data/sample-throw.tlv"
    t0 = time.monotonic()
    proc = _from(two_installs[1], "--replay", sample)
    first_line = proc.stdout.readline()
    elapsed = time.monotonic() - t0
    proc.communicate(timeout=120)
    assert first_line.startswith("replay ") and elapsed < 3.0, (first_line, elapsed)
