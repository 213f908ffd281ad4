"""argparse value types for the command line: numbers that must make sense, and
files a command will write.

Each number type rejects what the configuration would reject for the same quantity
(zero, negative, NaN, infinite) with a message naming the value, so a bad option
fails as clearly as a bad configuration key. The output types check, when the
options are parsed and so before any work starts, that the path can be written
(:func:`output_file`, :func:`output_dir`), that its format is one the writer
knows, and that the optional extra that writes it is installed
(:func:`plot_file`, :func:`plot_dir`, :func:`mcap_file`).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

__all__ = ["LazyChoices", "factor_at_least_one", "mcap_file", "non_negative_float",
           "output_dir", "output_file", "plot_dir", "plot_file", "positive_float",
           "positive_int"]


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} is not > 0")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _number(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text} is not >= 0")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def factor_at_least_one(text: str) -> float:
    """A finite factor >= 1 (how many times slower, say)."""
    value = _number(text)
    if not value >= 1.0:
        raise argparse.ArgumentTypeError(f"{text} must be a finite number >= 1")
    return value


def _unwritable_dir(path: Path) -> str | None:
    """Why files cannot be created in the directory ``path`` (None: they can)."""
    if not path.exists():
        return "no such directory"
    if not path.is_dir():
        return "not a directory"
    if not os.access(path, os.W_OK | os.X_OK):
        return "not writable"
    return None


def output_file(text: str) -> str:
    """A file to write: not a directory, in an existing directory that can be written."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory, not a file")
    parent = path.parent
    reason = _unwritable_dir(parent)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"{text}: cannot write into {parent} ({reason})")
    return text


def output_dir(text: str) -> str:
    """A directory to write into: an existing writable one, or one that can be created
    (its nearest existing ancestor is a writable directory)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory")
    ancestor = path
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    reason = _unwritable_dir(ancestor)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"{text}: cannot write there ({ancestor}: {reason})")
    return text


def _extra(extra: str, what: str) -> None:
    from doa_daemon.extras import missing

    reason = missing(extra, what)
    if reason is not None:
        raise argparse.ArgumentTypeError(reason)


def plot_file(text: str) -> str:
    """An image matplotlib writes (the extra ``plots``): its suffix a format it knows."""
    _extra("plots", "a plot")
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(text).suffix.lower().lstrip(".")
    if suffix not in formats:
        raise argparse.ArgumentTypeError(
            f"{text}: matplotlib writes {', '.join('.' + f for f in sorted(formats))}, "
            f"not {'.' + suffix if suffix else 'a file without a suffix'}")
    return output_file(text)


def plot_dir(text: str) -> str:
    """A directory for matplotlib's plots (the extra ``plots``)."""
    _extra("plots", "plots")
    return output_dir(text)


def mcap_file(text: str) -> str:
    """An MCAP file written with the foxglove-sdk (the extra ``foxglove``)."""
    _extra("foxglove", "an MCAP export")
    if Path(text).suffix.lower() != ".mcap":
        raise argparse.ArgumentTypeError(f"{text}: an MCAP file is named *.mcap")
    return output_file(text)


class LazyChoices:
    """The keys of a mapping that lives in a module imported only when argparse needs
    them (the option is given, or help is shown), so that building the command line
    imports no numpy. Give the option a ``metavar``: argparse formats the choices of
    an option without one when the option is added."""

    def __init__(self, module: str, mapping: str, *, sort: bool = False) -> None:
        self._module, self._mapping, self._sort = module, mapping, sort

    def _keys(self) -> list[str]:
        import importlib

        keys = list(getattr(importlib.import_module(self._module), self._mapping))
        return sorted(keys) if self._sort else keys

    def __contains__(self, value: object) -> bool:
        return value in self._keys()

    def __iter__(self):
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())
