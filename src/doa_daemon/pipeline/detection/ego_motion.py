"""The radar's own velocity from the Doppler of the static world: a check of the ego state.

Every frame, most returns come from the static world (walls, floor, furniture). A
static point at unit line of sight u (local NED) is measured with the radial
velocity v_r = -u . v_radar (TI's convention, :mod:`.frames`), so with the ego
velocity v_ego that detection compensates with, its compensated radial velocity is

    e_i = v_r,i + u_i . v_ego = u_i . delta,      delta = v_ego - v_radar,

a linear function of the direction, zero when the ego state is right. A moving
object's points do not follow it. The radar's velocity is therefore measured
directly by a robust least-squares fit of delta over the frame's points (Kellner,
Barjenbruch, Klappstein, Dickmann and Dietmayer, "Instantaneous ego-motion
estimation using Doppler radar", ITSC 2013, who fit the 2-D velocity by RANSAC and
then least squares; radar odometry does the same in 3-D). Here:

1. The hypotheses: delta = 0 (the ego state is right) and ``hypotheses`` fits of
   three points each, drawn by a fixed pseudo-random sequence (the kernel is
   deterministic: a replay gives the same answer); each is scored by MSAC's
   truncated loss sum_i min(r_i^2, t^2), r_i = e_i - u_i . delta, t = k sigma_p with
   sigma_p^2 = sigma_vr^2 + sigma_a^2 |v_ego|^2 (the Doppler's quantisation and the
   direction error times the velocity compensated, as in :mod:`.detection`; Torr
   and Zisserman, "MLESAC", CVIU 78(1), 2000). Counting inliers instead would let a
   hypothesis take in a ball's few points by bending the fit of the whole room
   within the threshold.
2. The best hypothesis is refined twice by least squares on its inliers
   (|r_i| <= t), with a ridge towards delta = 0 of prior std ``prior_std_mps``
   horizontally and ``vertical_prior_std_mps`` vertically: directions the frame
   observes poorly (the vertical, from a field of view +-20 deg high, against an
   estimate PX4 takes from its barometer and accelerometers too) stay with the ego
   state,

       delta = (U^T U + sigma_p^2 diag(1/s_h^2, 1/s_h^2, 1/s_v^2))^-1 U^T e.

   A frame whose points do not surround the radar like a static world (the least
   eigenvalue of their horizontal directions' second moment below that of a uniform
   spread of ``min_azimuth_spread_deg``, or their ranges within ``min_range_span_m``)
   cannot be checked, and a fit whose inliers do not is no evidence: a single
   object, even a close and wide one, moves rigidly too, and would pass for the
   world.

3. The verdict. The disagreement must be the world's: the points the ego
   velocity fails to explain must themselves look like a world (at least four, spread
   in azimuth and range as above), since a moving object is compact, and the best
   velocity must explain a convincing world (at least ``min_static_points`` inliers,
   at least ``min_inlier_fraction`` of the points, spread as above). Then:

   * ``AGREES``: |delta| <= ``tolerance_mps``, or delta is not significant (its
     delta^T C^-1 delta, C = sigma_p^2 (U^T U + ridge)^-1 over the inliers, within
     the chi-square(3) quantile of ``agreement_probability``: the vertical, seen from
     +-20 deg, is a noisy estimate), or delta = 0 scores as well: the ego velocity is
     used;
   * ``CORRECTED``: |delta| is at most ``max_correction_mps``, and either the
     disagreement is the world's as above, or the ego velocity explains the world only
     within the inlier band while the best velocity explains every point it does,
     with a lower cost and significantly (a PX4 velocity 100 ms late while braking
     at 6 m/s^2 is 0.6 m/s off, inside the band at 3 m/s but past the dynamic
     split's threshold: the walls became slow tracks): the radar's own
     velocity, v_ego - delta, is what detection compensates with and what the
     avoidance takes as the vehicle's velocity (the obstacles' velocities are then
     relative to the same world). A PX4 velocity late by 0.25 s while the vehicle
     sways, which made the static room look like dozens of moving tracks, is
     corrected this way. The rest of the ego state (position, attitude) is likely as
     late, so the frame, and every frame within ``hold_s`` after it, starts no
     manoeuvre (:func:`may_start`): a frame whose static world disagrees with the ego
     state never starts one on its own (an ongoing manoeuvre keeps its threats);
   * ``DISTRUSTED``: |delta| beyond ``max_correction_mps``: an ego state that far off
     is likely wrong in its position and attitude too. The ego velocity is used, and
     the frame, and every frame within ``hold_s`` after it, starts no manoeuvre
     (:func:`may_start`, :mod:`.barrier`): the static world never starts a manoeuvre,
     not even through a track it made in that frame that fires in the next one.

   Without a world-like disagreement the verdict is ``AGREES`` when the ego velocity
   explains ``min_inlier_fraction`` of the points, else ``UNCHECKED``; and a frame
   with too few points, or too little spread, is ``UNCHECKED`` from the start. None
   of this can take a thrown ball for the world: its points are compact, and a
   correction or a distrust needs a disagreement spread over the scene.

   A frame with too few points to be checked itself, within ``hold_s`` of a frame
   that corrected or distrusted the ego velocity, takes that frame's verdict (and
   its delta): an ego state found wrong a few frames ago is not right now because
   this frame saw little. The memory is that one verdict and the time of the last
   disagreement (correction or distrust), ``hold_s`` long.

The result is the velocity to use (``vel_out``) and a stats row (columns S_*).
Nothing is allocated; the kernel never reads a clock.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline import frames

__all__ = [
    "AGREES",
    "N_HELD",
    "CORRECTED",
    "DISTRUSTED",
    "N_STATS",
    "STATUS_NAMES",
    "UNCHECKED",
    "U_COLUMNS",
    "ego_velocity_check",
    "may_start",
]

UNCHECKED = 0
AGREES = 1
CORRECTED = 2
DISTRUSTED = 3
STATUS_NAMES = ("unchecked", "agrees", "corrected", "distrusted")
#: columns of the per-point scratch u: line of sight (3), range, azimuth atan2(u_y, u_x)
U_COLUMNS = 5

# parameter vector
E_ENABLED = 0
E_MIN_POINTS = 1
E_MIN_FRACTION = 2
E_SIGMAS = 3
E_TOLERANCE = 4
E_MAX_CORRECTION = 5
E_PRIOR_STD = 6
E_HYPOTHESES = 7
E_SIGMA_VR = 8         # Doppler std [m/s]
E_SIGMA_A = 9          # direction std [rad]
E_MIN_RANGE = 10
E_MAX_RANGE = 11
E_HOLD = 12            # an unchecked frame takes a verdict this recent [s]
E_MIN_SPREAD = 13      # least horizontal spread of the directions (lambda_min) [rad^2]
E_CHI2 = 14            # chi-square(3) quantile a significant difference exceeds
E_MIN_RANGE_SPAN = 15  # least spread of the points' ranges (max - min) [m]
E_PRIOR_STD_DOWN = 16  # prior std of delta's vertical component [m/s]
N_EPARAMS = 17

# memory: the last verdict that was neither UNCHECKED nor AGREES, the last distrust
H_T = 0                # its time [s] (NaN: none)
H_STATUS = 1
H_DELTA = 2            # its delta, 3 entries [m/s]
H_CORRECTS = 5         # 1.0: it corrected the velocity (a convincing fit)
H_T_DISAGREE = 6       # time of the last CORRECTED or DISTRUSTED verdict [s] (NaN: none)
N_HELD = 7

# stats row
S_STATUS = 0
S_POINTS = 1           # usable points
S_INLIERS = 2          # inliers of the fitted velocity
S_EGO_INLIERS = 3      # inliers of delta = 0
S_DELTA = 4            # delta = v_ego - v_radar, 3 entries [m/s]
S_SIGMA = 7            # sigma_p [m/s]
S_CORRECTS = 8         # 1.0: vel_out is the radar's own velocity
S_CHI2 = 9             # delta^T C^-1 delta of the fit
N_STATS = 10

#: an azimuth sector that holds more than half of a set of points at one range (within
#: min_range_span_m) makes them an object's
_SECTOR_DEG = 10.0
#: the least number of points the ego velocity fails to explain that can show the world
#: disagrees with it (fewer are one object's or noise)
_MIN_OUTLIERS = 4

_LCG_A = np.uint64(6364136223846793005)
_LCG_C = np.uint64(1442695040888963407)


@numba.njit(cache=True)
def _solve_spd3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> bool:
    """out = a^-1 b for a symmetric positive definite 3x3 a (Cholesky, a = L L^T);
    False when a is not positive definite."""
    d0 = a[0, 0]
    if not d0 > 0.0:
        return False
    l00 = math.sqrt(d0)
    l10 = a[1, 0] / l00
    l20 = a[2, 0] / l00
    d1 = a[1, 1] - l10 * l10
    if not d1 > 0.0:
        return False
    l11 = math.sqrt(d1)
    l21 = (a[2, 1] - l20 * l10) / l11
    d2 = a[2, 2] - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        return False
    l22 = math.sqrt(d2)
    y0 = b[0] / l00                          # L y = b
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    out[2] = y2 / l22                        # L^T x = y
    out[1] = (y1 - l21 * out[2]) / l11
    out[0] = (y0 - l10 * out[1] - l20 * out[2]) / l00
    return True


@numba.njit(cache=True)
def _fit(u: np.ndarray, e: np.ndarray, idx: np.ndarray, count: int, ridge: float,
         ridge_down: float, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> bool:
    """Ridge least squares of e = u . delta over the points idx[:count]."""
    for p in range(3):
        b[p] = 0.0
        for q in range(3):
            a[p, q] = 0.0 if p != q else (ridge if p < 2 else ridge_down)
    for s in range(count):
        i = idx[s]
        for p in range(3):
            b[p] += u[i, p] * e[i]
            for q in range(3):
                a[p, q] += u[i, p] * u[i, q]
    return _solve_spd3(a, b, out)


@numba.njit(cache=True)
def _residual(u: np.ndarray, e: np.ndarray, i: int, delta: np.ndarray) -> float:
    return e[i] - (u[i, 0] * delta[0] + u[i, 1] * delta[1] + u[i, 2] * delta[2])


@numba.njit(cache=True)
def _cost(u: np.ndarray, e: np.ndarray, m: int, delta: np.ndarray, thr: float,
          bound: float) -> float:
    """MSAC's truncated quadratic loss sum_i min(r_i^2, thr^2) of a hypothesis.

    Once the partial sum exceeds ``bound`` (the best cost so far) it is returned as it
    is: every term is >= 0, so the full sum would exceed the bound too, and a caller
    that only compares with the bound decides exactly as on the full sum (the same
    prefix sums, in the same order), without summing the rest.
    """
    c = 0.0
    t2 = thr * thr
    for i in range(m):
        r = _residual(u, e, i, delta)
        c += min(r * r, t2)
        if c > bound:
            return c
    return c


@numba.njit(cache=True)
def _inliers(u: np.ndarray, e: np.ndarray, m: int, delta: np.ndarray, thr: float,
             idx: np.ndarray) -> int:
    """Points with |e_i - u_i . delta| <= thr, their indices into idx; returns how many."""
    n = 0
    for i in range(m):
        if abs(_residual(u, e, i, delta)) <= thr:
            idx[n] = i
            n += 1
    return n


@numba.njit(cache=True)
def _world_like(u: np.ndarray, idx: np.ndarray, count: int, all_points: bool,
                p: np.ndarray) -> bool:
    """Whether the points surround the radar like a static world, not like an object:
    horizontally at least as widely as ``min_azimuth_spread_deg``
    (:func:`_azimuth_spread`), over at least ``min_range_span_m`` of range (an object,
    however close and wide, is at one range to within its size), and with no
    ``_SECTOR_DEG`` azimuth sector holding more than half of them within
    ``min_range_span_m`` of one range (one object's many points and a stray ghost
    elsewhere are not spread; a few static points that happen to share an azimuth
    over several metres of range are). u's columns 3 and 4 hold the
    ranges and the azimuths, atan2(u_y, u_x); the points are u[:count]
    (``all_points``) or u[idx[:count]]. O(count^2): the azimuths are computed once per
    point where u is filled, and a cell stops counting once it holds more than half."""
    if count < 2 or _azimuth_spread(u, idx, count, all_points) < p[E_MIN_SPREAD]:
        return False
    lo, hi = math.inf, -math.inf
    for s in range(count):
        i = s if all_points else idx[s]
        lo = min(lo, u[i, 3])
        hi = max(hi, u[i, 3])
    if hi - lo < p[E_MIN_RANGE_SPAN]:
        return False
    width = math.radians(_SECTOR_DEG)
    for s in range(count):                    # the cell starting at each point
        i = s if all_points else idx[s]
        a0 = u[i, 4]
        inside = 0
        for s2 in range(count):
            j = s2 if all_points else idx[s2]
            d = u[j, 4] - a0
            if d < 0.0:
                d += 2.0 * math.pi
            if d < width and abs(u[j, 3] - u[i, 3]) < p[E_MIN_RANGE_SPAN]:
                inside += 1
                if 2 * inside > count:        # more than half in one cell: decided
                    return False
    return True


@numba.njit(cache=True)
def _azimuth_spread(u: np.ndarray, idx: np.ndarray, count: int, all_points: bool) -> float:
    """lambda_min of the horizontal unit directions' second moment (1/n) sum h h^T: how
    well the points observe both horizontal components of delta. A uniform spread of
    width w about any heading gives (w - sin w) / (2 w), about w^2 / 12 for small w.
    ``all_points``: the first ``count`` rows of u, else the rows idx[:count]."""
    if count < 2:
        return 0.0
    sxx = sxy = syy = 0.0
    for s in range(count):
        i = s if all_points else idx[s]
        hx, hy = u[i, 0], u[i, 1]
        hn = math.sqrt(hx * hx + hy * hy)
        if hn > 1e-9:
            hx /= hn
            hy /= hn
        sxx += hx * hx
        sxy += hx * hy
        syy += hy * hy
    cxx, cxy, cyy = sxx / count, sxy / count, syy / count
    tr = cxx + cyy
    det = cxx * cyy - cxy * cxy
    return tr / 2.0 - math.sqrt(max(tr * tr / 4.0 - det, 0.0))


@numba.njit(cache=True)
def ego_velocity_check(t_s: float, points: np.ndarray, n_in: int, rot: np.ndarray,
                       v_ego: np.ndarray, p: np.ndarray, held: np.ndarray, u: np.ndarray,
                       e: np.ndarray, idx: np.ndarray, best_idx: np.ndarray, a: np.ndarray,
                       work: np.ndarray, vel_out: np.ndarray, stats: np.ndarray) -> int:
    """The frame's static world against the ego velocity (module docstring).

    ``points`` (n, 4) radar-frame (x, y, z, v_r), rows ``[:n_in]``, measured at
    ``t_s``; ``rot`` R_Lr; ``v_ego`` (3,) the ego velocity in NED; ``held`` (N_HELD,)
    the last verdict (read and written). Scratch: u (>= n, U_COLUMNS), e, idx, best_idx
    (>= n,), a (3, 3), work (4, 3). Writes the velocity to compensate with into
    ``vel_out`` (3,) and ``stats`` (N_STATS,); returns the status.
    """
    status = _check(points, n_in, rot, v_ego, p, u, e, idx, best_idx, a, work, vel_out,
                    stats)
    if status == UNCHECKED and p[E_ENABLED] > 0.5 and t_s - held[H_T] <= p[E_HOLD]:
        status = int(held[H_STATUS])
        stats[S_STATUS] = status
        stats[S_CORRECTS] = held[H_CORRECTS]
        for j in range(3):
            stats[S_DELTA + j] = held[H_DELTA + j]
            if held[H_CORRECTS] > 0.5:
                vel_out[j] = v_ego[j] - held[H_DELTA + j]
    elif status == AGREES:
        held[H_T] = math.nan
    elif status != UNCHECKED:
        held[H_T] = t_s
        held[H_STATUS] = status
        held[H_CORRECTS] = stats[S_CORRECTS]
        for j in range(3):
            held[H_DELTA + j] = stats[S_DELTA + j]
    if status == DISTRUSTED or status == CORRECTED:
        held[H_T_DISAGREE] = t_s
    return status


@numba.njit(cache=True)
def may_start(t_s: float, status: int, held: np.ndarray, p: np.ndarray) -> bool:
    """Whether a frame at ``t_s`` with this verdict may start a manoeuvre: its static
    world agrees with the ego state (it is neither corrected nor distrusted), and no
    frame within ``hold_s`` before it disagreed."""
    return (status != DISTRUSTED and status != CORRECTED
            and not (t_s - held[H_T_DISAGREE] <= p[E_HOLD]))


@numba.njit(cache=True)
def _check(points: np.ndarray, n_in: int, rot: np.ndarray, v_ego: np.ndarray,
           p: np.ndarray, u: np.ndarray, e: np.ndarray, idx: np.ndarray,
           best_idx: np.ndarray, a: np.ndarray, work: np.ndarray, vel_out: np.ndarray,
           stats: np.ndarray) -> int:
    """The frame's own verdict (steps 1-3 of the module docstring)."""
    for j in range(3):
        vel_out[j] = v_ego[j]
    for k in range(N_STATS):
        stats[k] = 0.0
    if p[E_ENABLED] < 0.5:
        return UNCHECKED
    n = min(n_in, points.shape[0], u.shape[0])
    m = 0
    for i in range(n):
        finite, x, y, z, v = frames.radar_point(points, i)
        if not finite:
            continue
        r, ux, uy, uz = frames.line_of_sight(rot, x, y, z)
        if r < p[E_MIN_RANGE] or r > p[E_MAX_RANGE] or r == 0.0:
            continue
        u[m, 0] = ux
        u[m, 1] = uy
        u[m, 2] = uz
        u[m, 3] = r
        u[m, 4] = math.atan2(uy, ux)
        e[m] = frames.ego_compensated_radial_velocity(v, ux, uy, uz, v_ego)
        m += 1
    stats[S_POINTS] = m
    min_points = p[E_MIN_POINTS]
    if m < min_points or m < 3 or not _world_like(u, idx, m, True, p):
        return UNCHECKED                # too little of the world to tell
    speed2 = v_ego[0] ** 2 + v_ego[1] ** 2 + v_ego[2] ** 2
    sigma = math.sqrt(p[E_SIGMA_VR] ** 2 + p[E_SIGMA_A] ** 2 * speed2)
    thr = p[E_SIGMAS] * sigma
    ridge = (sigma / p[E_PRIOR_STD]) ** 2
    ridge_down = (sigma / p[E_PRIOR_STD_DOWN]) ** 2
    stats[S_SIGMA] = sigma
    delta = work[0]
    cand = work[1]
    b = work[2]
    for j in range(3):
        delta[j] = 0.0
    ego_cost = _cost(u, e, m, delta, thr, math.inf)
    best_cost = ego_cost
    state = np.uint64(m) * np.uint64(2654435761) + np.uint64(1)
    for _ in range(int(p[E_HYPOTHESES])):
        # three distinct points by a linear congruential sequence (deterministic)
        for s in range(3):
            while True:
                state = state * _LCG_A + _LCG_C
                k = int((state >> np.uint64(33)) % np.uint64(m))
                dup = False
                for s2 in range(s):
                    if idx[s2] == k:
                        dup = True
                if not dup:
                    break
            idx[s] = k
        if not _fit(u, e, idx, 3, ridge, ridge_down, a, b, cand):
            continue
        c = _cost(u, e, m, cand, thr, best_cost)
        if c < best_cost:
            best_cost = c
            for j in range(3):
                delta[j] = cand[j]
    # refine by least squares on the inliers, twice (kept only if MSAC agrees)
    best = _inliers(u, e, m, delta, thr, best_idx)
    for _ in range(2):
        if best < 3 or not _fit(u, e, best_idx, best, ridge, ridge_down, a, b, cand):
            break
        c = _cost(u, e, m, cand, thr, best_cost)
        if c > best_cost:
            break
        best_cost = c
        for j in range(3):
            delta[j] = cand[j]
        best = _inliers(u, e, m, delta, thr, best_idx)
    norm = math.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2)
    # its significance: delta^T C^-1 delta with C = sigma_p^2 (U^T U + ridge)^-1 over
    # the inliers (the normal matrix of the last fit, in a)
    chi2 = 0.0
    if best >= 3 and _fit(u, e, best_idx, best, ridge, ridge_down, a, b, cand):
        for r in range(3):
            for c in range(3):
                chi2 += delta[r] * a[r, c] * delta[c]
        chi2 /= sigma * sigma
    stats[S_CHI2] = chi2
    stats[S_INLIERS] = best
    for j in range(3):
        cand[j] = 0.0
        stats[S_DELTA + j] = delta[j]
    ego_inliers = _inliers(u, e, m, cand, thr, idx)
    stats[S_EGO_INLIERS] = ego_inliers
    # what the ego velocity fails to explain must itself look like a world (spread in
    # azimuth and range), not like an object, which is compact: else it is an object
    n_out = 0
    for i in range(m):
        if abs(e[i]) > thr:
            idx[n_out] = i
            n_out += 1
    world_fails = n_out >= _MIN_OUTLIERS and _world_like(u, idx, n_out, False, p)
    # and the best velocity must explain a convincing world: enough points, a large
    # enough share, world-like
    convincing = (best >= min_points and best >= p[E_MIN_FRACTION] * m
                  and _world_like(u, best_idx, best, False, p))
    # a refinement: the ego velocity explains the world within the inlier band, but
    # the world's own velocity explains every point it does, and significantly better
    refines = (convincing and best >= ego_inliers and ego_cost > best_cost
               and norm > p[E_TOLERANCE] and chi2 > p[E_CHI2]
               and norm <= p[E_MAX_CORRECTION])
    if refines:
        status = CORRECTED
        stats[S_CORRECTS] = 1.0
        for j in range(3):
            vel_out[j] = v_ego[j] - delta[j]
    elif not (world_fails and convincing):
        status = AGREES if ego_inliers >= p[E_MIN_FRACTION] * m else UNCHECKED
    elif norm <= p[E_TOLERANCE] or chi2 <= p[E_CHI2] or ego_cost <= best_cost:
        status = AGREES
    elif norm <= p[E_MAX_CORRECTION]:
        status = CORRECTED
        stats[S_CORRECTS] = 1.0
        for j in range(3):
            vel_out[j] = v_ego[j] - delta[j]
    else:
        status = DISTRUSTED            # a clear disagreement, too large to correct
    stats[S_STATUS] = status
    return status
