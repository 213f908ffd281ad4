"""Periodic timer: absolute deadlines, counted overruns (timing quality is benchmarked)."""

from __future__ import annotations

import asyncio
import time

from doa_daemon.clock import PeriodicTimer


def _run(early_ns: int, busy_ms: float = 0.0, seconds: float = 0.3):
    deadlines, wakes = [], []

    def tick(deadline_ns: int) -> None:
        deadlines.append(deadline_ns)
        wakes.append(time.monotonic_ns())
        if busy_ms and len(deadlines) == 5:
            t_end = time.perf_counter() + busy_ms / 1e3
            while time.perf_counter() < t_end:
                pass

    async def main() -> PeriodicTimer:
        timer = PeriodicTimer(5_000_000, tick, early_ns=early_ns)
        timer.first_ns = time.monotonic_ns() + 5_000_000
        timer.start(timer.first_ns)
        await asyncio.sleep(seconds)
        timer.stop()
        return timer

    return asyncio.run(main()), deadlines, wakes


def test_deadlines_are_on_a_fixed_grid_and_never_early() -> None:
    timer, deadlines, wakes = _run(early_ns=300_000)
    assert timer.uses_timerfd
    # how many ticks a busy machine lets run in 0.3 s is not this test's business:
    # that every one is on the grid and every missed one is counted, is
    assert len(deadlines) >= 3
    steps = [b - a for a, b in zip(deadlines, deadlines[1:])]
    assert all(step % 5_000_000 == 0 and step > 0 for step in steps)
    # a step of k periods means k - 1 ticks were overrun, and each was counted
    skipped_first = (deadlines[0] - timer.first_ns) // 5_000_000
    assert skipped_first + sum(step // 5_000_000 - 1 for step in steps) == timer.overruns
    assert all(w >= d for w, d in zip(wakes, deadlines))


def test_a_blocked_loop_is_counted_as_overruns() -> None:
    timer, deadlines, _ = _run(early_ns=0, busy_ms=23.0)
    assert timer.overruns >= 3
    # the grid continues after the stall: later deadlines stay multiples of the period
    assert all((b - deadlines[0]) % 5_000_000 == 0 for b in deadlines)
