"""Which tracks may start a manoeuvre: a track's evidence comes from trusted frames.

A frame may start a manoeuvre when its static world agrees with the ego state (it is
*trusted*) and it did not wait too long (``may_start``, :mod:`doa_daemon.pipeline.detection.ego_motion`,
:class:`~doa_daemon.frame_wait.FrameWait`). That alone would let such a frame start
one through a track: a scatterer of the static world that a stale ego pose made into a
fast track, updated frame after frame while the check distrusted them, fires in the
first frame the check agrees with again (the recorded flight against real PX4, 55.3 s:
a track of 11 hits, 10 of them from distrusted frames, moving at 8 m/s). Its velocity
is the untrusted frames' making; one more update does not undo it.

So each track carries a debt, by its id (a re-identified track keeps its own):

    updated on an untrusted frame:   debt = n_trusted
    updated on a trusted frame:      debt = max(debt - 1, 0)

and it may start a manoeuvre (make a new threat) only when its debt is 0 on a frame
that may: after ``n_trusted`` updates on trusted frames since its last untrusted one.
A track born and kept on trusted frames never owes anything, so a ball is handled
exactly as before. ``table`` (R, 4) keeps (id, hits, debt, t_touched) per id, R >= the
track slots, the longest untouched row giving way when full; ids are never reused.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["N_TABLE_COLS", "reset_table", "trusted_slots"]

_ID, _HITS, _DEBT, _TOUCHED = range(4)
N_TABLE_COLS = 4


@numba.njit(cache=True)
def reset_table(table: np.ndarray) -> None:
    """Forget every track (id -1: a free row)."""
    for r in range(table.shape[0]):
        table[r, _ID] = -1.0
        table[r, _HITS] = 0.0
        table[r, _DEBT] = 0.0
        table[r, _TOUCHED] = -np.inf


@numba.njit(cache=True)
def _row_of(table: np.ndarray, track_id: int) -> int:
    """The row of ``track_id``, else a free row, else the longest untouched one."""
    free = -1
    oldest = 0
    for r in range(table.shape[0]):
        rid = table[r, _ID]
        if rid == track_id:
            return r
        if free < 0 and rid == -1.0:
            free = r
        if table[r, _TOUCHED] < table[oldest, _TOUCHED]:
            oldest = r
    return free if free >= 0 else oldest


@numba.njit(cache=True)
def trusted_slots(t_s: float, status: np.ndarray, track_id: np.ndarray, hits: np.ndarray,
                  trusted: bool, may_start: bool, n_trusted: int, table: np.ndarray,
                  allowed: np.ndarray) -> None:
    """``allowed[i]`` = 1 when slot i's track may start a manoeuvre in this frame (module
    docstring), else 0; a track is updated in this frame when its hits changed.

    ``trusted``: the frame's static world agreed with the ego state (its updates pay
    off a debt; else they make one); ``may_start``: this frame may start a manoeuvre
    at all (also False for a frame that waited too long, whose updates are late but
    not wrong: they make no debt).
    """
    for i in range(status.shape[0]):
        allowed[i] = 0
        if status[i] == 0:
            continue
        tid = int(track_id[i])
        r = _row_of(table, tid)
        if table[r, _ID] != float(tid):     # a track not seen before
            table[r, _ID] = float(tid)
            table[r, _HITS] = -1.0
            table[r, _DEBT] = 0.0
        if float(hits[i]) != table[r, _HITS]:
            if trusted:
                table[r, _DEBT] = max(table[r, _DEBT] - 1.0, 0.0)
            else:
                table[r, _DEBT] = float(n_trusted)
            table[r, _HITS] = float(hits[i])
        table[r, _TOUCHED] = t_s
        if may_start and table[r, _DEBT] == 0.0:
            allowed[i] = 1
