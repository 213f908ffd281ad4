"""Absolute-deadline periodic ticks for the event loop.

asyncio's own timers sleep in ``epoll_wait`` with a millisecond timeout, rounded
up: a 200 Hz task built on ``asyncio.sleep`` wakes up to 1 ms late and drifts. A
Linux ``timerfd`` armed with an absolute CLOCK_MONOTONIC deadline and a fixed
interval instead becomes readable at the deadline itself (the kernel's hrtimer),
and the loop wakes on the fd at once. Reading it returns how many periods elapsed,
so a late tick is *counted* (``overruns``) rather than silently merged.

Where the platform's wake-up latency is itself too large (a virtual machine's
idle vCPU wakes 0.1-0.6 ms late), ``early_ns`` arms the timer that much before
each deadline and the callback spins the rest of the way: it costs
``early_ns / period`` of a core and delays other callbacks by at most ``early_ns``.

``time.monotonic_ns()`` reads the same clock, so tick times and frame arrival
times are directly comparable. Where timerfd is unavailable (non-Linux), the
timer falls back to ``loop.call_at`` on absolute deadlines (no drift, ~1 ms jitter).
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import struct
import time
from collections.abc import Callable

__all__ = ["PeriodicTimer"]

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = getattr(os, "O_CLOEXEC", 0o2000000)
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc():
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        lib.timerfd_create  # noqa: B018 - probe that the symbol exists
        lib.timerfd_settime  # noqa: B018
        return lib
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def _timerfd(first_ns: int, period_ns: int) -> int | None:
    """A non-blocking timerfd expiring at ``first_ns`` and every ``period_ns`` after."""
    if _LIBC is None:
        return None
    fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    if fd < 0:
        return None
    spec = _Itimerspec(_Timespec(period_ns // 1_000_000_000, period_ns % 1_000_000_000),
                       _Timespec(first_ns // 1_000_000_000, first_ns % 1_000_000_000))
    if _LIBC.timerfd_settime(fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
        os.close(fd)
        return None
    return fd


class PeriodicTimer:
    """Calls ``callback(deadline_ns)`` every ``period_ns`` on absolute deadlines.

    ``deadline_ns`` is the tick's scheduled time (t0 + k * period), not the wake-up
    time, so the work done in a tick is on a drift-free grid. ``overruns`` counts
    periods that passed without their own callback (the loop was busy too long).
    """

    def __init__(self, period_ns: int, callback: Callable[[int], None],
                 early_ns: int = 0) -> None:
        if period_ns <= 0:
            raise ValueError("period must be positive")
        if not 0 <= early_ns < period_ns:
            raise ValueError("early_ns must lie in [0, period)")
        self.period_ns = period_ns
        self.early_ns = early_ns
        self.callback = callback
        self.overruns = 0
        self.ticks = 0
        self._fd: int | None = None
        self._handle: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._next_ns = 0
        self.uses_timerfd = False

    def start(self, first_ns: int | None = None) -> None:
        self._loop = asyncio.get_running_loop()
        now = time.monotonic_ns()
        self._next_ns = first_ns if first_ns is not None else now + self.period_ns
        self._fd = _timerfd(self._next_ns - self.early_ns, self.period_ns)
        if self._fd is not None:
            self.uses_timerfd = True
            self._loop.add_reader(self._fd, self._on_timerfd)
        else:
            self._schedule()

    def stop(self) -> None:
        if self._fd is not None and self._loop is not None:
            self._loop.remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None

    def _on_timerfd(self) -> None:
        try:
            expirations = struct.unpack("=Q", os.read(self._fd, 8))[0]
        except BlockingIOError:
            return
        if expirations > 1:
            self.overruns += expirations - 1
        self._next_ns += expirations * self.period_ns
        self._fire(self._next_ns - self.period_ns)

    def _schedule(self) -> None:
        # loop.time() is time.monotonic() on the default loop: same clock as monotonic_ns.
        when = (self._next_ns - self.early_ns) / 1e9
        self._handle = self._loop.call_at(when, self._on_call_at)

    def _on_call_at(self) -> None:
        now = time.monotonic_ns()
        late = (now - self._next_ns) // self.period_ns if now > self._next_ns else 0
        if late > 0:
            self.overruns += late
            self._next_ns += late * self.period_ns
        deadline = self._next_ns
        self._next_ns += self.period_ns
        self._schedule()
        self._fire(deadline)

    def _fire(self, deadline_ns: int) -> None:
        if self.early_ns:
            while time.monotonic_ns() < deadline_ns:
                pass
        self.ticks += 1
        self.callback(deadline_ns)
