"""Fixed-budget Gauss-Southwell projection onto half-spaces (paper IV-D, V).

The projection finds the safe acceleration closest to the nominal one::

    minimise   1/2 ||x - x0||^2
    subject to g_j . x >= h_j,   j = 1..m                          (QP)

The rows are the obstacle barriers and the actuator box, each box face a
half-space. Its dual is a bound-constrained concave QP in the multipliers
lambda >= 0, with x(lambda) = x0 + sum_j lambda_j g_j. Hildreth's method
(Hildreth 1957; Censor and Zenios, "Parallel Optimization", 1997, sec. 6.3,
algorithm 6.3.1) maximises it one coordinate at a time. The exact coordinate
maximiser, with relaxation omega in (0, 2), is::

    lambda_j <- max(0, lambda_j + omega (h_j - g_j . x) / ||g_j||^2)
    x        <- x + (lambda_j_new - lambda_j_old) g_j

The Gauss-Southwell rule (Nutini et al., "Coordinate descent converges faster
with the Gauss-Southwell rule than random selection", ICML 2015) takes the
coordinate whose update moves x the most, ``|delta lambda_j| ||g_j||``. That is
the most violated constraint, or an over-satisfied one whose multiplier must be
released. Each iteration is one coordinate step over all m rows, O(m d).

Stopping and the certificate: when no coordinate step exceeds ``tol`` (in the
units of x), x satisfies the KKT conditions of (QP) to ``tol``: primal
feasibility h_j - g_j . x <= tol ||g_j||, lambda >= 0, and complementary slackness.
So it is the QP optimum and matches a QP solver such as OSQP. A fixed budget of
``iterations`` steps (15 in the letter) does not always get there. After the
budget the kernel reports the largest normalised violation ``residual`` =
max_j (h_j - g_j . x)_+ / ||g_j||. When that exceeds ``tol`` the caller must not
use x and falls back to a safe command (:func:`fallback_along`). A feasible
but unconverged x, with residual <= tol and some complementarity left, is safe
but only near-optimal; it is returned with ``converged`` False. An infeasible QP
has an unbounded dual, so Hildreth never converges on it and the residual
stays positive.

All kernels are Numba nopython, allocation-free, and take their work arrays from
the owner.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "LAMBDA_RESET",
    "STATUS_CONVERGED",
    "STATUS_FEASIBLE",
    "STATUS_INFEASIBLE",
    "fallback_along",
    "fallback_within",
    "gauss_southwell",
    "project_command",
]

#: ``gauss_southwell`` status: KKT satisfied to tol (the exact QP optimum).
STATUS_CONVERGED = 0
#: budget exhausted; x feasible to tol (safe, not certified optimal).
STATUS_FEASIBLE = 1
#: budget exhausted; some constraint still violated by more than tol.
STATUS_INFEASIBLE = 2

_TINY_NORM2 = 1e-300   # rows with ||g||^2 below this carry no direction (skipped)
#: warm-start guard: on an infeasible QP the multipliers grow frame after frame
#: (the dual is unbounded); past this they are dropped (a cold start)
LAMBDA_RESET = 1e9


@numba.njit(cache=True)
def gauss_southwell(x0: np.ndarray, g: np.ndarray, h: np.ndarray, m: int,
                    iterations: int, omega: float, tol: float,
                    x: np.ndarray, lam: np.ndarray, gnorm2: np.ndarray,
                    out_stats: np.ndarray, warm: bool = False) -> int:
    """Project ``x0`` onto {x : g[j] . x >= h[j], j < m} (module docstring).

    x0 (d,), g (>= m, d), h (>= m,): the QP. x (d,), lam (>= m,), gnorm2 (>= m,):
    work and output arrays, written. With ``warm`` the multipliers start from
    lam (negative entries are taken as 0), else from zero; the optimum and its
    certificate do not depend on the start. out_stats (3,) receives
    [iterations used, residual, largest remaining coordinate step]. Returns a
    STATUS_* code. Rows with (near) zero normal are skipped; such a row is
    infeasible only when h_j > tol, and then it counts in the residual.
    """
    d = x0.shape[0]
    for i in range(d):
        x[i] = x0[i]
    for j in range(m):
        s = 0.0
        for i in range(d):
            s += g[j, i] * g[j, i]
        gnorm2[j] = s
        if not warm or not (lam[j] > 0.0) or s < _TINY_NORM2:
            lam[j] = 0.0
        else:
            for i in range(d):
                x[i] += lam[j] * g[j, i]
    used = 0
    best = 0.0
    for it in range(iterations + 1):
        # Gauss-Southwell: the coordinate with the largest primal move.
        best = 0.0
        jbest = -1
        dbest = 0.0
        for j in range(m):
            if gnorm2[j] < _TINY_NORM2:
                continue
            viol = h[j]
            for i in range(d):
                viol -= g[j, i] * x[i]
            new = lam[j] + omega * viol / gnorm2[j]
            if new < 0.0:
                new = 0.0
            dl = new - lam[j]
            move = abs(dl) * math.sqrt(gnorm2[j])
            if move > best:
                best = move
                jbest = j
                dbest = dl
        if best <= tol or it == iterations:
            break
        lam[jbest] += dbest
        for i in range(d):
            x[i] += dbest * g[jbest, i]
        used += 1
    residual = 0.0
    for j in range(m):
        viol = h[j]
        for i in range(d):
            viol -= g[j, i] * x[i]
        if gnorm2[j] < _TINY_NORM2:
            r = viol if viol > 0.0 else 0.0
        else:
            r = viol / math.sqrt(gnorm2[j]) if viol > 0.0 else 0.0
        if r > residual:
            residual = r
    out_stats[0] = used
    out_stats[1] = residual
    out_stats[2] = best
    if not (residual == residual):          # NaN guard: never report success
        return STATUS_INFEASIBLE
    if residual > tol:
        return STATUS_INFEASIBLE
    if best <= tol:
        return STATUS_CONVERGED
    return STATUS_FEASIBLE


@numba.njit(cache=True)
def fallback_along(a_nom: np.ndarray, direction: np.ndarray, a_max: float,
                   out: np.ndarray) -> float:
    """Safe command: full authority along ``direction`` inside the box |a_i| <= a_max.

    out = clip(a_nom) + s u with u = direction / ||direction|| and s >= 0 the
    largest step that keeps every component within [-a_max, a_max]: the box's
    farthest reachable point along u from the clipped nominal. Returns s [m/s^2].
    A zero direction gives the clipped nominal (s = 0). Never NaN for finite input.
    (:func:`fallback_within` with the symmetric box; it allocates that box, so the
    frame path calls :func:`fallback_within` itself.)
    """
    box = np.empty((2, 3))
    for i in range(3):
        box[0, i] = -a_max
        box[1, i] = a_max
    return fallback_within(a_nom, direction, box, out)


@numba.njit(cache=True)
def fallback_within(a_nom: np.ndarray, direction: np.ndarray, box: np.ndarray,
                    out: np.ndarray) -> float:
    """:func:`fallback_along` inside the per-axis box box[0, i] <= a_i <= box[1, i] (the
    actuator box tightened by a flight volume): the clipped nominal plus the largest
    step s >= 0 along the unit ``direction`` that stays inside. Returns s [m/s^2]."""
    d = a_nom.shape[0]
    norm = 0.0
    for i in range(d):
        norm += direction[i] * direction[i]
    norm = math.sqrt(norm)
    for i in range(d):
        out[i] = _within(a_nom[i], box[0, i], box[1, i])
    if not (norm > 0.0) or not math.isfinite(norm):
        return 0.0
    s = math.inf
    for i in range(d):
        u = direction[i] / norm
        if u > 0.0:
            lim = (box[1, i] - out[i]) / u
        elif u < 0.0:
            lim = (box[0, i] - out[i]) / u
        else:
            continue
        if lim < s:
            s = lim
    if not math.isfinite(s) or s < 0.0:
        s = 0.0
    for i in range(d):
        out[i] = _within(out[i] + s * direction[i] / norm, box[0, i], box[1, i])
    return s


@numba.njit(cache=True)
def _within(v: float, lo: float, hi: float) -> float:
    return hi if v > hi else (lo if v < lo else v)


@numba.njit(cache=True)
def project_command(a_nom: np.ndarray, g: np.ndarray, h: np.ndarray, m: int, d: int,
                    row_slot: np.ndarray, row_dir: np.ndarray, row_key: np.ndarray,
                    lam_store: np.ndarray, iterations: int, omega: float, tol: float,
                    box: np.ndarray, x0: np.ndarray, x: np.ndarray, lam: np.ndarray,
                    gnorm2: np.ndarray, stats: np.ndarray, a_out: np.ndarray) -> int:
    """The command: a_nom + B u* when the projection succeeds, else the fallback.

    The rows are in the coordinates u of the first ``d`` NED axes (the barrier's
    subspace), so that a = a_nom + (u, 0). x0 (>= d,) must be zero. The
    multipliers are warm-started from ``lam_store[row_key[j]]`` (the previous
    frame's multiplier of the same row: obstacle slot, box face, speed barrier),
    which are then replaced by this frame's, whatever the status. Successive
    frames pose nearly the same QP, so the dual ascent continues across frames
    and the fixed budget goes much further than from zero. Zero ``lam_store``
    for a cold start (the owner does at every new trigger). Multipliers above
    LAMBDA_RESET (an infeasible QP) are dropped. Returns the
    STATUS_* of :func:`gauss_southwell`, or -1 when there are no rows (then
    a_out = a_nom). On STATUS_INFEASIBLE the command is
    :func:`fallback_along` the a-space direction of the most violated obstacle
    row (``row_slot >= 0``), inside the box. If no obstacle row is violated, the
    first obstacle row's direction is used. ``box`` (2, 3): the per-axis bounds
    box[0, i] <= a_i <= box[1, i] (the actuator box |a_i| <= a_max, tightened by a
    flight volume); a_out always lies in it and is finite.
    """
    if m == 0:
        for i in range(3):
            a_out[i] = a_nom[i]
        stats[0] = 0.0
        stats[1] = 0.0
        stats[2] = 0.0
        return -1
    for j in range(m):
        lam[j] = lam_store[row_key[j]]
    status = gauss_southwell(x0[:d], g, h, m, iterations, omega, tol, x[:d], lam,
                             gnorm2, stats, True)
    for k in range(lam_store.shape[0]):
        lam_store[k] = 0.0
    for j in range(m):
        if not (lam[j] <= LAMBDA_RESET):        # also catches NaN
            for k in range(lam_store.shape[0]):
                lam_store[k] = 0.0
            break
        lam_store[row_key[j]] = lam[j]
    if status != STATUS_INFEASIBLE:
        for i in range(3):
            a_out[i] = _within(a_nom[i] + (x[i] if i < d else 0.0), box[0, i], box[1, i])
        return status
    jbest = -1
    worst = 0.0
    first = -1
    for j in range(m):
        if row_slot[j] < 0:
            continue
        if first < 0:
            first = j
        viol = h[j]
        for i in range(d):
            viol -= g[j, i] * x[i]
        if gnorm2[j] > 0.0:
            viol /= math.sqrt(gnorm2[j])
        if viol > worst:
            worst = viol
            jbest = j
    if jbest < 0:
        jbest = first
    if jbest < 0:                    # no obstacle row: the clipped nominal
        for i in range(3):
            a_out[i] = _within(a_nom[i], box[0, i], box[1, i])
    else:
        fallback_within(a_nom, row_dir[jbest], box, a_out)
    return status
