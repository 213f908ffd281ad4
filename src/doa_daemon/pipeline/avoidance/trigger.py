"""DR-CVaR avoidance trigger: when to avoid, and by how much to widen the clearance.

Notation, in local NED and per confirmed track i: r = p_ego - p_i and
v = v_ego - v_i are the relative position and velocity. Sigma_i is the tracker's
(x, y, z, vx, vy, vz) covariance, R_sum = r_ego + r_obstacle, and abar_i is the
obstacle's acceleration envelope from the sliding-mode differentiator. The
differentiator runs on the track's filtered position at every call, starting
from the track's pos, vel and acc; a new track_id in the slot, a gap beyond
``smd_max_gap_s`` or time going back restarts it. The ego state is taken as
exact, so the relative covariance is the obstacle's.

1. Prediction over the grid t_k = k Delta, k = 0..floor(tau / Delta), plus the
   closest-approach time t_ca. The relative motion is predicted at constant
   velocity, mu(t) = r + v t, with covariance propagated from the track,
   S(t) = S_pp + t (S_pv + S_vp) + t^2 S_vv. The closest approach is
   t_ca = clip(-r.v / |v|^2, 0, tau) and the miss vector is m = mu(t_ca)
   (the zero-effort miss of guidance theory; Zarchan, "Tactical and Strategic
   Missile Guidance", ch. 2).

2. DR-CVaR clearance loss. The loss is linearised along the predicted line of
   sight u(t) = mu/|mu| (Blackmore, Ono and Williams, IEEE T-RO 27(6), 2011;
   Zhu and Alonso-Mora, RA-L 4(2), 2019):
   l(t) = R_sum + 1/2 abar t^2 - u . x, with x ~ (mu, S). Under the tracker's
   Gaussian N(mu, S) its CVaR at tail probability alpha is
   R_sum + 1/2 abar t^2 - |mu| + c_alpha sigma, where
   c_alpha = phi(Phi^-1(1 - alpha)) / alpha (2.665 at alpha = 0.01) and
   sigma^2 = u^T S u (Rockafellar and Uryasev, J. Risk 2(3), 2000).
   Over the type-2 Wasserstein ball of radius theta around that Gaussian, the
   worst case adds theta / sqrt(alpha) (0.5 m at theta = 0.05). That is the
   W_p-ball AVaR bound with p = 2 (Pflug, Pichler and Wozabal, J. Banking &
   Finance 36(2), 2012, prop. 1). So

       l_DR(t) = R_sum - |mu(t)| + delta(t),
       delta(t) = c_alpha sigma(t) + theta / sqrt(alpha) + 1/2 abar t^2,

   and delta is the widening of the clearance. The obstacle is a risk when
   L = max_k l_DR(t_k) > 0.

3. When to act. A risk need not be acted on at once; acting too early would
   commit on the large cross-range uncertainty of a young track. Radar measures
   range and range rate far better than cross-range position, so the timing
   uses only those. For constant relative velocity the range is convex in time
   (r'' = (|v|^2 - r'^2) / r >= 0). With the acceleration bounded by
   abar_rel = abar + |a_nominal|,

       |r(t)| >= |r| + r' t - 1/2 abar_rel t^2,

   and the obstacle cannot come within R_sum before
   t_hit = 2 rho / (-r' + sqrt(r'^2 + 2 abar_rel rho)), with rho = |r| - R_sum.
   This bound is exact for a head-on approach. The displacement needed to clear
   the worst case is D = min(L, R_sum): the DR-CVaR penetration L, at most R_sum,
   which a dead-centre hit needs in any lateral direction (section III's t_evade
   plans for the same R_sum). The vehicle's response is modelled as it is
   measured (notes/px4-offboard.md; ``doa-daemon identify`` fits it): nothing for
   the actuation delay and lag t_act, then the *achievable* lateral acceleration
   a_lat, which for PX4 is far below the commanded a_max (6 m/s^2 peak for a
   15 m/s^2 command). Moving D then takes t_need = t_act + sqrt(2 D / a_lat),
   which fits the PX4 SITL response to 3 ms for D = 0.5..2 m
   (sim/vehicle.PX4_SITL: t_act 0.18 s, a_lat 5.3 m/s^2). The trigger fires when

       L > 0   and   r' < 0   and   t_hit <= k_t t_need + t_dec   and   |v_i| >= v_min,

   t_dec being the time until the next decision can act on the obstacle (one frame
   plus t_end, plus the time until the radar may next see it, ``look_gap_s``),
   r' < 0 restricting it to closing obstacles, and k_t >= 1 the timing margin:
   the decision is not a bet on the last feasible moment of the model, it keeps
   (k_t - 1) t_need in hand for a vehicle slower than configured (a vehicle 30 %
   slower than the PX4 fit needs 16 % more time for the same displacement).
   A ball that passes 3 m away is not a risk once its track has converged; a ball
   aimed at the UAV fires with R_sum + v k_t t_need to spare, beyond section III's
   d_crit. v_min (``min_obstacle_speed_mps``) keeps obstacles that move like the
   static world from firing: a wall the vehicle drifts towards, or a scatterer that
   a briefly wrong ego velocity made into a track, is not a thrown object.

The per-obstacle results go into a (T, N_COLS) table (columns C_*) and the
miss covariance S(t_ca) into (T, 3, 3), which the barrier (:mod:`.barrier`)
reads. Kernels are Numba nopython and allocate nothing.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numba
import numpy as np

from doa_daemon.pipeline.avoidance.differentiator import smd_envelope, smd_reset, smd_step

__all__ = [
    "C_ENV", "C_FIRE", "C_ID", "C_LOSS", "C_MISS", "C_RANGE", "C_RANGE_RATE", "C_SIGMA",
    "C_TCA", "C_THIT", "C_TNEED", "C_VALID", "C_VEL", "C_VREL", "C_WIDEN", "N_COLS",
    "NEVER_S",
    "cantelli_kappa",
    "evaluate_obstacle",
    "gaussian_cvar_coefficient",
    "trigger_kernel",
]

# per-obstacle table columns
C_VALID = 0        # 1.0: confirmed track with finite state this call
C_ID = 1           # track_id
C_RANGE = 2        # |r| [m]
C_RANGE_RATE = 3   # r' [m/s] (negative: closing)
C_VREL = 4         # |v| [m/s]
C_TCA = 5          # closest-approach time, clipped to [0, tau] [s]
C_MISS = 6         # miss vector m = r + v t_ca, 3 columns [m]
C_SIGMA = 9        # std of m along m/|m| [m]
C_ENV = 12         # acceleration envelope abar [m/s^2]
C_LOSS = 13        # L = max_k l_DR(t_k) [m]
C_WIDEN = 14       # delta at the worst grid time [m]
C_THIT = 15        # t_hit [s] (NEVER_S when it cannot come within R_sum)
C_TNEED = 16       # t_need [s]
C_FIRE = 17        # 1.0: the trigger fires for this obstacle
C_VEL = 18         # relative velocity v = v_ego - v_i, 3 columns [m/s]
N_COLS = 21

#: "never" for times (finite, so that no inf or NaN leaves the stage) [s]
NEVER_S = 1.0e9

# parameter vector (built by the owner from AvoidanceConfig)
P_R_SUM = 0
P_C_ALPHA = 1
P_W_THETA = 2
P_TAU = 3
P_DELTA = 4
P_T_ACT = 5
P_T_DEC = 6
P_SMD_GAMMA = 7
P_SMD_L0 = 8
P_SMD_L1 = 9
P_SMD_L2 = 10
P_SMD_EPS = 11
P_SMD_GAP = 12
P_A_LAT = 13       # achievable lateral acceleration a_lat [m/s^2]
P_MARGIN = 14      # timing margin k_t
P_D_MAX = 15       # largest displacement the timing plans for, R_sum [m]
P_MIN_SPEED = 16   # an obstacle slower than this over the ground never fires [m/s]
N_PARAMS = 17

# counters written by the kernel (the owner's trigger counter array)
K_NONFINITE_TRACKS = 0
K_CONSIDERED = 1
K_RISK = 2
K_FIRE = 3
K_SLOW = 4         # would have fired, but moves like the static world
N_COUNTERS = 5

_TINY = 1e-12


def gaussian_cvar_coefficient(alpha: float) -> float:
    """c_alpha = phi(Phi^-1(1 - alpha)) / alpha: CVaR_alpha of N(0, 1) (2.665 at 0.01)."""
    nd = NormalDist()
    return nd.pdf(nd.inv_cdf(1.0 - alpha)) / alpha


def cantelli_kappa(epsilon: float) -> float:
    """sqrt((1 - eps) / eps): Cantelli's one-sided bound P(X <= mu - k s) <= eps."""
    return math.sqrt((1.0 - epsilon) / epsilon)


@numba.njit(cache=True)
def _finite_track(pos: np.ndarray, vel: np.ndarray, cov: np.ndarray) -> bool:
    for k in range(3):
        if not (math.isfinite(pos[k]) and math.isfinite(vel[k])):
            return False
    for a in range(6):
        if not (cov[a, a] >= 0.0):
            return False
        for b in range(6):
            if not math.isfinite(cov[a, b]):
                return False
    return True


@numba.njit(cache=True)
def _sigma_along(cov: np.ndarray, t: float, u0: float, u1: float, u2: float) -> float:
    """sqrt(u^T S(t) u), S(t) = S_pp + t (S_pv + S_vp) + t^2 S_vv."""
    s = 0.0
    u = (u0, u1, u2)
    for a in range(3):
        for b in range(3):
            sab = cov[a, b] + t * (cov[a, 3 + b] + cov[3 + a, b]) + t * t * cov[3 + a, 3 + b]
            s += u[a] * sab * u[b]
    return math.sqrt(s) if s > 0.0 else 0.0


@numba.njit(cache=True)
def _sigma_max(cov: np.ndarray, t: float) -> float:
    """sqrt(trace S(t)): bounds the std along any direction (for |mu| ~ 0)."""
    s = 0.0
    for a in range(3):
        s += cov[a, a] + 2.0 * t * cov[a, 3 + a] + t * t * cov[3 + a, 3 + a]
    return math.sqrt(s) if s > 0.0 else 0.0


@numba.njit(cache=True)
def evaluate_obstacle(r0: float, r1: float, r2: float, v0: float, v1: float, v2: float,
                      ci: np.ndarray, env: float, a_nom_norm: float, p: np.ndarray,
                      row: np.ndarray, mc: np.ndarray) -> bool:
    """Fill one obstacle's table row from its relative kinematics; True when it fires.

    r = p_ego - p_obs and v = v_ego - v_obs (local NED), ``ci`` the obstacle's
    (x, y, z, vx, vy, vz) covariance, ``env`` its acceleration envelope abar.
    Writes every column but C_VALID, C_ID and C_FIRE (the caller's), and the miss
    covariance S(t_ca) into ``mc`` (3, 3). Sections 1-3 of the module docstring.
    """
    r_sum = p[P_R_SUM]
    c_alpha = p[P_C_ALPHA]
    w_theta = p[P_W_THETA]
    tau = p[P_TAU]
    delta = p[P_DELTA]
    n_grid = int(math.floor(tau / delta + 1e-9)) + 1
    rn = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    rv = r0 * v0 + r1 * v1 + r2 * v2
    vv = v0 * v0 + v1 * v1 + v2 * v2
    rdot = rv / rn if rn > _TINY else 0.0
    t_ca = -rv / vv if vv > _TINY else 0.0
    if t_ca < 0.0:
        t_ca = 0.0
    elif t_ca > tau:
        t_ca = tau
    # ---- DR-CVaR loss over the grid and at t_ca
    loss_max = -math.inf
    widen_at = 0.0
    for k in range(n_grid + 1):
        t = k * delta if k < n_grid else t_ca
        m0 = r0 + v0 * t
        m1 = r1 + v1 * t
        m2 = r2 + v2 * t
        mn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if mn > _TINY:
            sig = _sigma_along(ci, t, m0 / mn, m1 / mn, m2 / mn)
        else:
            sig = _sigma_max(ci, t)
        widen = c_alpha * sig + w_theta + 0.5 * env * t * t
        loss = r_sum - mn + widen
        if loss > loss_max:
            loss_max = loss
            widen_at = widen
        if k == n_grid:
            row[C_MISS] = m0
            row[C_MISS + 1] = m1
            row[C_MISS + 2] = m2
            row[C_SIGMA] = sig
    for a in range(3):
        for b in range(3):
            mc[a, b] = (ci[a, b] + t_ca * (ci[a, 3 + b] + ci[3 + a, b])
                        + t_ca * t_ca * ci[3 + a, 3 + b])
    # ---- timing: earliest possible entry into R_sum, time needed to evade
    rho = rn - r_sum
    abar = env + a_nom_norm
    if rho <= 0.0:
        t_hit = 0.0
    else:
        den = -rdot + math.sqrt(rdot * rdot + 2.0 * abar * rho)
        t_hit = 2.0 * rho / den if den > _TINY else NEVER_S
        if t_hit > NEVER_S:
            t_hit = NEVER_S
    need = loss_max if loss_max > 0.0 else 0.0
    if need > p[P_D_MAX]:
        need = p[P_D_MAX]
    t_need = p[P_T_ACT] + math.sqrt(2.0 * need / p[P_A_LAT])
    row[C_RANGE] = rn
    row[C_RANGE_RATE] = rdot
    row[C_VREL] = math.sqrt(vv)
    row[C_TCA] = t_ca
    row[C_ENV] = env
    row[C_LOSS] = loss_max
    row[C_WIDEN] = widen_at
    row[C_THIT] = t_hit
    row[C_TNEED] = t_need
    row[C_VEL] = v0
    row[C_VEL + 1] = v1
    row[C_VEL + 2] = v2
    return loss_max > 0.0 and rdot < 0.0 and t_hit <= p[P_MARGIN] * t_need + p[P_T_DEC]


@numba.njit(cache=True)
def trigger_kernel(t_s: float, ego_pos: np.ndarray, ego_vel: np.ndarray,
                   a_nom: np.ndarray, status: np.ndarray, track_id: np.ndarray,
                   pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, cov: np.ndarray,
                   smd_z: np.ndarray, smd_id: np.ndarray, smd_t: np.ndarray,
                   p: np.ndarray, obs: np.ndarray, miss_cov: np.ndarray,
                   counters: np.ndarray) -> int:
    """Evaluate the trigger for every track slot; returns how many obstacles fire.

    Only confirmed tracks (status 2) with a finite state and a covariance with
    non-negative diagonal count; the others are marked invalid (C_VALID 0), and
    those that are non-finite are counted. The ego state and ``a_nom`` must be
    finite (the owner checks). Updates the differentiator state of each slot.
    """
    a_nom_norm = math.sqrt(a_nom[0] ** 2 + a_nom[1] ** 2 + a_nom[2] ** 2)
    n_fire = 0
    n_slots = status.shape[0]
    for i in range(n_slots):
        for c in range(N_COLS):
            obs[i, c] = 0.0
        if status[i] != 2:
            smd_id[i] = -1
            continue
        if not _finite_track(pos[i], vel[i], cov[i]):
            counters[K_NONFINITE_TRACKS] += 1
            smd_id[i] = -1
            continue
        counters[K_CONSIDERED] += 1
        # ---- sliding-mode differentiator of the obstacle position
        z = smd_z[i]
        dt = t_s - smd_t[i]
        if smd_id[i] != track_id[i] or dt < 0.0 or dt > p[P_SMD_GAP]:
            smd_reset(z, pos[i], vel[i], acc[i])
        elif dt > 0.0:
            smd_step(z, pos[i], dt, p[P_SMD_GAMMA], p[P_SMD_L0], p[P_SMD_L1],
                     p[P_SMD_L2], p[P_SMD_EPS])
        smd_id[i] = track_id[i]
        smd_t[i] = t_s
        fire = evaluate_obstacle(ego_pos[0] - pos[i, 0], ego_pos[1] - pos[i, 1],
                                 ego_pos[2] - pos[i, 2], ego_vel[0] - vel[i, 0],
                                 ego_vel[1] - vel[i, 1], ego_vel[2] - vel[i, 2],
                                 cov[i], smd_envelope(z), a_nom_norm, p, obs[i],
                                 miss_cov[i])
        obs[i, C_VALID] = 1.0
        obs[i, C_ID] = track_id[i]
        if obs[i, C_LOSS] > 0.0:
            counters[K_RISK] += 1
        # an obstacle that moves like the static world (slower than the least speed
        # over the ground) is not a thrown object: it never fires
        speed2 = vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2
        if fire and speed2 < p[P_MIN_SPEED] ** 2:
            fire = False
            counters[K_SLOW] += 1
        if fire:
            obs[i, C_FIRE] = 1.0
            counters[K_FIRE] += 1
            n_fire += 1
    return n_fire
