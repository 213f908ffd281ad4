"""The radar's position noise, learnt per track (covariance matching).

The candidates' position covariance is scaled, across and along the line of sight,
by factors >= 1 estimated from the tracker's innovations (:func:`learn_noise`): a
radar noisier in angle than ``detection.angle_std_rad`` says is then trusted less,
one as configured is not touched (the configured noise is a floor).
"""

from __future__ import annotations

import math

import numba

from doa_daemon.pipeline.tracking.kalman import line_of_sight
from doa_daemon.pipeline.tracking.state import (
    I_NOISE_SETTLE,
    NOISE_ESTIMATE,
    NOISE_ESTIMATE_ALONG,
    NOISE_SCALE,
    NOISE_SCALE_ALONG,
    NOISE_T_LAST,
    P_NOISE_MAX,
    P_NOISE_MEMORY,
    P_NOISE_WEIGHT,
)

__all__ = ["cross_range_basis", "forget_noise", "learn_noise", "widen"]


@numba.njit(cache=True)
def cross_range_basis(p, origin, e) -> bool:
    """e[0], e[1]: an orthonormal basis normal to the line of sight from origin to p."""
    rho, u0, u1, u2 = line_of_sight(origin, p)
    if rho == 0.0:
        return False
    # e0 = u x (0, 0, 1) unless u is (nearly) vertical, then u x (1, 0, 0)
    a0, a1, a2 = u1, -u0, 0.0
    if a0 * a0 + a1 * a1 < 1e-6:
        a0, a1, a2 = 0.0, u2, -u1
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    e[0, 0], e[0, 1], e[0, 2] = a0 / na, a1 / na, a2 / na
    e[1, 0] = u1 * e[0, 2] - u2 * e[0, 1]
    e[1, 1] = u2 * e[0, 0] - u0 * e[0, 2]
    e[1, 2] = u0 * e[0, 1] - u1 * e[0, 0]
    return True


@numba.njit(cache=True)
def _project2(A, e, out):
    """out (2, 2) = e A e^T for the leading 3 x 3 of A."""
    for i in range(2):
        for j in range(2):
            s = 0.0
            for r in range(3):
                for c in range(3):
                    s += e[i, r] * A[r, c] * e[j, c]
            out[i, j] = s


@numba.njit(cache=True)
def widen(R, z, origin, extra_cross, extra_along, work):
    """R[:3, :3] += extra_cross Pi R Pi + extra_along (u^T R u) u u^T, u the line of sight
    to z and Pi = I - u u^T.

    Pi R Pi = e^T (e R e^T) e with e the cross-range basis; ``work`` (6, 6) scratch
    (rows 0-1: e, rows 2-3: e R e^T).
    """
    e = work[:2, :3]
    if not cross_range_basis(z, origin, e):
        return
    c = work[2:4, :2]
    _project2(R, e, c)
    _, u0, u1, u2 = line_of_sight(origin, z)
    u = (u0, u1, u2)
    along = 0.0
    for r in range(3):
        for col in range(3):
            along += u[r] * R[r, col] * u[col]
    for r in range(3):
        for col in range(3):
            s = 0.0
            for i in range(2):
                for j in range(2):
                    s += e[i, r] * c[i, j] * e[j, col]
            R[r, col] += extra_cross * s + extra_along * along * u[r] * u[col]


@numba.njit(cache=True)
def learn_noise(st, k, z, cov, origin, t_s):
    """One sample of each position noise scale from track k's position innovation.

    Covariance matching (Mehra, "Approaches to adaptive filtering", IEEE TAC 17(5),
    1972): across the line of sight (basis e), the innovation nu_c = e (z - x_pred)
    has E[nu_c nu_c^T] = e P_pred e^T + kappa C with C = e R e^T, R the candidate's
    own (configured) covariance, so

        kappa_hat = (nu_c^T C^-1 nu_c - tr(C^-1 e P_pred e^T)) / 2

    is an unbiased sample of kappa, the factor by which the radar's cross-range
    noise exceeds the configured one; along the line of sight u likewise,
    ((u . nu)^2 - u^T P_pred u) / u^T R u. (The along-range factor matters once
    the angles are noisier than configured: the detector's converted measurement
    puts an angle-noise term r sigma_a^2 along the range.) Their running means
    (weight 1 / ``cross_range_noise_window``) are the estimates; the scales in
    force are those, clipped to [1, ``max_cross_range_noise_scale``]: the
    configured noise is a floor, so the tracker can only become less confident
    than configured. Tracks with fewer than NOISE_SETTLE_HITS hits do not count
    (their prediction is still the initial prior's). The estimate is the radar's as
    the tracks of the last ``noise_memory_s`` showed it: without a sample for that
    long it is forgotten (:func:`forget_noise`).
    """
    w = st.fparams[P_NOISE_WEIGHT]
    if not w > 0.0 or st.hits[k] < st.iparams[I_NOISE_SETTLE]:
        return
    work = st.A6
    e = work[:2, :3]
    if not cross_range_basis(z, origin, e):
        return
    c = work[2:4, :2]
    cp = work[4:6, :2]
    _project2(cov, e, c)
    _project2(st.P_pred[k], e, cp)
    det = c[0, 0] * c[1, 1] - c[0, 1] * c[1, 0]
    if not det > 0.0:
        return
    n0 = 0.0
    n1 = 0.0
    x = st.x_pred[k]
    _, u0, u1, u2 = line_of_sight(origin, z)
    u = (u0, u1, u2)
    na = 0.0
    ra = 0.0
    pa = 0.0
    for r in range(3):
        n0 += e[0, r] * (z[r] - x[r])
        n1 += e[1, r] * (z[r] - x[r])
        na += u[r] * (z[r] - x[r])
        for col in range(3):
            ra += u[r] * cov[r, col] * u[col]
            pa += u[r] * st.P_pred[k][r, col] * u[col]
    # C^-1 = [[c11, -c01], [-c10, c00]] / det
    nis = (c[1, 1] * n0 * n0 - (c[0, 1] + c[1, 0]) * n0 * n1 + c[0, 0] * n1 * n1) / det
    tr = (c[1, 1] * cp[0, 0] - c[0, 1] * cp[1, 0] - c[1, 0] * cp[0, 1] + c[0, 0] * cp[1, 1]) / det
    sample = 0.5 * (nis - tr)
    sample_along = (na * na - pa) / ra if ra > 0.0 else math.nan
    top = st.fparams[P_NOISE_MAX]
    if math.isfinite(sample) or math.isfinite(sample_along):
        st.noise[NOISE_T_LAST] = t_s
    if math.isfinite(sample):
        est = (1.0 - w) * st.noise[NOISE_ESTIMATE] + w * sample
        st.noise[NOISE_ESTIMATE] = est
        st.noise[NOISE_SCALE] = min(max(est, 1.0), top)
    if math.isfinite(sample_along):
        est = (1.0 - w) * st.noise[NOISE_ESTIMATE_ALONG] + w * sample_along
        st.noise[NOISE_ESTIMATE_ALONG] = est
        st.noise[NOISE_SCALE_ALONG] = min(max(est, 1.0), top)


@numba.njit(cache=True)
def forget_noise(st, t_s):
    """Forget the noise scales' estimate after ``noise_memory_s`` without a sample.

    The scales describe the radar as recent tracks showed it. Kept for ever they
    carry one episode into the next: innovations of static scatterers that a stale
    ego pose made look like moving tracks had put them at 1.9 and 3.7 in a flight
    against real PX4, and a ball thrown 8 s later was tracked with covariances two
    to four times too wide. After a quiet spell the tracker is as configured again,
    exactly as a fresh one.
    """
    t_last = st.noise[NOISE_T_LAST]
    if math.isfinite(t_last) and t_s - t_last > st.fparams[P_NOISE_MEMORY]:
        st.noise[NOISE_SCALE] = 1.0
        st.noise[NOISE_ESTIMATE] = 1.0
        st.noise[NOISE_SCALE_ALONG] = 1.0
        st.noise[NOISE_ESTIMATE_ALONG] = 1.0
        st.noise[NOISE_T_LAST] = math.nan
