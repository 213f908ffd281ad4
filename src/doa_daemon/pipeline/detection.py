"""Detection: ego-compensated dynamic filter, sliding window, DBSCAN, candidates, boxes.

The letter's detection model (section IV-B, after Mandaokar and Rinner, WiDroIT
2025) keeps the points whose radial velocity shows motion, aggregates the last W
frames, clusters them with DBSCAN (eps 0.5 m, minPts 2) and turns each cluster
into a box and a candidate state (x, y, z, vx, vy, vz). Here, the stages of the
paper's timing table (section V, Table IV):

``clustering``
    :func:`window_stage`: the frame's points enter (finite check, range gate,
    radar -> NED by :mod:`~doa_daemon.pipeline.frames`, ego compensation
    v_c = v_r + u_L . v_ego and the dynamic test |v_c| >= ``dynamic_threshold_mps``),
    the dynamic points fill the window's newest slot and the window is gathered,
    newest frame first; then :func:`~doa_daemon.pipeline.dbscan.dbscan` labels it
    on ``cluster_axes`` of the NED coordinates. The paper counts acquisition into
    this stage ("DBSCAN applied to the raw pointcloud, including acquisition"),
    so everything up to the labels is timed here. (Two kernel calls: compiled
    into one, the DBSCAN ran 30 % slower at 2,000 points.)
``candidates``
    per cluster (nearest ``max_candidates`` first): centroid, point count, mean
    SNR, the measurement z = (x, y, z, vx, vy, vz) and its covariance R.
``boxes``
    per candidate the axis-aligned NED box (min and max corners).

Measurement and covariance of a cluster of n points:

* Independent points. The points of one cluster are not independent
  measurements of the object: a small target's returns share its angle error
  (one steering vector, one multipath) and the paper's position errors are
  bias-dominated (means up to 0.15 / 0.93 / 0.87 m against std <= 0.58 m).
  Averaged errors are divided by n_eff = min(n, ``max_independent_points``),
  default 1: a cluster is one measurement.
* Position: the centroid's unbiased converted measurement
  (:func:`converted_position`): range std sigma_r = delta_R / sqrt(12) (uniform
  over a range bin), azimuth and elevation std sigma_a = ``angle_std_rad``,
  converted in the radar frame and rotated into NED, z = o + R z_R,
  P = R P_R R^T / n_eff. Its first-order term is the spherical Jacobian
  J diag(sigma_r^2, sigma_a^2, sigma_a^2) J^T; the second-order terms matter at
  sigma_a = 0.26 rad. (With n_eff > 1, P_R is the single measurement's
  covariance given the measurement divided by n_eff; along the range that is
  larger than the averaged error, so it errs on the safe side.) To it comes the
  centroid's wander about a small target, which does not shrink with range or
  with the points (``cluster_std_m`` s_c, radar frame): P += R diag(s_c^2) R^T.
* Radial velocity: a point's ego-compensated v_r + u_meas . v_ego errs by the
  Doppler's sigma_vr = delta_v / sqrt(12) and by the compensation through its
  direction error, (u_meas - u) . v_ego, of std sigma_a |v_ego across u| (the
  cos(el) of the azimuth direction included): sigma_p^2 = sigma_vr^2
  + sigma_a^2 (cos^2(el) (v_ego . e_az)^2 + (v_ego . e_el)^2). The mean v_bar has
  variance sigma_p^2 / n_eff (``radial_velocity_var_mps2``).
* Velocity, radial only (``full_velocity`` False): z_v = v_bar u, the mean
  ego-compensated radial velocity along the centroid's line of sight u. Its
  error has three sources, written in the line-of-sight frame (u, e_az, e_el)
  with the Gaussian moments lambda_k = exp(-s_k^2 / 2) of the direction error
  of u (s_1 = sigma_a cos(el) / sqrt(n_eff), s_2 = sigma_a / sqrt(n_eff)): the
  error of v_bar, the radial velocity put along a slightly wrong direction,
  and the cross-range velocity that nothing observes, with prior std
  sigma_cr = ``cross_range_velocity_std_mps`` per axis, seen partly along u
  through the direction error::

      var_along = sigma_p^2 / n_eff + v2 (1 - 2 l1 l2 + (1 + l1^4)(1 + l2^4) / 4)
                  + sigma_cr^2 ((1 - l1^4) / 2 + (1 + l1^4)(1 - l2^4) / 4)
      var_az    = v2 (1 - l1^4)(1 + l2^4) / 4
                  + sigma_cr^2 ((1 + l1^4) / 2 + (1 - l1^4)(1 - l2^4) / 4)
      var_el    = v2 (1 - l2^4) / 2 + sigma_cr^2 (1 + l2^4) / 2

  (v2 = v_bar^2 + sigma_p^2 / n_eff). The third term makes the 6-D
  measurement honest for a crossing object (a 3 m/s crossing speed moves
  v_bar u by sigma_a * 3 = 0.8 m/s along u) at the price of the Doppler's
  precision; the Doppler itself is kept in ``radial_velocity_mps`` (variance
  ``radial_velocity_var_mps2``) with ``los_ned``, for a tracker that applies it
  as the scalar measurement u . v along its own, better, line of sight.
* Velocity, least squares (``full_velocity`` True): v_r,i = u_i . v for the
  points. The directions are noisy, so plain least squares is biased towards
  zero across the line of sight (regression dilution); the corrected normal
  matrix removes the noise's share of the moments (corrected least squares;
  Fuller, "Measurement Error Models", 1987, sec. 2.2). The fit is made only
  when the lines of sight span enough angle once the noise is removed:
  lambda_min(A_c / n) >= (``min_full_velocity_span_rad`` / sqrt(12))^2, the
  variance of a uniform spread of that width, and >= sigma_a^2: below the
  directions' own noise the second-order correction is no longer accurate
  (at sigma_a = 0.26 rad it leaves biases of half a standard deviation). A
  Cholesky test checks it, which also guarantees a well-conditioned solve;
  n >= 3. To second order in sigma_a, E[sum u u^T] = (1 - 3 sigma_a^2) A_true
  + n sigma_a^2 I and E[sum u v_r] = (1 - sigma_a^2) sum u_true v_r, so
  A_c = (A - n sigma_a^2 I) / (1 - 3 sigma_a^2) and
  v = A_c^-1 sum u_i v_r,i / (1 - sigma_a^2), with covariance
  sigma_e^2 (n / n_eff) A_c^-1 A A_c^-1 / (1 - sigma_a^2)^2, sigma_e^2 =
  sigma_p^2 + sigma_a^2 |v_cross|^2 (a direction error times the cross-range
  velocity).
* Position and velocity errors are taken as independent (range and angle
  against Doppler; the direction error both see is left out of the cross terms).

Bad input never raises: non-finite points are counted and dropped, points
beyond the buffer counted and dropped, a frame with a non-finite ego state or a
zero quaternion counted and skipped (it leaves an empty slot in the window), a
point array of the wrong shape counted and taken as an empty frame.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from doa_daemon.config import Config, DetectionConfig, EgoCheckConfig, MountingConfig
from doa_daemon.pipeline import dbscan as _db
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline import ego_motion as _em
from doa_daemon.pipeline import frames
from doa_daemon.pipeline.latency import StageTimes

__all__ = [
    "COUNTER_NAMES",
    "Candidates",
    "DetectionCounters",
    "Detector",
    "boxes_stage",
    "candidates_stage",
    "window_stage",
    "converted_position",
    "gather_window",
    "ingest_frame",
]

#: sqrt(12): a uniform error over a bin of width w has std w / sqrt(12).
SQRT12 = math.sqrt(12.0)

# Columns of a stored (window) point: NED position, NED line of sight, the
# ego-compensated radial velocity and the SNR (NaN when unknown).
X, Y, Z, UX, UY, UZ, VR, SNR = range(8)
N_COLUMNS = 8

# Entries of the ego-state buffer: position, velocity (NED), quaternion (w, x, y, z).
EGO_POS, EGO_VEL, EGO_Q = 0, 3, 6
EGO_SIZE = 10

COUNTER_NAMES = (
    "frames",                  # frames given to run()
    "empty_frames",            # frames without a point
    "bad_ego_frames",          # skipped: ego position/velocity/attitude not usable
    "rejected_frames",         # point array not (n, >= 4) numbers: taken as empty
    "nonfinite_points",        # dropped: x, y, z or v not finite
    "nonfinite_snr",           # kept, but their SNR not finite (left out of the mean)
    "bad_snr_frames",          # SNR array not (>= n,): the frame used without SNR
    "input_overflow_points",   # dropped: beyond the detector's max_points
    "out_of_range_points",     # dropped: range outside [min_range_m, max_range_m]
    "static_points",           # |ego-compensated v_r| below the threshold
    "dynamic_points",          # entered the window
    "window_overflow_points",  # dropped: the window's max_window_points was full
    "clusters",                # DBSCAN clusters found
    "candidate_overflow",      # clusters beyond max_candidates (the farthest dropped)
    "candidates",              # candidates output
    "full_velocity_candidates",  # of which with a least-squares velocity
    "ego_unchecked_frames",    # too few static returns to check the ego velocity
    "ego_agreeing_frames",     # the static world's Doppler agrees with the ego velocity
    "ego_corrected_frames",    # compensated with the radar's own velocity instead
    "ego_distrusted_frames",   # the static world disagrees beyond a correction
)
(C_FRAMES, C_EMPTY, C_BAD_EGO, C_REJECTED, C_NONFINITE, C_NONFINITE_SNR, C_BAD_SNR,
 C_INPUT_OVERFLOW, C_OUT_OF_RANGE, C_STATIC, C_DYNAMIC, C_WINDOW_OVERFLOW, C_CLUSTERS,
 C_CANDIDATE_OVERFLOW, C_CANDIDATES, C_FULL_VELOCITY, C_EGO_UNCHECKED, C_EGO_AGREES,
 C_EGO_CORRECTED, C_EGO_DISTRUSTED) = range(len(COUNTER_NAMES))

_AXES = {"xyz": (1.0, 1.0, 1.0), "xy": (1.0, 1.0, 0.0), "xz": (1.0, 0.0, 1.0),
         "yz": (0.0, 1.0, 1.0)}


# ----------------------------------------------------------------------- clustering
@numba.njit(cache=True)
def ingest_frame(points: np.ndarray, n_in: int, snr: np.ndarray, has_snr: bool,
                 rot: np.ndarray, origin: np.ndarray, vel_ned: np.ndarray,
                 dynamic_threshold_mps: float, min_range_m: float, max_range_m: float,
                 out: np.ndarray, static_mask: np.ndarray, counters: np.ndarray) -> int:
    """Radar-frame points -> the dynamic ones, in NED, into ``out``; returns how many.

    A point is kept when x, y, z, v are finite, min_range <= |p| <= max_range and
    |v_r + u_L . v_ego| >= the threshold; ``out`` rows get (p_L, u_L, v_c, snr).
    ``static_mask[i]`` becomes 1 for a point that passes the same checks but is
    static (below the threshold), else 0: the static world, for
    :mod:`~doa_daemon.pipeline.obstacle_map`.
    """
    n = min(n_in, out.shape[0])
    counters[C_INPUT_OVERFLOW] += n_in - n
    kept = 0
    for i in range(n):
        static_mask[i] = 0
        finite, x, y, z, v = frames.radar_point(points, i)
        if not finite:
            counters[C_NONFINITE] += 1
            continue
        r, ux, uy, uz = frames.line_of_sight(rot, x, y, z)
        if r < min_range_m or r > max_range_m or r == 0.0:
            counters[C_OUT_OF_RANGE] += 1
            continue
        v_c = frames.ego_compensated_radial_velocity(v, ux, uy, uz, vel_ned)
        if abs(v_c) < dynamic_threshold_mps:
            counters[C_STATIC] += 1
            static_mask[i] = 1
            continue
        for k in range(3):
            out[kept, X + k] = rot[k, 0] * x + rot[k, 1] * y + rot[k, 2] * z + origin[k]
        out[kept, UX] = ux
        out[kept, UY] = uy
        out[kept, UZ] = uz
        out[kept, VR] = v_c
        s = math.nan
        if has_snr:
            s = float(snr[i])
            if not math.isfinite(s):
                counters[C_NONFINITE_SNR] += 1
                s = math.nan
        out[kept, SNR] = s
        kept += 1
    counters[C_DYNAMIC] += kept
    return kept


@numba.njit(cache=True)
def gather_window(slots: np.ndarray, slot_count: np.ndarray, newest: int,
                  axis_mask: np.ndarray, win: np.ndarray, xyz: np.ndarray,
                  counters: np.ndarray) -> int:
    """Copy the window's points, newest frame first, into ``win``; returns how many.

    ``xyz`` gets the clustering coordinates: the NED position times ``axis_mask``
    (a zero drops an axis from the distance). Points that do not fit are counted
    as ``window_overflow_points`` (in every frame that leaves them out).
    """
    n_slots = slots.shape[0]
    cap = win.shape[0]
    n = 0
    for age in range(n_slots):
        s = (newest - age) % n_slots
        m = slot_count[s]
        take = min(m, cap - n)
        counters[C_WINDOW_OVERFLOW] += m - take
        for i in range(take):
            for c in range(N_COLUMNS):
                win[n, c] = slots[s, i, c]
            for k in range(3):
                xyz[n, k] = slots[s, i, X + k] * axis_mask[k]
            n += 1
    return n


@numba.njit(cache=True)
def window_stage(points: np.ndarray, n_in: int, snr: np.ndarray, has_snr: bool,
                 ego: np.ndarray, rot_body_from_radar: np.ndarray,
                 offset_body_m: np.ndarray, dynamic_threshold_mps: float,
                 min_range_m: float, max_range_m: float, axis_mask: np.ndarray,
                 rot: np.ndarray, origin: np.ndarray, slots: np.ndarray,
                 slot_count: np.ndarray, state: np.ndarray, win: np.ndarray,
                 xyz: np.ndarray, t_s: float, ego_params: np.ndarray,
                 ego_held: np.ndarray, ego_u: np.ndarray,
                 ego_e: np.ndarray, ego_idx: np.ndarray, ego_best: np.ndarray,
                 ego_a: np.ndarray, ego_work: np.ndarray, vel_used: np.ndarray,
                 ego_stats: np.ndarray, static_mask: np.ndarray,
                 counters: np.ndarray) -> int:
    """The ``clustering`` stage up to DBSCAN: pose, ego check, dynamic filter, window.

    ``ego`` = (p_ego (3), v_ego (3), q (4)) in NED. The frame's static returns check
    v_ego (:func:`~doa_daemon.pipeline.ego_motion.ego_velocity_check`, its scratch in
    ``ego_*``); ``vel_used`` gets the velocity compensated with (v_ego or the radar's
    own), ``ego_stats`` the check's row and ``static_mask`` the static points
    (:func:`ingest_frame`; untouched when the ego state is unusable). Advances the
    window by one slot (``state[0]``, the newest slot), fills it and gathers the window into ``win``
    and ``xyz``; returns its number of points (also ``state[1]``), or -1 when the
    ego state is unusable (the new slot stays empty).
    """
    counters[C_FRAMES] += 1
    newest = (state[0] + 1) % slots.shape[0]
    state[0] = newest
    slot_count[newest] = 0
    state[1] = 0
    if n_in == 0:
        counters[C_EMPTY] += 1
    vel = ego[EGO_VEL:EGO_VEL + 3]
    usable = (math.isfinite(vel[0]) and math.isfinite(vel[1]) and math.isfinite(vel[2])
              and frames.radar_pose_ned(rot_body_from_radar, offset_body_m,
                                        ego[EGO_Q:EGO_Q + 4], ego[EGO_POS:EGO_POS + 3],
                                        rot, origin))
    if not usable:
        counters[C_BAD_EGO] += 1
        for j in range(3):
            vel_used[j] = vel[j] if math.isfinite(vel[j]) else 0.0
        ego_stats[_em.S_STATUS] = _em.UNCHECKED
        return -1
    verdict = _em.ego_velocity_check(t_s, points, n_in, rot, vel, ego_params, ego_held,
                                     ego_u, ego_e, ego_idx, ego_best, ego_a, ego_work,
                                     vel_used, ego_stats)
    counters[C_EGO_UNCHECKED + verdict] += 1
    slot_count[newest] = ingest_frame(points, n_in, snr, has_snr, rot, origin, vel_used,
                                      dynamic_threshold_mps, min_range_m, max_range_m,
                                      slots[newest], static_mask, counters)
    n_win = gather_window(slots, slot_count, newest, axis_mask, win, xyz, counters)
    state[1] = n_win
    return n_win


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
def candidates_stage(win: np.ndarray, n_win: int, labels: np.ndarray, n_clusters: int,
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
    counting sort by label). At most ``selected.shape[0]`` clusters become
    candidates, nearest centroid first; the rest are counted as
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
    for c in range(n_clusters):
        sx = sy = sz = 0.0
        first = cluster_start[c]
        last = cluster_start[c + 1]
        for s in range(first, last):
            i = order[s]
            sx += win[i, X]
            sy += win[i, Y]
            sz += win[i, Z]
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
    counters[C_CANDIDATE_OVERFLOW] += n_clusters - kept
    for j in range(kept):
        c = selected[j]
        if _cluster_candidate(win, order, cluster_start[c], cluster_start[c + 1], rot,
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


# ----------------------------------------------------------------------- the owner
def _kernel_ready(a: np.ndarray, dtype: type) -> bool:
    """Whether ``a`` has the type the kernels were compiled (warmed up) for."""
    return a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable


class Candidates:
    """Obstacle candidates of one frame, local NED, float64 (docs/architecture.md).

    Capacity K = ``detection.max_candidates``; rows ``[:count]`` are valid, nearest
    first; ``t_s`` is the frame's time. Beyond the contract's fields:
    ``radial_velocity_mps`` (the mean ego-compensated radial velocity of the
    cluster), ``radial_velocity_var_mps2`` (its variance), ``los_ned`` (the
    unit line of sight from the radar to the centroid) and ``radar_origin_ned_m``
    (the radar's position in NED in this frame), with which the tracker applies
    the Doppler as a measurement of u . v along its own line of sight.
    """

    __slots__ = ("box_max", "box_min", "centroid", "count", "cov", "full_velocity",
                 "los_ned", "meas", "n_points", "radar_origin_ned_m", "radial_velocity_mps",
                 "radial_velocity_var_mps2", "snr_db", "t_s")

    def __init__(self, capacity: int) -> None:
        self.count = 0
        self.t_s = 0.0
        self.meas = np.zeros((capacity, 6))
        self.cov = np.zeros((capacity, 6, 6))
        self.box_min = np.zeros((capacity, 3))
        self.box_max = np.zeros((capacity, 3))
        self.centroid = np.zeros((capacity, 3))
        self.n_points = np.zeros(capacity, dtype=np.int32)
        self.snr_db = np.full(capacity, np.nan)
        self.full_velocity = np.zeros(capacity, dtype=np.bool_)
        self.radial_velocity_mps = np.zeros(capacity)
        self.radial_velocity_var_mps2 = np.zeros(capacity)
        self.los_ned = np.zeros((capacity, 3))
        self.radar_origin_ned_m = np.zeros(3)

    @property
    def capacity(self) -> int:
        return self.meas.shape[0]


class DetectionCounters:
    """Cumulative counts since the detector was made (names: :data:`COUNTER_NAMES`).

    ``counters.nonfinite_points`` etc. read one; :meth:`as_dict` gives them all.
    """

    __slots__ = ("values",)

    def __init__(self) -> None:
        self.values = np.zeros(len(COUNTER_NAMES), dtype=np.int64)

    def __getattr__(self, name: str) -> int:
        try:
            return int(self.values[COUNTER_NAMES.index(name)])
        except ValueError:
            raise AttributeError(name) from None

    def as_dict(self) -> dict[str, int]:
        return {name: int(v) for name, v in zip(COUNTER_NAMES, self.values, strict=True)}

    def reset(self) -> None:
        self.values.fill(0)


def _ego_check_params(ego_cfg: EgoCheckConfig, det_cfg: DetectionConfig) -> np.ndarray:
    """The ego check's parameter vector (``ego_motion.E_*``): its keys, and detection's
    Doppler and angle noise and range gate."""
    p = np.zeros(_em.N_EPARAMS)
    p[_em.E_ENABLED] = 1.0 if ego_cfg.enabled else 0.0
    p[_em.E_MIN_POINTS] = ego_cfg.min_static_points
    p[_em.E_MIN_FRACTION] = ego_cfg.min_inlier_fraction
    p[_em.E_SIGMAS] = ego_cfg.inlier_sigmas
    p[_em.E_TOLERANCE] = ego_cfg.tolerance_mps
    p[_em.E_MAX_CORRECTION] = ego_cfg.max_correction_mps
    p[_em.E_PRIOR_STD] = ego_cfg.prior_std_mps
    p[_em.E_PRIOR_STD_DOWN] = ego_cfg.vertical_prior_std_mps
    p[_em.E_HYPOTHESES] = ego_cfg.hypotheses
    p[_em.E_SIGMA_VR] = det_cfg.velocity_resolution_mps / SQRT12
    p[_em.E_SIGMA_A] = det_cfg.angle_std_rad
    p[_em.E_MIN_RANGE] = det_cfg.min_range_m
    p[_em.E_MAX_RANGE] = det_cfg.max_range_m
    p[_em.E_HOLD] = ego_cfg.hold_s
    w = math.radians(ego_cfg.min_azimuth_spread_deg)
    p[_em.E_MIN_SPREAD] = (w - math.sin(w)) / (2.0 * w)    # a uniform spread of width w
    p[_em.E_CHI2] = chi2_quantile(ego_cfg.agreement_probability, 3)
    p[_em.E_MIN_RANGE_SPAN] = ego_cfg.min_range_span_m
    return p


class Detector:
    """The detection stage's owner: buffers sized once, one kernel call per stage.

    ``Detector(det_cfg, mount_cfg, max_points, ego_cfg)``: ``max_points`` is the most
    points a frame may bring (``radar.max_points``); more are counted and dropped;
    ``ego_cfg`` the ego check (default: the configuration's defaults).
    :meth:`run` fills :attr:`candidates` and returns their number; it never raises
    on bad data, it counts it in :attr:`counters`. After it,
    :attr:`radar_velocity_ned_mps` is the velocity the frame was compensated with and
    :attr:`ego_check` the verdict on the ego velocity (``pipeline.ego_motion``).
    """

    def __init__(self, det_cfg: DetectionConfig, mount_cfg: MountingConfig,
                 max_points: int, ego_cfg: EgoCheckConfig | None = None) -> None:
        if max_points < 1:
            raise ValueError("max_points must be at least 1")
        self.cfg = det_cfg
        self.max_points = int(max_points)
        self._rot_br, self._offset_b = frames.mounting_arrays(mount_cfg)
        self._axis_mask = np.array(_AXES[det_cfg.cluster_axes])
        self._sigma_r = det_cfg.range_resolution_m / SQRT12
        self._sigma_vr = det_cfg.velocity_resolution_mps / SQRT12
        self._cluster_var = np.square(np.asarray(det_cfg.cluster_std_m, dtype=float))
        # the least spread of the lines of sight for a least-squares velocity: the
        # configured span, and never below the directions' own noise (module doc)
        self._span_var = max((det_cfg.min_full_velocity_span_rad / SQRT12) ** 2,
                             det_cfg.angle_std_rad ** 2)
        m = det_cfg.max_window_points
        # inputs converted to the kernels' types (ego: pos, vel, q)
        self._ego = np.zeros(EGO_SIZE)
        self._points_f32 = np.zeros((self.max_points, 4), dtype=np.float32)
        self._snr_f32 = np.zeros(self.max_points, dtype=np.float32)
        self._no_snr = np.zeros(1, dtype=np.float32)
        # the radar's pose in NED of the current frame
        self.rot_ned_from_radar = np.eye(3)
        self.origin_ned_m = np.zeros(3)
        # the ego check: parameters, scratch, the velocity used and the verdict's row
        self._ego_params = _ego_check_params(ego_cfg or EgoCheckConfig(), det_cfg)
        self._ego_held = np.full(_em.N_HELD, np.nan)
        self._ego_u = np.zeros((self.max_points, 4))
        self._ego_e = np.zeros(self.max_points)
        self._ego_idx = np.zeros(self.max_points, dtype=np.int64)
        self._ego_best = np.zeros(self.max_points, dtype=np.int64)
        self._ego_a = np.zeros((3, 3))
        self._ego_work = np.zeros((4, 3))
        self.radar_velocity_ned_mps = np.zeros(3)
        self.ego_check_stats = np.zeros(_em.N_STATS)
        # the last frame's static returns: static_mask[:static_mask_points] (-1 when
        # its pose was unusable: no mask)
        self.static_mask = np.zeros(self.max_points, dtype=np.uint8)
        self.static_mask_points = -1
        self._last_t_s = 0.0
        # sliding window: one slot of dynamic points per frame, the newest in state[0]
        self._slots = np.zeros((det_cfg.window_frames, self.max_points, N_COLUMNS))
        self._slot_count = np.zeros(det_cfg.window_frames, dtype=np.int64)
        self._state = np.zeros(2, dtype=np.int64)
        self.window = np.zeros((m, N_COLUMNS))
        self._xyz = np.zeros((m, 3))
        self._dbscan = _db.DbscanWorkspace(m)
        # per-cluster grouping and candidate selection
        self._cluster_start = np.zeros(m + 2, dtype=np.int32)
        self._order = np.zeros(m, dtype=np.int32)
        self._selected = np.zeros(det_cfg.max_candidates, dtype=np.int32)
        self._selected_range = np.zeros(det_cfg.max_candidates)
        self._scratch = np.zeros((4, 3, 3))
        self.candidates = Candidates(det_cfg.max_candidates)
        self.counters = DetectionCounters()
        self.n_clusters = 0

    @classmethod
    def from_config(cls, cfg: Config, max_points: int | None = None) -> Detector:
        """A detector for ``cfg``; ``max_points`` defaults to ``cfg.radar.max_points``."""
        return cls(cfg.detection, cfg.mounting,
                   cfg.radar.max_points if max_points is None else max_points, cfg.ego_check)

    @property
    def ego_check(self) -> int:
        """The last frame's verdict on the ego velocity (``ego_motion.UNCHECKED`` ...)."""
        return int(self.ego_check_stats[_em.S_STATUS])

    @property
    def ego_may_start(self) -> bool:
        """Whether the last frame may start a manoeuvre (``ego_motion.may_start``)."""
        return bool(_em.may_start(self._last_t_s, self.ego_check, self._ego_held,
                                  self._ego_params))

    @property
    def window_points(self) -> int:
        """Points in the current window (clustered in the last frame)."""
        return int(self._state[1])

    @property
    def labels(self) -> np.ndarray:
        """DBSCAN labels of ``window[:window_points]`` (a view; -1 noise)."""
        return self._dbscan.labels[:self.window_points]

    def reset(self) -> None:
        """Empty the window (e.g. after a gap in the radar stream); counters stay."""
        self._slot_count.fill(0)
        self._state.fill(0)
        self._ego_held.fill(np.nan)
        self.static_mask_points = -1
        self.candidates.count = 0
        self.n_clusters = 0

    def warm_up(self) -> None:
        """Compile (or load from cache) and run every kernel once on dummy data."""
        pts = np.zeros((3, 4), dtype=np.float32)
        pts[:, 1] = (2.0, 2.1, 2.2)
        pts[:, 3] = 1.0
        times = StageTimes()
        q = np.array([1.0, 0.0, 0.0, 0.0])
        saved = self.counters.values.copy()
        for snr in (None, np.zeros(3, dtype=np.float32)):
            self.run(pts, snr, np.zeros(3), np.zeros(3), q, 0.0, times)
        self.counters.values[:] = saved
        self.reset()

    def run(self, points_xyzv: np.ndarray, snr_db: np.ndarray | None,
            ego_pos_ned: np.ndarray, ego_vel_ned: np.ndarray, ego_q: np.ndarray,
            t_s: float, stage_times: StageTimes, n_points: int | None = None) -> int:
        """Detect the obstacle candidates of one radar frame; returns their number.

        ``points_xyzv`` (n, 4) float32 radar-frame (x, y, z, v_r), rows
        ``[:n_points]`` used (default all); ``snr_db`` (n,) or None; the ego state in
        NED with q = (w, x, y, z) body -> NED; ``t_s`` the frame's time, kept as
        the candidates' measurement time (the window counts frames, not seconds).
        Fills :attr:`candidates` and the ``clustering``, ``candidates`` and
        ``boxes`` entries of ``stage_times``.
        """
        counters = self.counters.values
        cands = self.candidates
        self._last_t_s = float(t_s)
        t0 = time.perf_counter_ns()
        pts, n_in, snr, has_snr = self._inputs(points_xyzv, snr_db, n_points)
        ego = self._ego
        ego[EGO_POS:EGO_POS + 3] = ego_pos_ned
        ego[EGO_VEL:EGO_VEL + 3] = ego_vel_ned
        ego[EGO_Q:EGO_Q + 4] = ego_q
        if pts is None:  # the frame still passes: the window moves on, empty
            counters[C_REJECTED] += 1
            pts, n_in, snr, has_snr = self._points_f32, 0, self._no_snr, False
        ws = self._dbscan
        c = self.cfg
        n_win = window_stage(
            pts, n_in, snr, has_snr, ego, self._rot_br, self._offset_b,
            c.dynamic_threshold_mps, c.min_range_m, c.max_range_m, self._axis_mask,
            self.rot_ned_from_radar, self.origin_ned_m, self._slots, self._slot_count,
            self._state, self.window, self._xyz, float(t_s), self._ego_params,
            self._ego_held, self._ego_u, self._ego_e,
            self._ego_idx, self._ego_best, self._ego_a, self._ego_work,
            self.radar_velocity_ned_mps, self.ego_check_stats, self.static_mask, counters)
        self.static_mask_points = min(n_in, self.max_points) if n_win >= 0 else -1
        n_clusters = 0
        if n_win > 0:
            n_clusters = _db.dbscan(
                self._xyz, n_win, c.eps_m, c.min_points, c.brute_force_max_points,
                ws.labels, ws.core, ws.count, ws.stack, ws.neighbours, ws.adjacency,
                ws.adjacency_start, ws.cell_of, ws.cell_order, ws.cell_start)
            counters[C_CLUSTERS] += n_clusters
        t1 = time.perf_counter_ns()
        count = 0
        if n_clusters > 0:
            count = candidates_stage(
                self.window, int(self._state[1]), self._dbscan.labels, n_clusters,
                self.rot_ned_from_radar, self.origin_ned_m, self.radar_velocity_ned_mps,
                self._sigma_r,
                c.angle_std_rad, self._sigma_vr, c.cross_range_velocity_std_mps,
                self._cluster_var, self._span_var, c.max_independent_points, self._cluster_start,
                self._order, self._selected, self._selected_range, cands.meas, cands.cov,
                cands.centroid, cands.n_points, cands.snr_db, cands.full_velocity,
                cands.radial_velocity_mps, cands.radial_velocity_var_mps2,
                cands.los_ned, self._scratch, counters)
        t2 = time.perf_counter_ns()
        if count > 0:
            boxes_stage(self.window, self._cluster_start, self._order, self._selected,
                        count, cands.box_min, cands.box_max)
        t3 = time.perf_counter_ns()
        cands.count = count
        cands.t_s = t_s
        cands.radar_origin_ned_m[:] = self.origin_ned_m
        self.n_clusters = max(n_clusters, 0)
        stage_times.set("clustering", t1 - t0)
        stage_times.set("candidates", t2 - t1)
        stage_times.set("boxes", t3 - t2)
        return count

    def _inputs(self, points: np.ndarray, snr: np.ndarray | None, n_points: int | None,
                ) -> tuple[np.ndarray | None, int, np.ndarray, bool]:
        """The kernels' view of the inputs: (points, n, snr, has_snr), float32 arrays.

        Arrays the kernels were not compiled for (another dtype, not C-contiguous,
        read-only) are copied into the detector's own float32 buffers, so that no
        frame ever triggers a compilation; an array that is not (n, >= 4) numbers
        gives None (the frame is rejected); an SNR array that is not (>= n,) is
        counted and the frame used without SNR.
        """
        if (not isinstance(points, np.ndarray) or points.ndim != 2
                or points.shape[1] < 4 or points.dtype.kind not in "fiu"):
            return None, 0, self._no_snr, False
        n = points.shape[0] if n_points is None else min(int(n_points), points.shape[0])
        if n < 0:
            return None, 0, self._no_snr, False
        m = min(n, self.max_points)  # the kernel counts the rest as overflow
        if not _kernel_ready(points, np.float32):
            self._points_f32[:m] = points[:m, :4]
            points = self._points_f32
        if snr is None:
            return points, n, self._no_snr, False
        if (not isinstance(snr, np.ndarray) or snr.ndim != 1 or snr.shape[0] < m
                or snr.dtype.kind not in "fiu"):
            self.counters.values[C_BAD_SNR] += 1
            return points, n, self._no_snr, False
        if not _kernel_ready(snr, np.float32):
            self._snr_f32[:m] = snr[:m]
            snr = self._snr_f32
        return points, n, snr, True
