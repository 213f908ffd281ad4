"""Acceleration control barrier (ACBF): one half-space per obstacle, and the hold.

Given the trigger's per-obstacle table (:mod:`.trigger`), this stage turns each
threatening obstacle into one linear constraint on the commanded acceleration a
and runs the manoeuvre's hold logic. The projection (:mod:`.projection`) then
finds the closest admissible a to the nominal one.

Barrier on the closest approach. A second-order distance barrier
h = |r|^2 - R^2 cannot steer a lateral-only evasion of a head-on obstacle: its
half-space normal r is along the line of sight, which the lateral plane is
perpendicular to. So the barrier is placed on the miss vector m (the zero-effort
miss, :mod:`.trigger`) along a unit normal n in the plane the UAV may accelerate
in. With a constant correction Delta a = a - a_nom starting after the actuation
delay and lag t_act and held until the closest approach t_ca, the miss grows by
1/2 T^2 Delta a with T = t_ca - t_act (Zarchan, "Tactical and Strategic Missile
Guidance", ch. 2). Requiring the clearance along n to reach the effective
clearance R_eff gives one half-space per obstacle,

    n . a >= n . a_nom + 2 (R_eff - n . m) / T^2.

That is the discrete-time CBF condition h(t_ca) >= 0 of the constant-
acceleration prediction (Agrawal and Sreenath, RSS 2017, with gamma = 1
evaluated at the closest approach). Its demand n . (a - a_nom) is capped at
``barrier_authority`` times full authority along n: min(a_max, s_box), where
s_box is the largest step from a_nom along n inside the box. The vehicle's tilt
limit bounds |a_h| by a_max anyway, and demanding the box's corner would leave
a sliver-shaped feasible set on which coordinate ascent zig-zags. A single
barrier is therefore always feasible. When the clearance cannot be fully reached
in time, it asks for (nearly) full authority, and for T <= 0 the demand is that
cap.

Effective clearance (latency in T above, actuator limit in the cap, obstacle
acceleration in the envelope term):

    R_eff = R_sum + d_cl + max(kappa_C sigma_n, c_alpha sigma_n + theta / sqrt(alpha))
            + 1/2 abar t_ca^2,

where sigma_n^2 = n^T S(t_ca) n. kappa_C = sqrt((1 - eps_i) / eps_i) is
Cantelli's tightening for the per-obstacle risk eps_i = alpha_total / N_c, with
N_c the number of constrained obstacles (Boole's inequality keeps the joint
risk at or below alpha_total). This makes n . m >= R_eff hold with
probability >= 1 - eps_i for *any* distribution with the tracker's mean and
covariance (Calafiore and El Ghaoui, JOTA 130(1), 2006, thm. 3.1). The DR-CVaR
term is the trigger's widening; the larger of the two is used, so both
guarantees hold.

Lateral-only mode (the letter's space constraint): the correction is
restricted to the horizontal plane (N, E) and the vertical keeps the nominal
altitude hold. n is the horizontal part of m, made perpendicular to the
horizontal relative velocity and normalised. For one obstacle the correction is
then perpendicular to the approach.

Which side, and the hold. At the trigger the normal is latched to the current
miss direction. If |m| ~ 0 (dead centre) it is the horizontal perpendicular
z x v, to the right of the approach. Afterwards n follows the miss direction
only while it stays on the latched side (m . n > 0): a noisy estimate that
flips sides must not reverse a manoeuvre in progress. Other obstacles are
constrained while their DR-CVaR loss is positive. Every obstacle is constrained
only while 0 < t_ca <= H. A manoeuvre lasts at least t_min. It ends when no
obstacle is constrained any more (all have passed or left the horizon), and at
t_max at the latest. A new trigger restarts the hold.

Rows are written in the coordinates u of the admissible subspace: (Delta a_N,
Delta a_E) in lateral mode, Delta a in full 3-D mode. So the QP of the
projection is min 1/2 |u|^2 subject to g . u >= h, with the obstacle rows, the
actuator box |a_j| <= a_max (two rows per free axis), and the speed barrier
v . a <= k_v (v_max^2 - |v|^2) / 2 (a first-order CBF on h_v = v_max^2 - |v|^2;
Ames et al., IEEE TAC 62(8), 2017). The speed barrier yields to the obstacle
barriers: when they conflict the projection fails, and the fallback is full
authority along the obstacle normal.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline.trigger import (
    C_ENV,
    C_FIRE,
    C_ID,
    C_LOSS,
    C_MISS,
    C_RANGE,
    C_TCA,
    C_VALID,
    C_VEL,
    C_VREL,
)

__all__ = [
    "N_OUT",
    "N_STATE",
    "barrier_kernel",
]

# parameter vector
Q_R_SUM = 0
Q_D_CL = 1
Q_A_MAX = 2
Q_V_MAX = 3
Q_ALPHA_TOTAL = 4
Q_C_ALPHA = 5
Q_W_THETA = 6
Q_H = 7
Q_T_ACT = 8
Q_HOLD_MIN = 9
Q_HOLD_MAX = 10
Q_LATERAL = 11
Q_SPEED_GAIN = 12
Q_AUTHORITY = 13
N_QPARAMS = 14

# manoeuvre state
S_ACTIVE = 0
S_T_START = 1
S_THREAT_ID = 2
S_THREAT_SLOT = 3
S_N = 4            # latched normal, 3 entries
S_D_T = 7          # range at the latest trigger [m]
S_VREL_T = 8       # relative speed at the latest trigger [m/s]
N_STATE = 9

# per-call outputs
O_TRIGGERED = 0
O_ACTIVE = 1
O_ROWS = 2
O_OBSTACLE_ROWS = 3
O_THREAT_ID = 4
O_WIDEN = 5
O_D_T = 6
O_VREL_T = 7
N_OUT = 8

# row kinds in row_slot (>= 0: the obstacle's slot)
ROW_BOX = -1
ROW_SPEED = -2

# counters
BK_TRIGGERS = 0
BK_MANOEUVRES = 1
BK_ENDED = 2
BK_HOLD_MAX = 3
N_BCOUNTERS = 4

_TINY = 1e-12


@numba.njit(cache=True)
def _default_normal(obs_row: np.ndarray, out: np.ndarray) -> None:
    """Unit horizontal perpendicular z x v = (-v_E, v_N, 0); East when v is vertical."""
    a = -obs_row[C_VEL + 1]
    b = obs_row[C_VEL]
    nn = math.sqrt(a * a + b * b)
    if nn > _TINY:
        out[0] = a / nn
        out[1] = b / nn
    else:
        out[0] = 0.0
        out[1] = 1.0
    out[2] = 0.0


@numba.njit(cache=True)
def _miss_direction(obs_row: np.ndarray, d: int, out: np.ndarray) -> float:
    """out = the admissible part of m, normalised; returns its norm (0: undefined).

    Full mode (d = 3): m itself (m is perpendicular to v). Lateral mode (d = 2): the
    horizontal part of m made perpendicular to the horizontal relative velocity
    v_h. When the obstacle also moves vertically, the horizontal part of m can
    point along the approach, where accelerating changes the time of the closest
    approach, not the miss.
    """
    for j in range(3):
        out[j] = obs_row[C_MISS + j] if j < d else 0.0
    if d == 2:
        vx = obs_row[C_VEL]
        vy = obs_row[C_VEL + 1]
        vh = math.sqrt(vx * vx + vy * vy)
        if vh > _TINY:
            vx /= vh
            vy /= vh
            along = out[0] * vx + out[1] * vy
            out[0] -= along * vx
            out[1] -= along * vy
    s = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if s > _TINY:
        for j in range(3):
            out[j] /= s
    return s


@numba.njit(cache=True)
def _constrained(obs: np.ndarray, i: int, horizon: float, is_threat: bool) -> bool:
    if obs[i, C_VALID] < 0.5:
        return False
    t_ca = obs[i, C_TCA]
    if not (t_ca > 0.0 and t_ca <= horizon):
        return False
    return is_threat or obs[i, C_LOSS] > 0.0


@numba.njit(cache=True)
def barrier_kernel(t_s: float, ego_vel: np.ndarray, a_nom: np.ndarray, obs: np.ndarray,
                   miss_cov: np.ndarray, fired_prev: np.ndarray, q: np.ndarray,
                   state: np.ndarray, g: np.ndarray, h: np.ndarray,
                   row_slot: np.ndarray, row_dir: np.ndarray, row_key: np.ndarray,
                   work3: np.ndarray, out: np.ndarray, counters: np.ndarray) -> int:
    """Hold logic and the projection's rows (module docstring); returns the row count.

    ``a_nom`` must be finite and inside the box. g (M, 3), h (M,), row_slot (M,),
    row_dir (M, 3): the rows, in the subspace coordinates (first d columns of g),
    with the a-space direction of each obstacle row in row_dir. row_key (M,): a
    stable identity per row for warm starts (obstacle: its slot; box face j, side s:
    T + 2 j + s; speed barrier: T + 6), T the slot count. work3 (3,) scratch.
    """
    n_slots = obs.shape[0]
    lateral = q[Q_LATERAL] > 0.5
    d = 2 if lateral else 3
    r_sum = q[Q_R_SUM]
    a_max = q[Q_A_MAX]
    active = state[S_ACTIVE] > 0.5
    for k in range(N_OUT):
        out[k] = 0.0
    # ---- new triggers: a rising edge of the fire flag, or any fire while idle; the
    # manoeuvre's own threat firing again neither re-latches nor counts
    threat_slot = int(state[S_THREAT_SLOT])
    best = -1
    best_loss = -math.inf
    for i in range(n_slots):
        fired = obs[i, C_VALID] > 0.5 and obs[i, C_FIRE] > 0.5
        own = active and i == threat_slot and obs[i, C_ID] == state[S_THREAT_ID]
        if fired and not own and (fired_prev[i] == 0 or not active):
            if obs[i, C_LOSS] > best_loss:
                best_loss = obs[i, C_LOSS]
                best = i
        fired_prev[i] = 1 if fired else 0
    if best >= 0:
        counters[BK_TRIGGERS] += 1
        if not active:
            counters[BK_MANOEUVRES] += 1
        active = True
        state[S_ACTIVE] = 1.0
        state[S_T_START] = t_s
        state[S_THREAT_ID] = obs[best, C_ID]
        state[S_THREAT_SLOT] = best
        state[S_D_T] = obs[best, C_RANGE]
        state[S_VREL_T] = obs[best, C_VREL]
        if _miss_direction(obs[best], d, work3) > _TINY:
            for j in range(3):
                state[S_N + j] = work3[j]
        else:
            _default_normal(obs[best], work3)
            for j in range(3):
                state[S_N + j] = work3[j]
        out[O_TRIGGERED] = 1.0
    if active and t_s - state[S_T_START] >= q[Q_HOLD_MAX]:
        counters[BK_HOLD_MAX] += 1
        active = False
        state[S_ACTIVE] = 0.0
    out[O_D_T] = state[S_D_T]
    out[O_VREL_T] = state[S_VREL_T]
    out[O_THREAT_ID] = -1.0
    if not active:
        return 0
    # ---- obstacle rows
    threat = int(state[S_THREAT_SLOT])
    if threat >= 0 and (obs[threat, C_VALID] < 0.5 or obs[threat, C_ID] != state[S_THREAT_ID]):
        threat = -1                      # the threat's track is gone
    n_c = 0
    for i in range(n_slots):
        if _constrained(obs, i, q[Q_H], i == threat):
            n_c += 1
    eps = q[Q_ALPHA_TOTAL] / (n_c if n_c > 0 else 1)
    kappa_c = math.sqrt((1.0 - eps) / eps)
    m = 0
    for i in range(n_slots):
        if not _constrained(obs, i, q[Q_H], i == threat):
            continue
        mn = _miss_direction(obs[i], d, work3)
        if i == threat:
            dot = 0.0
            for j in range(3):
                dot += work3[j] * state[S_N + j]
            if mn > _TINY and dot > 0.0:
                for j in range(3):
                    state[S_N + j] = work3[j]
            for j in range(3):
                work3[j] = state[S_N + j]
        elif mn <= _TINY:
            _default_normal(obs[i], work3)
        # clearance along n, its std, effective clearance
        c = 0.0
        for j in range(3):
            c += work3[j] * obs[i, C_MISS + j]
        mc = miss_cov[i]
        s2 = 0.0
        for a in range(3):
            for b in range(3):
                s2 += work3[a] * mc[a, b] * work3[b]
        sig = math.sqrt(s2) if s2 > 0.0 else 0.0
        t_ca = obs[i, C_TCA]
        widen = kappa_c * sig
        dr = q[Q_C_ALPHA] * sig + q[Q_W_THETA]
        if dr > widen:
            widen = dr
        widen += 0.5 * obs[i, C_ENV] * t_ca * t_ca
        r_eff = r_sum + q[Q_D_CL] + widen
        # full authority along n: a_max (the tilt limit bounds |a_h|), inside the box
        cap = a_max
        for j in range(d):
            nj = work3[j]
            if nj > _TINY:
                lim = (a_max - a_nom[j]) / nj
            elif nj < -_TINY:
                lim = (-a_max - a_nom[j]) / nj
            else:
                continue
            if lim < cap:
                cap = lim
        if cap < 0.0:
            cap = 0.0
        cap *= q[Q_AUTHORITY]
        t_go = t_ca - q[Q_T_ACT]
        demand = cap
        if t_go > 0.0:
            need = 2.0 * (r_eff - c) / (t_go * t_go)
            if need < demand:
                demand = need
        for j in range(3):
            g[m, j] = work3[j] if j < d else 0.0
            row_dir[m, j] = work3[j]
        h[m] = demand
        row_slot[m] = i
        row_key[m] = i
        if i == threat or out[O_THREAT_ID] < 0.0:
            out[O_THREAT_ID] = obs[i, C_ID]
            out[O_WIDEN] = widen
        m += 1
    out[O_OBSTACLE_ROWS] = m
    if m == 0 and t_s - state[S_T_START] >= q[Q_HOLD_MIN]:
        counters[BK_ENDED] += 1
        state[S_ACTIVE] = 0.0
        return 0
    out[O_ACTIVE] = 1.0
    # ---- actuator box, two rows per free axis: -a_max <= a_nom_j + u_j <= a_max
    for j in range(d):
        for side in range(2):
            sgn = 1.0 if side == 0 else -1.0
            for k in range(3):
                g[m, k] = sgn if k == j else 0.0
                row_dir[m, k] = 0.0
            h[m] = -a_max - sgn * a_nom[j]
            row_slot[m] = ROW_BOX
            row_key[m] = n_slots + 2 * j + side
            m += 1
    # ---- speed barrier: -v[:d] . u >= v . a_nom - k_v (v_max^2 - |v|^2) / 2
    vv = ego_vel[0] ** 2 + ego_vel[1] ** 2 + ego_vel[2] ** 2
    gg = 0.0
    for j in range(d):
        gg += ego_vel[j] * ego_vel[j]
    if gg > _TINY:
        va = ego_vel[0] * a_nom[0] + ego_vel[1] * a_nom[1] + ego_vel[2] * a_nom[2]
        for k in range(3):
            g[m, k] = -ego_vel[k] if k < d else 0.0
            row_dir[m, k] = 0.0
        h[m] = va - 0.5 * q[Q_SPEED_GAIN] * (q[Q_V_MAX] ** 2 - vv)
        row_slot[m] = ROW_SPEED
        row_key[m] = n_slots + 6
        m += 1
    out[O_ROWS] = m
    return m
