"""What keeps the service's loop alive: a defect in a callback is logged once and counted,
not fatal; the collector's pauses are watched.
"""

from __future__ import annotations

import gc
import time

__all__ = ["GcWatch", "LoopGuard"]


class LoopGuard:
    """Runs a loop callback so that a bug in it is logged and counted, not fatal.

    Bad input never raises (every stage counts it instead); an exception here is
    a defect. It is logged with its traceback the first time it occurs at a call
    site, counted every time, and the loop goes on: the 200 Hz stream and the
    frame path must survive a defect in one frame.
    """

    def __init__(self, log) -> None:
        self.log = log
        self.errors: dict[str, int] = {}

    def call(self, site: str, fn, *args) -> bool:
        """Run ``fn(*args)``; False when it raised (logged, counted)."""
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - see the class docstring
            n = self.errors.get(site, 0)
            self.errors[site] = n + 1
            if n == 0:
                self.log.exception("internal_error", site=site)
            return False
        return True


class GcWatch:
    """Freeze the start-up heap out of the collector, and time every collection.

    After the Numba warm-up the heap holds some 170,000 objects (Numba, llvmlite,
    numpy, pymavlink); a full (generation 2) collection walks them all and took
    84 ms here: the loop, the frame path and the 200 Hz stream stall that long.
    ``gc.freeze()`` moves them to a permanent generation that collections skip,
    so a later collection only walks objects created since. The pauses that remain
    are timed (``gc.callbacks``) and reported in the latency log.
    """

    def __init__(self) -> None:
        self.collections = 0
        self.max_pause_ns = 0
        self.pauses_over_1ms = 0
        self._start_ns = 0

    def freeze_startup_heap(self) -> int:
        gc.collect()
        gc.freeze()
        gc.callbacks.append(self._callback)
        return gc.get_freeze_count()

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._start_ns = time.perf_counter_ns()
            return
        pause = time.perf_counter_ns() - self._start_ns
        self.collections += 1
        self.max_pause_ns = max(self.max_pause_ns, pause)
        self.pauses_over_1ms += pause > 1_000_000

    def close(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)
