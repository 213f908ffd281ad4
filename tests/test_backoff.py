"""The reopening rule every port of the service follows (backoff.py)."""

from __future__ import annotations

from doa_daemon.backoff import Backoff


def test_the_delay_doubles_to_the_limit_and_an_outage_is_said_once() -> None:
    b = Backoff(0.5, 3.0)
    assert [b.failed() for _ in range(5)] == [(0.5, True), (1.0, False), (2.0, False),
                                             (3.0, False), (3.0, False)]


def test_an_open_ends_the_outage_and_resets_the_delay() -> None:
    b = Backoff(0.5, 3.0)
    b.failed()
    b.failed()
    b.opened()
    assert not b.failing
    assert b.failed() == (0.5, True)      # a new outage, said again
