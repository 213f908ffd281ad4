"""The threats a manoeuvre remembers: stored, predicted without a track, taken up again.

A threat is kept until it has passed the vehicle (plus ``pass_margin_s``) and is
predicted at constant velocity for at most ``max_coast_s`` while no track backs it;
a new track near its prediction continues it (:func:`near_threat`). Everything here
is bounded in time and in size: nothing outlives the manoeuvre.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline.avoidance.layout import (
    M_ENV,
    M_ID,
    M_POS,
    M_SLOT,
    M_T,
    M_T_PASS,
    M_T_SEEN,
    M_VEL,
    TINY,
)
from doa_daemon.pipeline.avoidance.trigger import (
    C_ENV,
    C_ID,
    C_MISS,
    C_TCA,
    C_VALID,
    C_VEL,
    N_COLS,
    evaluate_obstacle,
)

__all__ = ["near_threat", "predict_threat", "store_threat", "update_pass_time"]

#: a re-identified track's velocity may differ from the threat's by this at least [m/s]
_REID_DV_MIN_MPS = 2.0


@numba.njit(cache=True)
def store_threat(mem: np.ndarray, mem_cov: np.ndarray, mem_obs: np.ndarray,
                  mem_mc: np.ndarray, k: int, slot: int, t_s: float, obs: np.ndarray,
                  miss_cov: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                  cov: np.ndarray) -> None:
    """Refresh threat k from track ``slot``: its state, table row, miss covariance,
    envelope and pass time."""
    mem[k, M_ID] = obs[slot, C_ID]
    mem[k, M_SLOT] = slot
    mem[k, M_T] = t_s
    mem[k, M_T_SEEN] = t_s
    for j in range(3):
        mem[k, M_POS + j] = pos[slot, j]
        mem[k, M_VEL + j] = vel[slot, j]
    for a in range(6):
        for b in range(6):
            mem_cov[k, a, b] = cov[slot, a, b]
    for j in range(N_COLS):
        mem_obs[k, j] = obs[slot, j]
    for a in range(3):
        for b in range(3):
            mem_mc[k, a, b] = miss_cov[slot, a, b]
    mem[k, M_ENV] = obs[slot, C_ENV]
    update_pass_time(mem, k, t_s, obs[slot], vel[slot])


@numba.njit(cache=True)
def update_pass_time(mem: np.ndarray, k: int, t_s: float, row: np.ndarray,
                      v_obs: np.ndarray) -> None:
    """Threat k's predicted pass time, while the obstacle is still ahead (once it is
    behind, the last prediction stands and the threat expires pass_margin_s later)."""
    ahead = _time_to_pass(row, v_obs)
    if ahead > 0.0 or mem[k, M_T_PASS] == 0.0:
        mem[k, M_T_PASS] = t_s + ahead


@numba.njit(cache=True)
def _time_to_pass(row: np.ndarray, v_obs: np.ndarray) -> float:
    """Time until the obstacle crosses the plane through the vehicle normal to its own
    velocity: (p_ego - p_obs) . v_obs / |v_obs|^2, with p_ego - p_obs = m - v t_ca
    (whatever the vehicle itself does meanwhile); 0 once it is behind."""
    vv = v_obs[0] ** 2 + v_obs[1] ** 2 + v_obs[2] ** 2
    if not vv > TINY:
        return 0.0
    t_ca = row[C_TCA]
    s = 0.0
    for j in range(3):
        r_j = row[C_MISS + j] - row[C_VEL + j] * t_ca
        s += r_j * v_obs[j]
    return s / vv if s > 0.0 else 0.0


@numba.njit(cache=True)
def predict_threat(mem: np.ndarray, mem_cov: np.ndarray, k: int, t_s: float,
                    ego_pos: np.ndarray, ego_vel: np.ndarray, a_nom_norm: float,
                    tp: np.ndarray, row: np.ndarray, mc: np.ndarray,
                    work66: np.ndarray) -> None:
    """Threat k's table row from its stored state predicted to ``t_s`` (constant velocity)."""
    dt = t_s - mem[k, M_T]
    if dt < 0.0:
        dt = 0.0
    c = mem_cov[k]
    # S(dt) of the constant-velocity prediction: [[Spp + dt (Spv + Svp) + dt^2 Svv,
    # Spv + dt Svv], [Svp + dt Svv, Svv]]
    for a in range(3):
        for b in range(3):
            work66[a, b] = (c[a, b] + dt * (c[a, 3 + b] + c[3 + a, b])
                            + dt * dt * c[3 + a, 3 + b])
            work66[a, 3 + b] = c[a, 3 + b] + dt * c[3 + a, 3 + b]
            work66[3 + a, b] = c[3 + a, b] + dt * c[3 + a, 3 + b]
            work66[3 + a, 3 + b] = c[3 + a, 3 + b]
    p0 = mem[k, M_POS] + mem[k, M_VEL] * dt
    p1 = mem[k, M_POS + 1] + mem[k, M_VEL + 1] * dt
    p2 = mem[k, M_POS + 2] + mem[k, M_VEL + 2] * dt
    for j in range(N_COLS):
        row[j] = 0.0
    evaluate_obstacle(ego_pos[0] - p0, ego_pos[1] - p1, ego_pos[2] - p2,
                      ego_vel[0] - mem[k, M_VEL], ego_vel[1] - mem[k, M_VEL + 1],
                      ego_vel[2] - mem[k, M_VEL + 2], work66, mem[k, M_ENV], a_nom_norm,
                      tp, row, mc)
    row[C_VALID] = 1.0
    row[C_ID] = mem[k, M_ID]


@numba.njit(cache=True)
def near_threat(mem: np.ndarray, mem_cov: np.ndarray, k: int, t_s: float,
                 pos: np.ndarray, vel: np.ndarray, slot: int, gate_m: float) -> float:
    """Distance of track ``slot`` from threat k's prediction, or inf when it is not the
    same ball: outside the gate, moving otherwise, or the threat has already passed.

    The gate is ``gate_m`` plus three standard deviations of the predicted position,
    at most 3 ``gate_m`` (a long prediction must not capture whatever comes along);
    the velocities must agree within the larger of 2 m/s and half the threat's speed.
    """
    if t_s > mem[k, M_T_PASS]:
        return math.inf
    dt = t_s - mem[k, M_T]
    if dt < 0.0:
        dt = 0.0
    c = mem_cov[k]
    var = 0.0
    d2 = 0.0
    dv2 = 0.0
    speed2 = 0.0
    for j in range(3):
        var += c[j, j] + 2.0 * dt * c[j, 3 + j] + dt * dt * c[3 + j, 3 + j]
        e = pos[slot, j] - (mem[k, M_POS + j] + mem[k, M_VEL + j] * dt)
        d2 += e * e
        dv = vel[slot, j] - mem[k, M_VEL + j]
        dv2 += dv * dv
        speed2 += mem[k, M_VEL + j] ** 2
    dv_max = max(_REID_DV_MIN_MPS, 0.5 * math.sqrt(speed2))
    if dv2 > dv_max * dv_max:
        return math.inf
    d = math.sqrt(d2)
    limit = gate_m + min(3.0 * math.sqrt(var if var > 0.0 else 0.0), 2.0 * gate_m)
    return d if d <= limit else math.inf
