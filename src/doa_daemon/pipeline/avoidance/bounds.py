"""Perception limits of dynamic obstacle avoidance (paper section III, Table I).

For a sensing range R, a lateral acceleration budget a and an end-to-end latency
t_end = t_det + t_avoid, the letter (Mandaokar and Rinner, eqs. 1-2) bounds::

    v_max(R, a, t_end) = max(0, sqrt(2 a R) - a t_end)           (eq. 1)
    t_evade            = sqrt(2 R_sum / a)                        (section III)
    d_crit             = v_rel (t_end + t_evade)                  (eq. 2)

Avoidance is feasible under the model when the trigger distance d_t exceeds d_crit.
Table I evaluates d_crit at v_rel = v_max. Setting d_crit <= R with v_rel = v_max
and s = sqrt(R) gives the quadratic

    s^2 - sqrt(2a) (t_end + t_evade) s + a t_end (t_end + t_evade) >= 0,

whose larger root s+ gives the *minimum sensing range* R_min = s+^2. Above it,
d_crit <= R for every R (3.3 m at a = 10 to 3.7 m at a = 200 m/s^2 in the letter).
Below the smaller root v_max is nearly zero, and that region has no practical use.

Plain ``math``, no Numba: the avoider evaluates d_crit only when its trigger
fires (once per manoeuvre, in its owner), and ``doa-daemon bounds`` stays quick to
start.

CLI: ``doa-daemon bounds [--ranges ...] [--accelerations ...] [--t-end S]
[--r-sum M] [--json]`` (its command line: :mod:`doa_daemon.commands.bounds`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Decimal

__all__ = [
    "BoundsCell",
    "BoundsTable",
    "bounds_table",
    "d_crit_m",
    "format_table",
    "min_sensing_range_m",
    "round_half_up",
    "t_evade_s",
    "v_max_mps",
]


def v_max_mps(range_m: float, accel_mps2: float, t_end_s: float) -> float:
    """Allowable speed v_max = max(0, sqrt(2 a R) - a t_end)  [m/s] (eq. 1)."""
    return max(0.0, math.sqrt(2.0 * accel_mps2 * range_m) - accel_mps2 * t_end_s)


def t_evade_s(r_sum_m: float, accel_mps2: float) -> float:
    """Evade time t_evade = sqrt(2 R_sum / a)  [s]: time to move laterally by R_sum."""
    return math.sqrt(2.0 * r_sum_m / accel_mps2)


def d_crit_m(v_rel_mps: float, t_end_s: float, t_evade: float) -> float:
    """Critical distance d_crit = v_rel (t_end + t_evade)  [m] (eq. 2)."""
    return v_rel_mps * (t_end_s + t_evade)


def min_sensing_range_m(accel_mps2: float, t_end_s: float, r_sum_m: float) -> float:
    """Smallest R above which d_crit(v_max(R)) <= R holds for every range  [m].

    R_min = s+^2, where s+ is the larger root of
    s^2 - sqrt(2a)(t_end + t_evade) s + a t_end (t_end + t_evade) = 0 (module
    docstring). When the discriminant 2a (t_end + t_evade)(t_evade - t_end) is
    negative (t_end > t_evade), the inequality holds at every range and the
    function returns 0.
    """
    t_sum = t_end_s + t_evade_s(r_sum_m, accel_mps2)
    b = math.sqrt(2.0 * accel_mps2) * t_sum
    disc = b * b - 4.0 * accel_mps2 * t_end_s * t_sum
    if disc < 0.0:
        return 0.0
    s_plus = 0.5 * (b + math.sqrt(disc))
    return s_plus * s_plus


@dataclass(frozen=True)
class BoundsCell:
    """One (R, a) entry of Table I."""

    range_m: float
    accel_mps2: float
    v_max_mps: float
    d_crit_m: float


@dataclass(frozen=True)
class BoundsTable:
    """Table I with the minimum sensing range per acceleration budget."""

    t_end_s: float
    r_sum_m: float
    ranges_m: tuple[float, ...]
    accelerations_mps2: tuple[float, ...]
    cells: tuple[tuple[BoundsCell, ...], ...]      # [range][acceleration]
    min_range_m: tuple[float, ...]                 # per acceleration

    def as_dict(self) -> dict[str, object]:
        return {
            "t_end_s": self.t_end_s,
            "r_sum_m": self.r_sum_m,
            "rows": [{"range_m": row[0].range_m,
                      "cells": [{"accel_mps2": c.accel_mps2, "v_max_mps": c.v_max_mps,
                                 "d_crit_m": c.d_crit_m} for c in row]}
                     for row in self.cells],
            "min_range_m": [{"accel_mps2": a, "min_range_m": r}
                            for a, r in zip(self.accelerations_mps2, self.min_range_m,
                                            strict=True)],
        }


def bounds_table(ranges_m: Sequence[float], accelerations_mps2: Sequence[float],
                 t_end_s: float, r_sum_m: float) -> BoundsTable:
    """Table I: v_max and d_crit (at v_rel = v_max) for every (R, a)."""
    cells = []
    for r in ranges_m:
        row = []
        for a in accelerations_mps2:
            v = v_max_mps(r, a, t_end_s)
            row.append(BoundsCell(float(r), float(a), v,
                                  d_crit_m(v, t_end_s, t_evade_s(r_sum_m, a))))
        cells.append(tuple(row))
    mins = tuple(min_sensing_range_m(a, t_end_s, r_sum_m) for a in accelerations_mps2)
    return BoundsTable(float(t_end_s), float(r_sum_m), tuple(float(r) for r in ranges_m),
                       tuple(float(a) for a in accelerations_mps2), tuple(cells), mins)


def round_half_up(value: float, places: int = 2) -> str:
    """``value`` to ``places`` decimals, halves rounded up as in the letter's tables.

    Python's ``format`` rounds halves to even: 9.625 (R = 2, a = 25) would print
    as 9.62 where Table I has 9.63.
    """
    quantum = Decimal(1).scaleb(-places)
    return str(Decimal(repr(value)).quantize(quantum, rounding=ROUND_HALF_UP))


def format_table(table: BoundsTable) -> str:
    """Plain-text Table I, plus a line with the minimum sensing ranges.

    Values are rounded half up to two decimals (:func:`round_half_up`).
    """
    head1 = f"{'Range':>6} {'t_end':>6} " + " ".join(
        f"{'a=' + format(a, 'g'):^15}" for a in table.accelerations_mps2)
    head2 = f"{'(m)':>6} {'(s)':>6} " + " ".join(
        f"{'v_max':>7} {'d_crit':>7}" for _ in table.accelerations_mps2)
    lines = [f"Limits on v_max [m/s] and d_crit [m] (R_sum = {table.r_sum_m:g} m, "
             "v_rel = v_max; paper eqs. 1-2, Table I)", head1, head2]
    for row in table.cells:
        cells = " ".join(f"{round_half_up(c.v_max_mps):>7} {round_half_up(c.d_crit_m):>7}"
                         for c in row)
        lines.append(f"{row[0].range_m:6g} {table.t_end_s:6.3f} {cells}")
    mins = ", ".join(f"{round_half_up(r)} m (a={a:g})" for a, r in
                     zip(table.accelerations_mps2, table.min_range_m, strict=True))
    lines.append(f"Minimum sensing range for d_crit <= R: {mins}")
    return "\n".join(lines) + "\n"


