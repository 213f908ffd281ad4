"""The optional extras (pyproject's ``[project.optional-dependencies]``), checked before
the work that needs them starts.

    require("plots", "--plot")     # DoaError: "--plot needs matplotlib: pip install ..."

A command checks its extras when its options are parsed (:mod:`doa_daemon.argtypes`),
so a missing one stops it at once, not after a run of minutes.
"""

from __future__ import annotations

import importlib

from doa_daemon.errors import DoaError

__all__ = ["EXTRAS", "missing", "require"]

#: extra -> (the module it provides, the package that provides it)
EXTRAS = {"plots": ("matplotlib", "matplotlib"), "foxglove": ("foxglove", "foxglove-sdk")}


def missing(extra: str, what: str) -> str | None:
    """Why ``what`` cannot run without the extra (None when it is installed)."""
    module, package = EXTRAS[extra]
    try:
        importlib.import_module(module)
    except ImportError:
        return f"{what} needs {package}: pip install 'doa-daemon[{extra}]'"
    return None


def require(extra: str, what: str) -> None:
    """A :class:`DoaError` naming ``what`` and the install command when the extra is
    missing."""
    reason = missing(extra, what)
    if reason is not None:
        raise DoaError(reason)
