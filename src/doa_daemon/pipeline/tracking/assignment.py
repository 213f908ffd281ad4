"""Optimal rectangular assignment (shortest augmenting path), in Numba.

Global nearest neighbour association (paper IV-C) needs the assignment of
tracks to candidates of least total cost. This is the Jonker-Volgenant
shortest-augmenting-path method in the form of D. F. Crouse, "On implementing
2D rectangular assignment algorithms", IEEE TAES 52(4), 2016 (the algorithm
behind SciPy's ``linear_sum_assignment``): for each row in turn, a Dijkstra
search over reduced costs c[i, j] - u[i] - v[j] >= 0 finds the cheapest
augmenting path to a free column; the dual variables u, v are then updated so
that the reduced costs stay non-negative, and the path is flipped. The result
is optimal for nr <= nc rows and columns in O(nr^2 nc).

Forbidden pairs carry +inf; a row none of whose columns is finite makes the
problem infeasible (returned as False). The tracker never builds such a
problem: every track row has its own "missed" column.

All work arrays are passed in (sized once by the owner); nothing is allocated.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["AssignmentWork", "solve_assignment"]


class AssignmentWork:
    """Preallocated scratch for :func:`solve_assignment` up to ``max_rows`` x ``max_cols``."""

    __slots__ = ("col4row", "path", "remaining", "row4col", "scanned_cols",
                 "scanned_rows", "shortest", "u", "v")

    def __init__(self, max_rows: int, max_cols: int) -> None:
        self.u = np.zeros(max_rows)
        self.v = np.zeros(max_cols)
        self.shortest = np.zeros(max_cols)
        self.path = np.zeros(max_cols, dtype=np.int64)
        self.col4row = np.zeros(max_rows, dtype=np.int64)
        self.row4col = np.zeros(max_cols, dtype=np.int64)
        self.scanned_rows = np.zeros(max_rows, dtype=np.bool_)
        self.scanned_cols = np.zeros(max_cols, dtype=np.bool_)
        self.remaining = np.zeros(max_cols, dtype=np.int64)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays in :func:`solve_assignment`'s argument order."""
        return (self.col4row, self.row4col, self.u, self.v, self.shortest, self.path,
                self.scanned_rows, self.scanned_cols, self.remaining)


@numba.njit(cache=True)
def solve_assignment(cost: np.ndarray, nr: int, nc: int, col4row: np.ndarray,
                     row4col: np.ndarray, u: np.ndarray, v: np.ndarray,
                     shortest: np.ndarray, path: np.ndarray, scanned_rows: np.ndarray,
                     scanned_cols: np.ndarray, remaining: np.ndarray) -> bool:
    """Least-cost assignment of rows 0..nr-1 to distinct columns of cost[:nr, :nc].

    Needs nr <= nc. On success col4row[i] is row i's column (row4col the
    inverse, -1 for a free column) and True is returned.
    """
    if nr > nc:
        return False
    for i in range(nr):
        u[i] = 0.0
        col4row[i] = -1
    for j in range(nc):
        v[j] = 0.0
        row4col[j] = -1
    for cur_row in range(nr):
        for j in range(nc):
            remaining[j] = nc - j - 1
            shortest[j] = math.inf
            scanned_cols[j] = False
        for i in range(nr):
            scanned_rows[i] = False
        num_remaining = nc
        min_val = 0.0
        sink = -1
        i = cur_row
        while sink == -1:
            scanned_rows[i] = True
            index = -1
            lowest = math.inf
            for it in range(num_remaining):
                j = remaining[it]
                r = min_val + cost[i, j] - u[i] - v[j]
                if r < shortest[j]:
                    path[j] = i
                    shortest[j] = r
                if shortest[j] < lowest or (shortest[j] == lowest and row4col[j] == -1):
                    lowest = shortest[j]
                    index = it
            min_val = lowest
            if index == -1 or not math.isfinite(min_val):
                return False
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            scanned_cols[j] = True
            num_remaining -= 1
            remaining[index] = remaining[num_remaining]
        u[cur_row] += min_val
        for i in range(nr):
            if scanned_rows[i] and i != cur_row:
                u[i] += min_val - shortest[col4row[i]]
        for j in range(nc):
            if scanned_cols[j]:
                v[j] -= min_val - shortest[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            prev = col4row[i]
            col4row[i] = j
            j = prev
            if i == cur_row:
                break
    return True
