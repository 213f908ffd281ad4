"""The barrier's half-spaces: one row per obstacle and per face of the flight volume.

An obstacle's row n . a >= n . a_nom + min(cap, a_req a_max / a_lat) (the
barrier's module docstring derives it), the no-return row, and, with a flight
volume, the braking barrier of each face (:func:`volume_box`); once no threat is
left the settling brakes the added velocity (:func:`brake`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline.avoidance.layout import (
    Q_AUTHORITY,
    Q_BRAKE_WHEN_CLEAR,
    Q_A_LAT,
    Q_A_MAX,
    Q_C_ALPHA,
    Q_D_CL,
    Q_MARGIN,
    Q_RETURN_GAIN,
    Q_R_EGO,
    Q_R_SUM,
    Q_T_ACT,
    Q_VOLUME,
    Q_VOL_GAIN,
    Q_VOL_MAX,
    Q_VOL_MIN,
    Q_W_THETA,
    TINY,
)
from doa_daemon.pipeline.avoidance.trigger import C_ENV, C_MISS, C_TCA

__all__ = ["brake", "passes_behind", "row_for", "std_along", "volume_box"]


@numba.njit(cache=True)
def std_along(mc: np.ndarray, n: np.ndarray) -> float:
    """sqrt(n^T S n): the std of the miss along n, S the (3, 3) miss covariance."""
    s2 = 0.0
    for a in range(3):
        for b in range(3):
            s2 += n[a] * mc[a, b] * n[b]
    return math.sqrt(s2) if s2 > 0.0 else 0.0


@numba.njit(cache=True)
def passes_behind(row: np.ndarray, mc: np.ndarray, n: np.ndarray, r_sum: float,
                   kappa_c: float) -> bool:
    """The miss lies beyond R_sum on the far side of n, by more than kappa_C of its
    stds along n: escaping along n would cross the obstacle's path (module docstring,
    "Which side")."""
    c = 0.0
    for a in range(3):
        c += n[a] * row[C_MISS + a]
    return c < -(r_sum + kappa_c * std_along(mc, n))


@numba.njit(cache=True)
def row_for(row: np.ndarray, mc: np.ndarray, n: np.ndarray, d: int, a_nom: np.ndarray,
             v_evasive: np.ndarray, kappa_c: float, q: np.ndarray, passed: bool,
             g: np.ndarray, h: np.ndarray, row_dir: np.ndarray, m: int) -> float:
    """Write the half-space of one obstacle along ``n`` into row m; returns its widening."""
    r_sum = q[Q_R_SUM]
    a_max = q[Q_A_MAX]
    c = 0.0
    for j in range(3):
        c += n[j] * row[C_MISS + j]
    sig = std_along(mc, n)
    t_ca = row[C_TCA]
    widen = kappa_c * sig
    dr = q[Q_C_ALPHA] * sig + q[Q_W_THETA]
    if dr > widen:
        widen = dr
    widen += 0.5 * row[C_ENV] * t_ca * t_ca
    r_eff = r_sum + q[Q_D_CL] + widen
    # full authority along n: a_max (the tilt limit bounds |a_h|), inside the box
    cap = a_max
    for j in range(d):
        nj = n[j]
        if nj > TINY:
            lim = (a_max - a_nom[j]) / nj
        elif nj < -TINY:
            lim = (-a_max - a_nom[j]) / nj
        else:
            continue
        if lim < cap:
            cap = lim
    if cap < 0.0:
        cap = 0.0
    cap *= q[Q_AUTHORITY]
    # no return towards the obstacle's path before it has passed: the velocity the
    # manoeuvre added along n may fall to zero but not reverse,
    # n . a >= -k_ret (n . v_evasive) (a first-order CBF on h = n . v_evasive; braking is
    # allowed, coming back is not)
    floor = 0.0
    for j in range(d):
        floor -= q[Q_RETURN_GAIN] * n[j] * v_evasive[j] + n[j] * a_nom[j]
    if passed:
        demand = floor
    else:
        t_go = t_ca - q[Q_T_ACT]
        demand = cap
        if t_go > 0.0:
            # the achieved acceleration needed, commanded through the vehicle's
            # command-to-achieved ratio at full authority, a_max / a_lat
            a_req = 2.0 * q[Q_MARGIN] ** 2 * (r_eff - c) / (t_go * t_go)
            scaled = a_req * a_max / q[Q_A_LAT]
            if q[Q_BRAKE_WHEN_CLEAR] > 0.5:
                # the nominal is the brake: the clearance needs n . a >= a_req itself
                for j in range(d):
                    scaled -= n[j] * a_nom[j]
            if scaled < demand:
                demand = scaled
        if demand < floor:
            demand = floor
    for j in range(3):
        g[m, j] = n[j] if j < d else 0.0
        row_dir[m, j] = n[j]
    h[m] = demand
    return widen


@numba.njit(cache=True)
def volume_box(ego_pos: np.ndarray, ego_vel: np.ndarray, q: np.ndarray, d: int,
                box: np.ndarray) -> bool:
    """The command's per-axis bounds box[0, j] <= a_j <= box[1, j]: the actuator box,
    tightened on the d free axes by the flight volume's faces (module docstring,
    "Flight volume"); returns whether a face tightened it."""
    a_max = q[Q_A_MAX]
    for j in range(3):
        box[0, j] = -a_max
        box[1, j] = a_max
    if q[Q_VOLUME] < 0.5:
        return False
    t_act = q[Q_T_ACT]
    a_b = q[Q_A_LAT]
    tightened = False
    for j in range(d):
        for side in range(2):
            sgn = 1.0 if side == 1 else -1.0            # side 1: the upper face
            if side == 1:
                face = q[Q_VOL_MAX + j] - q[Q_R_EGO]
            else:
                face = q[Q_VOL_MIN + j] + q[Q_R_EGO]
            dist = sgn * (face - ego_pos[j])            # inside: positive
            v_w = sgn * ego_vel[j]                      # towards the face: positive
            v_in = v_w if v_w > 0.0 else 0.0
            h_b = dist - v_in * t_act - v_in * v_in / (2.0 * a_b)
            c_w = t_act + v_in / a_b
            if c_w <= TINY:
                continue
            bound = (q[Q_VOL_GAIN] * h_b - v_w) / c_w  # sgn a_j <= bound
            if bound < -a_max:
                bound = -a_max                          # full braking at most
            if side == 1 and bound < box[1, j]:
                box[1, j] = bound
                tightened = True
            elif side == 0 and -bound > box[0, j]:
                box[0, j] = -bound
                tightened = True
        if box[0, j] > box[1, j]:                       # both faces near: the middle
            mid = 0.5 * (box[0, j] + box[1, j])
            box[0, j] = mid
            box[1, j] = mid
    return tightened


@numba.njit(cache=True)
def brake(v_evasive: np.ndarray, gain: float, a_max: float, a_nom: np.ndarray) -> None:
    """The braking nominal: a_nom,h = -k_b v_e,h, |a_nom,h| <= a_max (horizontal)."""
    bx = -gain * v_evasive[0]
    by = -gain * v_evasive[1]
    norm = math.sqrt(bx * bx + by * by)
    if norm > a_max:
        bx *= a_max / norm
        by *= a_max / norm
    a_nom[0] = bx
    a_nom[1] = by
