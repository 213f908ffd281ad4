"""Errors a user can act on: each names the thing that is wrong.

The command line catches :class:`DoaError` and prints its message without a
traceback; everything else is a bug.
"""

from __future__ import annotations


class DoaError(Exception):
    """Base of every error meant for the user rather than the developer."""


class ConfigError(DoaError):
    """A configuration value is wrong: names the file, the key and the reason."""

    def __init__(self, source: str, key: str, reason: str) -> None:
        self.source = source
        self.key = key
        self.reason = reason
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {reason}")


class InputError(DoaError):
    """An input file is unusable: names the file and, where known, the line or offset."""

    def __init__(self, source: str, reason: str, *, line: int | None = None,
                 offset: int | None = None) -> None:
        self.source = source
        self.reason = reason
        self.line = line
        self.offset = offset
        where = source
        if line is not None:
            where += f":{line}"
        if offset is not None:
            where += f" (byte offset {offset})"
        super().__init__(f"{where}: {reason}")
