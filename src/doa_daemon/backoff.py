"""The reopening rule of every port the service holds: the radar's data UART, PX4's
link and the relay's endpoint to the user's application.

A failed open (or a lost port) is retried after ``min_s``, the delay doubling at each
failure up to ``max_s`` (``daemon.reopen_backoff_min_s`` / ``_max_s``); an outage is said
once, when it begins, however many retries it takes; an open ends it and resets the
delay. Time is the caller's: this only says how long to wait.
"""

from __future__ import annotations

__all__ = ["Backoff"]


class Backoff:
    """Exponential retry delays of one port, and whether an outage is under way."""

    def __init__(self, min_s: float, max_s: float) -> None:
        self.min_s = min_s
        self.max_s = max_s
        self.delay_s = min_s       # the wait before the next try
        self.failing = False       # an outage is under way (it has been said)

    def failed(self) -> tuple[float, bool]:
        """A try failed (or the port was lost): (the wait before the next try, whether
        this failure begins an outage, the one to log)."""
        begins = not self.failing
        self.failing = True
        delay = self.delay_s
        self.delay_s = min(self.delay_s * 2.0, self.max_s)
        return delay, begins

    def opened(self) -> None:
        """The port is open: the outage, if any, is over."""
        self.failing = False
        self.delay_s = self.min_s
