"""The ``candidates`` and ``boxes`` stages: a cluster -> a candidate state and its box.

Per cluster, its centroid and the covariance of the converted measurement
(:func:`converted_position`: range and angle errors through the line of sight), its
velocity from the points' radial velocities (least squares when their lines of sight
span it, else the radial velocity alone) and its axis-aligned box.

The window finds an object, the newest frame measures it: a candidate's measurement
is made of its cluster's points of the newest frame only. The window's older points
were measured in their own frame; used again, they would be a second measurement
with the very same error (a ball the letter's radar sees in one frame of ten,
shrinking its track's covariance twice for one look). A cluster with no point of
the newest frame is no candidate (``repeated_clusters``). The box is the whole
cluster's.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline import frames
from doa_daemon.pipeline.detection.layout import (
    C_CANDIDATES,
    C_CANDIDATE_OVERFLOW,
    C_FULL_VELOCITY,
    C_REPEATED,
    SNR,
    UX,
    UY,
    UZ,
    VR,
    X,
    Y,
    Z,
)

__all__ = ["boxes_stage", "candidates_stage"]


# ----------------------------------------------------------------------- candidates
@numba.njit(cache=True)
def _positive_definite3(m: np.ndarray, shift: float) -> bool:
    """Whether m - shift I (symmetric 3x3) is positive definite (Cholesky pivots > 0)."""
    d0 = m[0, 0] - shift
    if not d0 > 0.0:
        return False
    l00 = math.sqrt(d0)
    l10 = m[1, 0] / l00
    l20 = m[2, 0] / l00
    d1 = m[1, 1] - shift - l10 * l10
    if not d1 > 0.0:
        return False
    l11 = math.sqrt(d1)
    l21 = (m[2, 1] - l20 * l10) / l11
    d2 = m[2, 2] - shift - l20 * l20 - l21 * l21
    return d2 > 0.0


@numba.njit(cache=True)
def _inverse3(m: np.ndarray, out: np.ndarray) -> bool:
    """Inverse of a 3x3 matrix by cofactors; False when it is singular or not finite."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    det = m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02
    if not (math.isfinite(det) and det != 0.0):
        return False
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]) * inv
    out[1, 1] = (m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]) * inv
    out[2, 1] = (m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]) * inv
    out[0, 2] = (m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]) * inv
    out[1, 2] = (m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]) * inv
    out[2, 2] = (m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]) * inv
    return True


@numba.njit(cache=True)
def _add_outer(out: np.ndarray, row0: int, w: float, b: np.ndarray, k: int) -> None:
    """out[row0:row0+3, row0:row0+3] += w b[k] b[k]^T."""
    for i in range(3):
        for j in range(3):
            out[row0 + i, row0 + j] += w * b[k, i] * b[k, j]


@numba.njit(cache=True)
def converted_position(x: float, y: float, z: float, sigma_r_m: float, sigma_a_rad: float,
                       z_out: np.ndarray, p_out: np.ndarray) -> tuple[float, float]:
    """Unbiased converted measurement of a radar-frame point and its covariance.

    The point (x, y, z) was measured as (r, az, el) with errors of std sigma_r
    (range) and sigma_a (azimuth and elevation, Gaussian). With
    lambda = exp(-sigma_a^2 / 2), E[x_meas] = lambda^2 x_true (z: lambda), so

        z_out = (x / lambda^2, y / lambda^2, z / lambda)

    is unbiased (Mo, Song, Zhou, Sun, Bar-Shalom, "Unbiased converted
    measurements for tracking", IEEE TAES 34(3), 1998). ``p_out`` is its error
    covariance given the measurement, E[(z_out - p)(z_out - p)^T | r, az, el] =
    S - mu z_out^T - z_out mu^T + z_out z_out^T, with mu = E[p | meas] =
    (lambda^2 x, lambda^2 y, lambda z) and S = E[p p^T | meas] from the moments
    E[cos^2 d] = (1 + lambda^4 cos 2a) / 2 etc. of the true angles
    (Gaussian about the measured ones). To first order this is the spherical
    Jacobian J diag(sigma_r^2, sigma_a^2, sigma_a^2) J^T; at sigma_a = 0.26 rad
    the second-order range term (r sigma_a^2, 0.27 m at 4 m) is four times
    sigma_r and the Jacobian alone is overconfident along the range (mean NEES
    30 instead of 3 at 4 m). Positive definite at every elevation. Returns the
    measured (az, el).
    """
    r, az, el = frames.spherical_from_radar(x, y, z)
    lam = math.exp(-0.5 * sigma_a_rad * sigma_a_rad)
    l4 = lam ** 4
    r2 = r * r + sigma_r_m * sigma_r_m
    c2e = (1.0 + l4 * math.cos(2.0 * el)) / 2.0     # E[cos^2 el]
    s2e = (1.0 - l4 * math.cos(2.0 * el)) / 2.0     # E[sin^2 el]
    sce = l4 * math.sin(2.0 * el) / 2.0             # E[sin el cos el]
    c2a = (1.0 + l4 * math.cos(2.0 * az)) / 2.0
    s2a = (1.0 - l4 * math.cos(2.0 * az)) / 2.0
    sca = l4 * math.sin(2.0 * az) / 2.0
    p_out[0, 0] = r2 * c2e * s2a
    p_out[1, 1] = r2 * c2e * c2a
    p_out[2, 2] = r2 * s2e
    p_out[0, 1] = r2 * c2e * sca
    p_out[0, 2] = r2 * sce * lam * math.sin(az)
    p_out[1, 2] = r2 * sce * lam * math.cos(az)
    z_out[0] = x / (lam * lam)
    z_out[1] = y / (lam * lam)
    z_out[2] = z / lam
    mu0 = lam * lam * x
    mu1 = lam * lam * y
    mu2 = lam * z
    for p in range(3):
        mp = mu0 if p == 0 else (mu1 if p == 1 else mu2)
        for q in range(p, 3):
            mq = mu0 if q == 0 else (mu1 if q == 1 else mu2)
            v = p_out[p, q] - mp * z_out[q] - z_out[p] * mq + z_out[p] * z_out[q]
            p_out[p, q] = v
            p_out[q, p] = v
    return az, el


@numba.njit(cache=True)
def _cluster_candidate(win: np.ndarray, order: np.ndarray, first: int, last: int,
                       rot: np.ndarray, origin: np.ndarray, vel_ned: np.ndarray,
                       sigma_r_m: float,
                       sigma_a_rad: float, sigma_vr_mps: float, sigma_cr_mps: float,
                       cluster_var_m2: np.ndarray,
                       span_var: float, max_independent_points: int, j: int,
                       meas: np.ndarray, cov: np.ndarray, centroid: np.ndarray,
                       n_points: np.ndarray, snr_db: np.ndarray,
                       full_velocity: np.ndarray, radial_velocity: np.ndarray,
                       radial_velocity_var: np.ndarray, los: np.ndarray,
                       basis: np.ndarray, a: np.ndarray, a_c: np.ndarray,
                       a_inv: np.ndarray) -> bool:
    """Row j of the candidates from the window points order[first:last] (module doc).

    ``basis`` (3, 3), ``a``, ``a_c``, ``a_inv`` (3, 3) are scratch. Returns
    whether the velocity is a least-squares fit.
    """
    n = last - first
    sx = sy = sz = svr = ssnr = 0.0
    nsnr = 0
    gx = gy = gz = 0.0
    for p in range(3):
        for q in range(3):
            a[p, q] = 0.0
    for s in range(first, last):
        i = order[s]
        sx += win[i, X]
        sy += win[i, Y]
        sz += win[i, Z]
        v = win[i, VR]
        svr += v
        if math.isfinite(win[i, SNR]):
            ssnr += win[i, SNR]
            nsnr += 1
        for p in range(3):
            up = win[i, UX + p]
            for q in range(3):
                a[p, q] += up * win[i, UX + q]
        gx += win[i, UX] * v
        gy += win[i, UY] * v
        gz += win[i, UZ] * v
    cx = sx / n
    cy = sy / n
    cz = sz / n
    centroid[j, 0] = cx
    centroid[j, 1] = cy
    centroid[j, 2] = cz
    n_points[j] = n
    snr_db[j] = ssnr / nsnr if nsnr > 0 else math.nan
    # the centroid in the radar frame, its converted position and covariance
    dx = cx - origin[0]
    dy = cy - origin[1]
    dz = cz - origin[2]
    xr = rot[0, 0] * dx + rot[1, 0] * dy + rot[2, 0] * dz
    yr = rot[0, 1] * dx + rot[1, 1] * dy + rot[2, 1] * dz
    zr = rot[0, 2] * dx + rot[1, 2] * dy + rot[2, 2] * dz
    n_eff = float(min(n, max_independent_points))
    az, el = converted_position(xr, yr, zr, sigma_r_m, sigma_a_rad, basis[0], a_c)
    for p in range(6):
        for q in range(6):
            cov[j, p, q] = 0.0
    cj = cov[j]
    for k in range(3):  # z = o + R z_R, P = R P_R R^T / n_eff
        meas[j, k] = origin[k] + (rot[k, 0] * basis[0, 0] + rot[k, 1] * basis[0, 1]
                                  + rot[k, 2] * basis[0, 2])
        for q in range(3):
            a_inv[k, q] = rot[k, 0] * a_c[0, q] + rot[k, 1] * a_c[1, q] + rot[k, 2] * a_c[2, q]
    for k in range(3):
        for q in range(3):
            cj[k, q] = ((a_inv[k, 0] * rot[q, 0] + a_inv[k, 1] * rot[q, 1]
                         + a_inv[k, 2] * rot[q, 2]) / n_eff
                        + rot[k, 0] * cluster_var_m2[0] * rot[q, 0]
                        + rot[k, 1] * cluster_var_m2[1] * rot[q, 1]
                        + rot[k, 2] * cluster_var_m2[2] * rot[q, 2])
    # the line-of-sight basis (u, e_az, e_el) in NED
    sa = math.sin(az)
    ca = math.cos(az)
    se = math.sin(el)
    ce = math.cos(el)
    for k in range(3):
        basis[0, k] = rot[k, 0] * sa * ce + rot[k, 1] * ca * ce + rot[k, 2] * se
        basis[1, k] = rot[k, 0] * ca - rot[k, 1] * sa
        basis[2, k] = -rot[k, 0] * sa * se - rot[k, 1] * ca * se + rot[k, 2] * ce
        los[j, k] = basis[0, k]
    # velocity: the Doppler's error and the ego compensation's through the
    # direction error of each point, (u_meas - u) . v_ego
    sa2 = sigma_a_rad * sigma_a_rad
    ve_az = vel_ned[0] * basis[1, 0] + vel_ned[1] * basis[1, 1] + vel_ned[2] * basis[1, 2]
    ve_el = vel_ned[0] * basis[2, 0] + vel_ned[1] * basis[2, 1] + vel_ned[2] * basis[2, 2]
    var_point = (sigma_vr_mps * sigma_vr_mps
                 + sa2 * (ce * ce * ve_az * ve_az + ve_el * ve_el))
    v_bar = svr / n
    var_vr = var_point / n_eff
    radial_velocity[j] = v_bar
    radial_velocity_var[j] = var_vr
    full = False
    if n >= 3:
        # the true directions' moments from the measured ones (module doc)
        shrink = 1.0 - 3.0 * sa2
        for p in range(3):
            for q in range(3):
                a_c[p, q] = (a[p, q] - (n * sa2 if p == q else 0.0)) / shrink
                a_inv[p, q] = a_c[p, q] / n
        g_scale = 1.0 / (1.0 - sa2)
        if shrink > 0.0 and _positive_definite3(a_inv, span_var) and _inverse3(a_c, a_inv):
            vx = (a_inv[0, 0] * gx + a_inv[0, 1] * gy + a_inv[0, 2] * gz) * g_scale
            vy = (a_inv[1, 0] * gx + a_inv[1, 1] * gy + a_inv[1, 2] * gz) * g_scale
            vz = (a_inv[2, 0] * gx + a_inv[2, 1] * gy + a_inv[2, 2] * gz) * g_scale
            v_u = vx * basis[0, 0] + vy * basis[0, 1] + vz * basis[0, 2]
            v_cross2 = max(vx * vx + vy * vy + vz * vz - v_u * v_u, 0.0)
            var_e = (var_point + sa2 * v_cross2) * n / n_eff * g_scale * g_scale
            # sandwich var_e A_c^-1 A A_c^-1 (A_c^-1 symmetric)
            for p in range(3):
                for q in range(3):
                    acc = 0.0
                    for s in range(3):
                        for t in range(3):
                            acc += a_inv[p, s] * a[s, t] * a_inv[t, q]
                    cj[3 + p, 3 + q] = var_e * acc
            meas[j, 3] = vx
            meas[j, 4] = vy
            meas[j, 5] = vz
            full = math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz)
    if not full:
        # z_v = v_bar u; the errors of v_bar, of u (the centroid's direction, std
        # s_k / sqrt(n_eff)) and the unobserved cross-range velocity (std sigma_cr)
        sd2 = sa2 / n_eff
        lam1 = math.exp(-0.5 * sd2 * ce * ce)
        lam2 = math.exp(-0.5 * sd2)
        l14 = lam1 ** 4
        l24 = lam2 ** 4
        vr2 = v_bar * v_bar + var_vr
        cr2 = sigma_cr_mps * sigma_cr_mps
        var_along = (var_vr + vr2 * (1.0 - 2.0 * lam1 * lam2 + (1.0 + l14) * (1.0 + l24) / 4.0)
                     + cr2 * ((1.0 - l14) / 2.0 + (1.0 + l14) * (1.0 - l24) / 4.0))
        var_az = (vr2 * (1.0 - l14) * (1.0 + l24) / 4.0
                  + cr2 * ((1.0 + l14) / 2.0 + (1.0 - l14) * (1.0 - l24) / 4.0))
        var_el = vr2 * (1.0 - l24) / 2.0 + cr2 * (1.0 + l24) / 2.0
        for p in range(3):
            for q in range(3):
                cj[3 + p, 3 + q] = 0.0
        for k in range(3):
            meas[j, 3 + k] = v_bar * basis[0, k]
        _add_outer(cj, 3, var_along, basis, 0)
        _add_outer(cj, 3, var_az, basis, 1)
        _add_outer(cj, 3, var_el, basis, 2)
    for p in range(6):
        for q in range(p + 1, 6):
            m = 0.5 * (cj[p, q] + cj[q, p])
            cj[p, q] = m
            cj[q, p] = m
    full_velocity[j] = full
    return full


@numba.njit(cache=True)
def _newest_end(order: np.ndarray, first: int, end: int, n_newest: int) -> int:
    """The end of a cluster's newest-frame points, ``order[first:returned]``: the
    stable counting sort puts them first, as the window holds them (``win[:n_newest]``)."""
    last = first
    while last < end and order[last] < n_newest:
        last += 1
    return last


@numba.njit(cache=True)
def candidates_stage(win: np.ndarray, n_win: int, n_newest: int, labels: np.ndarray,
                     n_clusters: int,
                     rot: np.ndarray, origin: np.ndarray, vel_ned: np.ndarray,
                     sigma_r_m: float,
                     sigma_a_rad: float, sigma_vr_mps: float, sigma_cr_mps: float,
                     cluster_var_m2: np.ndarray,
                     span_var: float, max_independent_points: int,
                     cluster_start: np.ndarray, order: np.ndarray, selected: np.ndarray,
                     selected_range: np.ndarray, meas: np.ndarray, cov: np.ndarray,
                     centroid: np.ndarray, n_points: np.ndarray, snr_db: np.ndarray,
                     full_velocity: np.ndarray, radial_velocity: np.ndarray,
                     radial_velocity_var: np.ndarray, los: np.ndarray,
                     scratch: np.ndarray, counters: np.ndarray) -> int:
    """The ``candidates`` stage: group the labelled points, keep the nearest clusters.

    Cluster c's points are ``order[cluster_start[c]:cluster_start[c + 1]]`` (a
    counting sort by label, stable: the newest frame's points, ``win[:n_newest]``,
    come first). A cluster with none of them is counted as ``repeated_clusters``
    (module doc); of the others at most ``selected.shape[0]`` become candidates,
    measured by their newest points, nearest first; the rest are counted as
    ``candidate_overflow``. Returns the number of candidates; ``selected[j]`` is
    the cluster of candidate j. ``scratch`` is (4, 3, 3).
    """
    if n_clusters <= 0:
        return 0
    for c in range(n_clusters + 2):
        cluster_start[c] = 0
    for i in range(n_win):
        if labels[i] >= 0:
            cluster_start[labels[i] + 2] += 1
    for c in range(2, n_clusters + 2):
        cluster_start[c] += cluster_start[c - 1]
    for i in range(n_win):
        lab = labels[i]
        if lab >= 0:
            order[cluster_start[lab + 1]] = i
            cluster_start[lab + 1] += 1
    # nearest clusters first: insertion into a sorted list of at most K entries
    k_max = selected.shape[0]
    kept = 0
    repeated = 0
    for c in range(n_clusters):
        sx = sy = sz = 0.0
        first = cluster_start[c]
        last = _newest_end(order, first, cluster_start[c + 1], n_newest)
        for s in range(first, last):
            i = order[s]
            sx += win[i, X]
            sy += win[i, Y]
            sz += win[i, Z]
        if last == first:
            repeated += 1
            continue
        m = float(last - first)
        d = math.sqrt((sx / m - origin[0]) ** 2 + (sy / m - origin[1]) ** 2
                      + (sz / m - origin[2]) ** 2)
        if kept == k_max and d >= selected_range[kept - 1]:
            continue
        pos = kept if kept < k_max else k_max - 1
        while pos > 0 and selected_range[pos - 1] > d:
            selected[pos] = selected[pos - 1]
            selected_range[pos] = selected_range[pos - 1]
            pos -= 1
        selected[pos] = c
        selected_range[pos] = d
        if kept < k_max:
            kept += 1
    counters[C_REPEATED] += repeated
    counters[C_CANDIDATE_OVERFLOW] += n_clusters - repeated - kept
    for j in range(kept):
        c = selected[j]
        first = cluster_start[c]
        last = _newest_end(order, first, cluster_start[c + 1], n_newest)
        if _cluster_candidate(win, order, first, last, rot,
                              origin, vel_ned, sigma_r_m, sigma_a_rad, sigma_vr_mps, sigma_cr_mps,
                              cluster_var_m2, span_var, max_independent_points, j, meas, cov, centroid,
                              n_points, snr_db, full_velocity, radial_velocity,
                              radial_velocity_var, los, scratch[0], scratch[1],
                              scratch[2], scratch[3]):
            counters[C_FULL_VELOCITY] += 1
    counters[C_CANDIDATES] += kept
    return kept


# ---------------------------------------------------------------------------- boxes
@numba.njit(cache=True)
def boxes_stage(win: np.ndarray, cluster_start: np.ndarray, order: np.ndarray,
                selected: np.ndarray, count: int, box_min: np.ndarray,
                box_max: np.ndarray) -> None:
    """The ``boxes`` stage: the axis-aligned NED box of each candidate's points."""
    for j in range(count):
        c = selected[j]
        first = cluster_start[c]
        i = order[first]
        for k in range(3):
            box_min[j, k] = win[i, X + k]
            box_max[j, k] = win[i, X + k]
        for s in range(first + 1, cluster_start[c + 1]):
            i = order[s]
            for k in range(3):
                v = win[i, X + k]
                if v < box_min[j, k]:
                    box_min[j, k] = v
                elif v > box_max[j, k]:
                    box_max[j, k] = v
