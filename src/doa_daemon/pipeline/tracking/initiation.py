"""A track's life: initiation, confirmation, the memory of deleted tracks, re-identification."""

from __future__ import annotations

import math

import numba

from doa_daemon.pipeline.tracking.association import assign, pair_cost
from doa_daemon.pipeline.tracking.imm_step import (
    measurement_kind,
    output,
    persistence,
    predict_models,
    updater,
)
from doa_daemon.pipeline.tracking.kalman import MODEL_CA, N_MEAS
from doa_daemon.pipeline.tracking.state import (
    C_CREATED,
    C_DROPPED,
    C_FULL,
    C_REIDENTIFIED,
    G_ASSOC,
    I_CONFIRM_HITS,
    KIND_DIMS,
    N_MODELS,
    P_INIT_ACC_VAR,
    P_INIT_MU,
    P_REID_S,
    STATUS_CONFIRMED,
    STATUS_FREE,
    STATUS_TENTATIVE,
    all_finite,
    confirm_hit,
    copy1,
    copy2,
    copy3,
    free_track,
)

__all__ = ["forget_all", "initiator", "reidentifier", "remember"]


@numba.njit(cache=True)
def initiator(st, k, t_s, z, R):
    """Start track k from measurement z with covariance R (pos/vel) and the next id."""
    fp = st.fparams
    st.xs[k, :, :] = 0.0
    st.Ps[k, :, :, :] = 0.0
    for m in range(N_MODELS):
        for r in range(N_MEAS):
            st.xs[k, m, r] = z[r]
            for c in range(N_MEAS):
                st.Ps[k, m, r, c] = R[r, c]
        st.mu[k, m] = fp[P_INIT_MU + m]
    for i in range(3):
        st.Ps[k, MODEL_CA, N_MEAS + i, N_MEAS + i] = fp[P_INIT_ACC_VAR + i]
    st.track_id[k] = st.next_id[0]
    st.next_id[0] += 1
    st.hits[k] = 1
    st.misses[k] = 0
    st.last_update_s[k] = t_s
    confirmed = st.hits[k] >= st.iparams[I_CONFIRM_HITS]
    st.status[k] = STATUS_CONFIRMED if confirmed else STATUS_TENTATIVE
    st.counters[C_CREATED] += 1


@numba.njit(cache=True)
def remember(st, k, t_s):
    """Keep deleted track k (its states as predicted to t_s) for re-identification.

    The memory holds as many tracks as the tracker; when it is full the entry
    updated longest ago gives way.
    """
    if not st.fparams[P_REID_S] > 0.0:
        return
    e = -1
    for i in range(st.lost_valid.shape[0]):
        if not st.lost_valid[i]:
            e = i
            break
    if e < 0:
        e = 0
        for i in range(1, st.lost_valid.shape[0]):
            if st.lost_last_update_s[i] < st.lost_last_update_s[e]:
                e = i
    st.lost_valid[e] = True
    st.lost_id[e] = st.track_id[k]
    st.lost_status[e] = st.status[k]
    st.lost_hits[e] = st.hits[k]
    st.lost_t[e] = t_s
    st.lost_last_update_s[e] = st.last_update_s[k]
    copy2(st.lost_xs[e], st.xs[k])
    copy3(st.lost_Ps[e], st.Ps[k])
    copy1(st.lost_mu[e], st.mu[k])


@numba.njit(cache=True)
def forget_all(st):
    for e in range(st.lost_valid.shape[0]):
        st.lost_valid[e] = False


@numba.njit(cache=True)
def _free_slot(st) -> int:
    for k in range(st.status.shape[0]):
        if st.status[k] == STATUS_FREE:
            return k
    return -1


@numba.njit(cache=True)
def reidentifier(st, t_s, meas, n_valid, kind, origin, doppler):
    """Continue deleted tracks with the open candidates that fall inside their gates.

    Open: neither assigned nor excluded. A remembered track last updated within
    ``reidentify_s`` is predicted (interaction and CV/CA) from the time of its
    states to t_s; the open candidates are assigned to these predictions as to
    live tracks (same costs, same gate), and a matched one restarts the track in
    a free slot with its id, status and hits, updated with the candidate.
    """
    reid = st.fparams[P_REID_S]
    gate = st.gates[G_ASSOC, KIND_DIMS[kind]]
    n_open = 0
    for m in range(n_valid):
        if not (st.taken[m] or st.excluded[m]):
            st.open[n_open] = m
            n_open += 1
    n_lost = 0
    for e in range(st.lost_valid.shape[0]):
        if st.lost_valid[e] and t_s - st.lost_last_update_s[e] > reid:
            st.lost_valid[e] = False
        elif st.lost_valid[e] and st.lost_t[e] < t_s:
            st.lost_rows[n_lost] = e
            n_lost += 1
    if n_open == 0 or n_lost == 0:
        return
    for i in range(n_lost):
        e = st.lost_rows[i]
        predict_models(st, st.lost_xs[e], st.lost_Ps[e], st.lost_mu[e], st.lost_c[e],
                        t_s - st.lost_t[e], st.lost_xs_pred[e], st.lost_Ps_pred[e],
                        st.lost_x_pred[e], st.lost_P_pred[e])
        for j in range(n_open):
            d2, c = pair_cost(st, st.lost_x_pred[e], st.lost_P_pred[e], meas, st.open[j],
                               kind, origin, gate, persistence(st, st.lost_hits[e]))
            st.cost[i, j] = c if d2 <= gate else math.inf
    assign(st, n_lost, n_open, st.cand_of_row)
    for i in range(n_lost):
        col = st.cand_of_row[i]
        if col < 0:
            continue
        k = _free_slot(st)
        if k < 0:
            st.counters[C_FULL] += 1
            continue
        e = st.lost_rows[i]
        mc = st.open[col]
        st.lost_valid[e] = False
        st.taken[mc] = True
        copy2(st.xs[k], st.lost_xs_pred[e])
        copy3(st.Ps[k], st.lost_Ps_pred[e])
        copy1(st.c_pred[k], st.lost_c[e])
        copy1(st.mu[k], st.lost_c[e])
        st.track_id[k] = st.lost_id[e]
        st.status[k] = st.lost_status[e]
        st.hits[k] = st.lost_hits[e]
        healthy = updater(st, k, meas[st.valid[mc]], mc, measurement_kind(st, mc), origin)
        confirm_hit(st, k, t_s)
        st.counters[C_REIDENTIFIED] += 1
        healthy = (healthy and all_finite(st.xs[k]) and all_finite(st.Ps[k])
                   and all_finite(st.mu[k]))
        if not (healthy and output(st, k)):
            st.counters[C_DROPPED] += 1
            free_track(st, k)
