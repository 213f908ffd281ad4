"""Key Numba's on-disk cache by the package's sources, so it can never go stale.

Numba's ``cache=True`` revalidates a cached kernel against the timestamp of the
kernel's *own* file only. A kernel that inlines a callee or a constant from
another module keeps its old machine code after that module changes: a silent
wrong result (it happened during development). Here the cache directory gets a
sub-directory named after a hash of every ``.py`` file of the package, so any
change to a kernel's source starts a fresh cache, and the previous one is never read.
The key covers every module that defines a kernel and every package module those
import (:data:`KERNEL_SOURCES`; a test checks that every module importing Numba is
covered), not the I/O and wiring modules, whose edits cannot change machine code.

Runs from ``doa_daemon/__init__.py``, before any kernel is defined. The base
directory is ``$NUMBA_CACHE_DIR`` (the systemd unit sets
``/var/cache/doa-daemon/numba``) or ``$XDG_CACHE_HOME/doa-daemon/numba``
(default ``~/.cache``), whatever the entry point (``make``, the venv's script,
``python -m doa_daemon``). Old keyed directories are left for the administrator:
two versions may run side by side.

**One cache for every install.** Numba files a kernel's machine code under a hash
of its source file's absolute directory, so a second install of the same sources
(the wheel, another clone) found this module's "compiled" markers but none of
Numba's files, and compiled everything again, silently, on first use. Here a
kernel of this package is filed under its path *inside the package*
(``<keyed>/doa_daemon/pipeline/...``) and checked against a SHA-256 of its
source (:class:`_PackageLocator`, put first in Numba's locator list when Numba
loads): every install of the same sources shares the one compile, and the
markers tell the truth for all of them.

A base that cannot be written (a read-only ``$NUMBA_CACHE_DIR``) would make Numba
fall back silently to its own per-file cache next to the sources, the one that
goes stale. So the keyed directory is created and tested here; when that fails
the run uses a keyed directory in a fresh temporary base instead (removed at
exit) and :data:`PROBLEM` says why, for the CLI to print.

:mod:`doa_daemon._numba_policy` (how Numba compiles our kernels: fewer
specialisations, cheaper optimisation of callees, no unused wrappers) is installed
the moment Numba finishes importing (or at once if it already has), so commands
that never touch Numba do not pay for importing it. Its source is part of the key:
it decides the machine code.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib.abc
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

from doa_daemon import _numba_policy

_PACKAGE = Path(__file__).resolve().parent
#: Why the configured cache directory could not be used ("" when it could).
PROBLEM = ""

#: Globs (relative to the package) of the sources compiled kernels can depend on.
#: In ``sim/`` only the vehicle model has kernels (and imports nothing of ours): the
#: simulators around it (hil, sitl, demo) are wiring, and editing them must not
#: throw the whole cache away.
KERNEL_SOURCES = ("pipeline/**/*.py", "sim/vehicle.py", "radar_tlv.py", "config.py",
                  "errors.py", "_numba_cache.py", "_numba_policy.py")


def kernel_sources() -> list[Path]:
    return sorted({p for pattern in KERNEL_SOURCES for p in _PACKAGE.glob(pattern)})


def source_key() -> str:
    """16 hex digits of SHA-256 over the kernel sources (paths and contents)."""
    digest = hashlib.sha256()
    for path in kernel_sources():
        digest.update(str(path.relative_to(_PACKAGE)).encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def configure() -> str:
    """Point Numba at ``<base>/<source key>``; returns that directory.

    The base is ``$NUMBA_CACHE_DIR``, unless that is already the keyed directory a
    parent process set up (then its ``$DOA_NUMBA_CACHE_BASE``), else the user cache.
    """
    key = source_key()
    inherited_base = os.environ.get("DOA_NUMBA_CACHE_BASE", "")
    given = os.environ.get("NUMBA_CACHE_DIR", "")
    if given and not (inherited_base and given == os.path.join(inherited_base, key)):
        base = given
    elif inherited_base:
        base = inherited_base
    else:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                                ".cache")
        base = os.path.join(xdg, "doa-daemon", "numba")
    # Remember the base, so a child process (which inherits NUMBA_CACHE_DIR) keys
    # from the same base rather than nesting one key inside another.
    os.environ["DOA_NUMBA_CACHE_BASE"] = base
    keyed = os.path.join(base, key)
    global PROBLEM
    PROBLEM = _unwritable(keyed)
    if PROBLEM:
        PROBLEM = f"{base}: {PROBLEM}"
        base = tempfile.mkdtemp(prefix="doa-numba-")
        atexit.register(shutil.rmtree, base, True)
        os.environ["DOA_NUMBA_CACHE_BASE"] = base
        keyed = os.path.join(base, key)
        os.makedirs(keyed)
    os.environ["NUMBA_CACHE_DIR"] = keyed
    _install_policy_with_numba()
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:  # numba imported first: its config was read already
        numba_config.CACHE_DIR = keyed
    return keyed


def _unwritable(directory: str) -> str:
    """"" when ``directory`` exists (or was created) and takes a file; else why not."""
    try:
        os.makedirs(directory, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as exc:
        return exc.strerror or str(exc)
    return ""


def _install_policy_with_numba() -> None:
    """:func:`_with_numba` now if Numba is loaded, else right after it loads."""
    if "numba" in sys.modules:
        _with_numba()
    elif not any(isinstance(f, _AfterNumba) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterNumba())


def _with_numba() -> None:
    """What this package changes in Numba: its compile policy and its cache locator."""
    _numba_policy.install()
    install_locator()


_LOCATOR: list[type] = []   # the locator class, made once Numba is importable


def install_locator() -> type:
    """Put :class:`_PackageLocator` first in Numba's cache locators (once); returns it."""
    from numba.core import caching

    if not _LOCATOR:
        _LOCATOR.append(_make_locator(caching))
    # numba >= 0.61 names it CacheImpl, before _CacheImpl
    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    locators = impl._locator_classes
    if _LOCATOR[0] not in locators:
        locators.insert(0, _LOCATOR[0])
    return _LOCATOR[0]


def _make_locator(caching) -> type:
    class _PackageLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        """A kernel of this package, under ``NUMBA_CACHE_DIR``: filed by its path inside
        the package and stamped with its source's SHA-256, so that any install of the
        same sources finds it (module docstring)."""

        def __init__(self, py_func, py_file) -> None:
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            inside = Path(py_file).resolve().parent.relative_to(_PACKAGE)
            from numba.core import config

            self._cache_path = os.path.join(config.CACHE_DIR, _PACKAGE.name, *inside.parts)

        def get_cache_path(self) -> str:
            return self._cache_path

        def get_source_stamp(self) -> str:
            return hashlib.sha256(Path(self._py_file).read_bytes()).hexdigest()

        @classmethod
        def from_function(cls, py_func, py_file):
            from numba.core import config

            if not config.CACHE_DIR or not Path(py_file).resolve().is_relative_to(_PACKAGE):
                return None
            return super().from_function(py_func, py_file)

    return _PackageLocator


class _AfterNumba(importlib.abc.MetaPathFinder):
    """Finds nothing itself: wraps the loading of ``numba`` to install the policy after."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "numba":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec("numba")
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_install(module) -> None:
            exec_module(module)
            _with_numba()

        spec.loader.exec_module = exec_then_install
        return spec
