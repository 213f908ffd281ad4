"""The ``clustering`` stage's first half: the frame's points in, the sliding window out.

A point enters when it is finite and within the range gate; it is turned into local
NED (:mod:`~doa_daemon.pipeline.frames`), ego-compensated, v_c = v_r + u_L . v_ego,
and kept as dynamic when |v_c| >= ``dynamic_threshold_mps``. The dynamic points fill
the window's newest slot; the window is gathered newest frame first.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline import frames
from doa_daemon.pipeline.detection import ego_motion as _em
from doa_daemon.pipeline.detection.layout import (
    C_BAD_EGO,
    C_DYNAMIC,
    C_EGO_UNCHECKED,
    C_EMPTY,
    C_FRAMES,
    C_INPUT_OVERFLOW,
    C_NONFINITE,
    C_NONFINITE_SNR,
    C_OUT_OF_RANGE,
    C_STATIC,
    C_WINDOW_OVERFLOW,
    EGO_POS,
    EGO_Q,
    EGO_VEL,
    N_COLUMNS,
    SNR,
    UX,
    UY,
    UZ,
    VR,
    X,
)

__all__ = ["window_stage"]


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
    :mod:`~doa_daemon.pipeline.detection.obstacle_map`.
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
    as ``window_overflow_points`` (in every frame that leaves them out). The newest
    frame's points are ``win[:min(slot_count[newest], len(win))]``.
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
    v_ego (:func:`~doa_daemon.pipeline.detection.ego_motion.ego_velocity_check`, its scratch in
    ``ego_*``); ``vel_used`` gets the velocity compensated with (v_ego or the radar's
    own), ``ego_stats`` the check's row and ``static_mask`` the static points
    (:func:`ingest_frame`; untouched when the ego state is unusable). Advances the
    window by one slot (``state[0]``, the newest slot), fills it and gathers the window
    into ``win`` and ``xyz``; returns its number of points (also ``state[1]``; of them
    the newest frame's, the first ones, in ``state[2]``), or -1 when the ego state is
    unusable (the new slot stays empty).
    """
    counters[C_FRAMES] += 1
    newest = (state[0] + 1) % slots.shape[0]
    state[0] = newest
    slot_count[newest] = 0
    state[1] = 0
    state[2] = 0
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
    state[2] = min(slot_count[newest], n_win)
    return n_win
