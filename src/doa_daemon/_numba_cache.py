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
(default ``~/.cache``). Old keyed directories are left for ``make clean`` or the
administrator: two versions may run side by side.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent

#: Globs (relative to the package) of the sources compiled kernels can depend on.
KERNEL_SOURCES = ("pipeline/**/*.py", "sim/**/*.py", "radar_tlv.py", "config.py",
                  "errors.py", "_numba_cache.py")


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
    os.environ["NUMBA_CACHE_DIR"] = keyed
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:  # numba imported first: its config was read already
        numba_config.CACHE_DIR = keyed
    return keyed
