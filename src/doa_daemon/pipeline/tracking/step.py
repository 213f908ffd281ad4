"""One frame of the tracker: the candidates accepted at the boundary, the frame's dt, and
the seams in order (predictor, associator, updater, unresolved, deleter, excluder,
re-identifier, initiator, output).
"""

from __future__ import annotations

import math

import numba

from doa_daemon.pipeline.tracking.association import (
    associator,
    excluder,
    split_of_new,
    unresolved,
)
from doa_daemon.pipeline.tracking.imm_step import measurement_kind, output, predictor, updater
from doa_daemon.pipeline.tracking.initiation import (
    forget_all,
    initiator,
    reidentifier,
    remember,
)
from doa_daemon.pipeline.tracking.kalman import N_MEAS, cholesky
from doa_daemon.pipeline.tracking.noise import forget_noise, learn_noise, widen
from doa_daemon.pipeline.tracking.state import (
    C_BAD_TIME,
    C_CAND_OVERFLOW,
    C_CAND_REJECTED,
    C_DELETED,
    C_DROPPED,
    C_EXCLUDED,
    C_FRAMES,
    C_FULL,
    C_OUT_OF_ORDER,
    C_RESETS,
    FLAG_DOPPLER,
    I_DELETE_MISSES,
    KIND_PR,
    KIND_PV,
    NOISE_SCALE,
    NOISE_SCALE_ALONG,
    N_MODELS,
    P_MAX_DT,
    STATUS_FREE,
    all_finite,
    confirm_hit,
    free_track,
)

__all__ = ["tracker_step"]


@numba.njit(cache=True)
def _accept_candidates(st, meas, cov, full, vr, vr_var, origin, box_min, box_max, doppler,
                       n) -> int:
    """Boundary check: finite z and a positive definite R (no ridge); returns the valid count.

    With the detector's candidates (``doppler``), also a finite radial velocity of
    positive finite variance and a finite box. The symmetrised R of the m-th
    accepted candidate goes to st.R[m], its row to st.valid[m], its radial
    velocity, variance and least-squares flag to st.vr[m], st.vr_var[m],
    st.full[m] (without the Doppler every candidate counts as a full (position,
    velocity) measurement), its box's centre and squared half-widths to
    st.box_c[m], st.box_w2[m]; a rejected candidate is counted. With the
    detector's candidates, the position covariance across the line of sight is
    and along it are scaled by the noise scales (:func:`learn_noise`).
    """
    R, L = st.R, st.L
    n_valid = 0
    for j in range(n):
        ok = all_finite(meas[j]) and all_finite(cov[j])
        if ok and doppler:
            ok = (math.isfinite(vr[j]) and math.isfinite(vr_var[j]) and vr_var[j] > 0.0
                  and all_finite(box_min[j]) and all_finite(box_max[j]))
        if ok:
            for r in range(N_MEAS):
                for c in range(N_MEAS):
                    R[n_valid, r, c] = 0.5 * cov[j, r, c] + 0.5 * cov[j, c, r]
            ok = cholesky(R[n_valid], N_MEAS, 0.0, L)   # strictly positive definite
        if ok and doppler and (st.noise[NOISE_SCALE] > 1.0 or st.noise[NOISE_SCALE_ALONG] > 1.0):
            widen(R[n_valid], meas[j], origin, st.noise[NOISE_SCALE] - 1.0,
                   st.noise[NOISE_SCALE_ALONG] - 1.0, st.Hxx)
        if ok:
            st.valid[n_valid] = j
            st.vr[n_valid] = vr[j] if doppler else 0.0
            st.vr_var[n_valid] = vr_var[j] if doppler else 0.0
            st.full[n_valid] = full[j] or not doppler
            for i in range(3):
                st.box_c[n_valid, i] = 0.5 * (box_min[j, i] + box_max[j, i]) if doppler else 0.0
                st.box_w2[n_valid, i] = (0.25 * (box_max[j, i] - box_min[j, i]) ** 2
                                         if doppler else 0.0)
            n_valid += 1
        else:
            st.counters[C_CAND_REJECTED] += 1
    return n_valid


@numba.njit(cache=True)
def _frame_dt(st, t_s) -> float:
    """dt since the previous frame; -1 to ignore the frame. Resets on a long gap."""
    counters = st.counters
    if not math.isfinite(t_s):
        counters[C_BAD_TIME] += 1
        return -1.0
    dt = 0.0
    last = st.clock[0]
    if math.isfinite(last):
        dt = t_s - last
        if not dt > 0.0:
            counters[C_OUT_OF_ORDER] += 1
            return -1.0
        if dt > st.fparams[P_MAX_DT]:
            counters[C_RESETS] += 1
            for k in range(st.status.shape[0]):
                if st.status[k] != STATUS_FREE:
                    counters[C_DELETED] += 1
                    free_track(st, k)
            forget_all(st)
            dt = 0.0
    st.clock[0] = t_s
    counters[C_FRAMES] += 1
    return dt


@numba.njit(cache=True)
def tracker_step(t_s, meas, cov_in, full, vr, vr_var, origin, box_min, box_max, doppler,
                  n_in, st):
    """One frame: predict to t_s, associate, update, delete, re-identify, initiate, output."""
    dt = _frame_dt(st, t_s)
    if dt < 0.0:
        return
    counters = st.counters
    st.flags[FLAG_DOPPLER] = doppler
    forget_noise(st, t_s)
    n = min(n_in, meas.shape[0], st.R.shape[0])
    if n_in > n:
        counters[C_CAND_OVERFLOW] += n_in - n
    n_valid = _accept_candidates(st, meas, cov_in, full, vr, vr_var, origin, box_min, box_max,
                                 doppler, n)
    kind = KIND_PR if doppler else KIND_PV     # what association compares

    n_rows = 0
    for k in range(st.status.shape[0]):
        if st.status[k] != STATUS_FREE:
            st.rows[n_rows] = k
            n_rows += 1
    if n_rows > 0 and dt > 0.0:
        predictor(st, n_rows, dt)
    associator(st, meas, n_rows, n_valid, kind, origin)

    for a in range(n_rows):
        k = st.rows[a]
        m = st.cand_of_row[a]
        st.row_ok[a] = True
        if m >= 0:
            if doppler:
                learn_noise(st, k, meas[st.valid[m]], cov_in[st.valid[m]], origin, t_s)
            st.row_ok[a] = updater(st, k, meas[st.valid[m]], m, measurement_kind(st, m), origin)
            confirm_hit(st, k, t_s)
    if doppler:
        unresolved(st, t_s, meas, n_rows, n_valid, origin)
    for a in range(n_rows):
        k = st.rows[a]
        if st.cand_of_row[a] < 0:
            st.misses[k] += 1
            for q in range(N_MODELS):
                st.mu[k, q] = st.c_pred[k, q]
        healthy = (st.row_ok[a] and all_finite(st.xs[k]) and all_finite(st.Ps[k])
                   and all_finite(st.mu[k]))
        if healthy and st.misses[k] >= st.iparams[I_DELETE_MISSES]:
            counters[C_DELETED] += 1
            remember(st, k, t_s)
            free_track(st, k)
        elif not (healthy and output(st, k)):
            counters[C_DROPPED] += 1
            free_track(st, k)

    excluder(st, meas, n_rows, n_valid, origin)
    reidentifier(st, t_s, meas, n_valid, kind, origin, doppler)

    free = 0
    capacity = st.status.shape[0]
    n_new = 0
    for m in range(n_valid):
        if st.taken[m] or st.excluded[m]:
            continue
        if split_of_new(st, meas, m, n_new, origin):
            st.excluded[m] = True
            counters[C_EXCLUDED] += 1
            continue
        while free < capacity and st.status[free] != STATUS_FREE:
            free += 1
        if free == capacity:
            counters[C_FULL] += 1
            continue
        initiator(st, free, t_s, meas[st.valid[m]], st.R[m])
        if not output(st, free):
            counters[C_DROPPED] += 1
            free_track(st, free)
        else:
            st.open[n_new] = m
            n_new += 1
