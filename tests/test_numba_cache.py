"""The Numba cache directory is keyed by the package's sources."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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
    k4 = _numba_cache.source_key()
    assert len({k1, k2, k3}) == 3 and k4 == k3 and all(len(k) == 16 for k in (k1, k2, k3))


def test_every_module_that_uses_numba_is_in_the_key() -> None:
    package = Path(_numba_cache.__file__).resolve().parent
    covered = set(_numba_cache.kernel_sources())
    users = {p for p in package.rglob("*.py")
             if p.name != "__init__.py" and ("import numba" in p.read_text()
                                             or "from numba" in p.read_text())}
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
