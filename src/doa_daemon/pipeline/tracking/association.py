"""Association: gates, global-nearest-neighbour assignment, exclusion, unresolved clusters.

Every candidate offers its position and radial velocity; a pair is gated by its
Mahalanobis distance and costs d^2 + ln|S|; the optimal assignment may leave a track
its "missed" column (:func:`missed_cost`).
"""

from __future__ import annotations

import math

import numba

from doa_daemon.pipeline.tracking.assignment import solve_assignment
from doa_daemon.pipeline.tracking.imm_step import measurement, persistence, updater
from doa_daemon.pipeline.tracking.kalman import N_MEAS, innovation
from doa_daemon.pipeline.tracking.state import (
    C_EXCLUDED,
    C_GATED_OUT,
    C_UNRESOLVED,
    G_ASSOC,
    G_EXCLUDE,
    KIND_BOX,
    KIND_DIMS,
    KIND_P,
    P_RIDGE,
    STATUS_FREE,
    confirm_hit,
)

__all__ = ["assign", "associator", "excluder", "pair_cost", "split_of_new", "unresolved"]


@numba.njit(cache=True)
def pair_cost(st, x_pred, P_pred, meas, mc, kind, origin, exclude_gate,
               persist) -> tuple[float, float]:
    """(d^2, d^2 + ln|S|) of candidate mc against a fused prediction; (inf, inf) outside
    the exclusion gate (an exact pre-gate on the position marginal saves the solve)."""
    ridge = st.fparams[P_RIDGE]
    z, R = meas[st.valid[mc]], st.R[mc]
    # d^2 >= d^2 of the position marginal >= |nu_p|^2 / lambda_max(S_pp) >= |nu_p|^2 / tr(S_pp)
    nu2 = 0.0
    trace_s = 3.0 * ridge
    for i in range(3):
        nu2 += (z[i] - x_pred[i]) ** 2
        trace_s += P_pred[i, i] + R[i, i]
    if nu2 > exclude_gate * trace_s:
        return math.inf, math.inf
    if not measurement(st, x_pred, P_pred, z, mc, kind, origin, persist):
        return math.inf, math.inf
    ok, d2, log_det = innovation(x_pred, P_pred, st.z, st.hx, st.H, st.Rm, KIND_DIMS[kind],
                                 N_MEAS, ridge, st.nu, st.PHt, st.S, st.L, st.y)
    if not ok:
        return math.inf, math.inf
    return d2, d2 + log_det


@numba.njit(cache=True)
def _missed_cost(cost, n_rows, n_cols) -> float:
    """The cost of leaving a row unassigned: above any assignment with one pair less.

    With c_min <= every finite pair cost <= c_max, k + 1 pairs cost at most
    (k + 1) c_max and k pairs at least k c_min, so M = c_max + n_rows (c_max - c_min)
    + 1 makes the assignment take as many gated pairs as it can and, among those,
    the least total cost (the usual GNN with gates).
    """
    lo = math.inf
    hi = -math.inf
    for a in range(n_rows):
        for m in range(n_cols):
            c = cost[a, m]
            if c < math.inf:
                lo = min(lo, c)
                hi = max(hi, c)
    if hi == -math.inf:
        return 0.0
    return hi + n_rows * (hi - lo) + 1.0


@numba.njit(cache=True)
def assign(st, n_rows, n_cols, out):
    """Least-cost assignment of rows to the first n_cols columns of st.cost, each row with
    its own "missed" column; out[a] = the column of row a or -1."""
    cost = st.cost
    miss = _missed_cost(cost, n_rows, n_cols)
    for a in range(n_rows):
        for b in range(n_rows):
            cost[a, n_cols + b] = miss if a == b else math.inf
        out[a] = -1
    if n_cols == 0:
        return
    if not solve_assignment(cost, n_rows, n_cols + n_rows, st.col4row, st.row4col, st.u,
                            st.v, st.shortest, st.path, st.scanned_rows, st.scanned_cols,
                            st.remaining):
        return  # cannot happen: every row has its finite "missed" column
    for a in range(n_rows):
        col = st.col4row[a]
        if col < n_cols and cost[a, col] < math.inf:
            out[a] = col


@numba.njit(cache=True)
def associator(st, meas, n_rows, n_valid, kind, origin):
    """GNN: gated costs d^2 + ln|S| and the optimal assignment.

    Row a (track st.rows[a]) gets st.cand_of_row[a] = the index m of its candidate
    in the valid list, or -1 (missed); st.taken[m] marks assigned candidates;
    st.d2[a, m] keeps every d^2 within the exclusion gate for :func:`excluder`.
    """
    m_dim = KIND_DIMS[kind]
    gate = st.gates[G_ASSOC, m_dim]
    exclude = st.gates[G_EXCLUDE, m_dim]
    cost = st.cost
    for m in range(n_valid):
        st.taken[m] = False
        st.excluded[m] = False
    for a in range(n_rows):
        st.cand_of_row[a] = -1
    if n_rows == 0:
        return
    for a in range(n_rows):
        k = st.rows[a]
        for m in range(n_valid):
            d2, c = pair_cost(st, st.x_pred[k], st.P_pred[k], meas, m, kind, origin, exclude,
                               persistence(st, st.hits[k]))
            st.d2[a, m] = d2
            cost[a, m] = c if d2 <= gate else math.inf
    for m in range(n_valid):
        inside = False
        for a in range(n_rows):
            if cost[a, m] < math.inf:
                inside = True
                break
        if not inside:
            st.counters[C_GATED_OUT] += 1
    assign(st, n_rows, n_valid, st.cand_of_row)
    for a in range(n_rows):
        if st.cand_of_row[a] >= 0:
            st.taken[st.cand_of_row[a]] = True


@numba.njit(cache=True)
def excluder(st, meas, n_rows, n_valid, origin):
    """Mark the unassigned candidates that are a live track's object seen again
    (st.excluded): they start no track.

    Position alone decides (3 dof, the fused prediction): a cluster that took in a
    stray point keeps its centroid but not its mean Doppler, and it is still the
    same ball. Against a track that missed this frame the exclusion gate applies
    (a rare gate miss of its object); against one that took a candidate, the
    association gate (its object split into two clusters, which angle noise does
    to a small ball's few points). A second ball closer than that to a track is
    not told apart from it by position anyway.
    """
    exclude = st.gates[G_EXCLUDE, 3]
    split = st.gates[G_ASSOC, 3]
    ridge = st.fparams[P_RIDGE]
    for m in range(n_valid):
        if st.taken[m] or st.excluded[m]:
            continue
        for a in range(n_rows):
            k = st.rows[a]
            if st.status[k] == STATUS_FREE:
                continue
            if not st.d2[a, m] < math.inf:        # beyond the pre-gate of every kind
                continue
            measurement(st, st.x_pred[k], st.P_pred[k], meas[st.valid[m]], m, KIND_P,
                         origin)
            ok, d2, _ = innovation(st.x_pred[k], st.P_pred[k], st.z, st.hx, st.H, st.Rm, 3,
                                   N_MEAS, ridge, st.nu, st.PHt, st.S, st.L, st.y)
            if ok and d2 <= (exclude if st.cand_of_row[a] < 0 else split):
                st.excluded[m] = True
                st.counters[C_EXCLUDED] += 1
                break


@numba.njit(cache=True)
def split_of_new(st, meas, m, n_new, origin) -> bool:
    """Whether candidate m lies inside the association gate (position, 3 dof) of a
    candidate that started a track in this frame (st.open[:n_new]): the first frame of
    a ball split into two clusters."""
    gate = st.gates[G_ASSOC, 3]
    ridge = st.fparams[P_RIDGE]
    z = meas[st.valid[m]]
    for i in range(n_new):
        first = st.open[i]
        zf = meas[st.valid[first]]
        measurement(st, zf, st.R[first], z, m, KIND_P, origin)
        ok, d2, _ = innovation(zf, st.R[first], st.z, st.hx, st.H, st.Rm, 3, 3, ridge, st.nu,
                               st.PHt, st.S, st.L, st.y)
        if ok and d2 <= gate:
            return True
    return False


@numba.njit(cache=True)
def unresolved(st, t_s, meas, n_rows, n_valid, origin):
    """Update each track that missed with an unassigned candidate whose box explains it.

    Two balls closer than DBSCAN's eps give one cluster between their tracks,
    outside both gates: without this, both tracks would coast to deletion and the
    merged cluster would start a third track. A track that missed takes, of the
    candidates, the one of least d^2 (3 dof) within the association
    gate as the measurement "the object is in this box" (KIND_BOX: the box's
    centre, R_pos plus the box's uniform spread), an unresolved measurement in
    the sense of Daum and Fitzgerald, "The importance of resolution in multiple
    target tracking", SPIE 2235, 1994. Several tracks may share one, including
    one that another track took (that track's ball and this one's are in the same
    cluster); a shared candidate starts no track (st.excluded). The row's
    numerical health goes to st.row_ok[a].
    """
    gate = st.gates[G_ASSOC, 3]
    ridge = st.fparams[P_RIDGE]
    for a in range(n_rows):
        k = st.rows[a]
        if st.cand_of_row[a] >= 0 or st.status[k] == STATUS_FREE:
            continue
        best = -1
        best_d2 = math.inf
        for m in range(n_valid):
            measurement(st, st.x_pred[k], st.P_pred[k], meas[st.valid[m]], m, KIND_BOX,
                         origin)
            ok, d2, _ = innovation(st.x_pred[k], st.P_pred[k], st.z, st.hx, st.H, st.Rm, 3,
                                   N_MEAS, ridge, st.nu, st.PHt, st.S, st.L, st.y)
            if ok and d2 <= gate and d2 < best_d2:
                best = m
                best_d2 = d2
        if best < 0:
            continue
        st.excluded[best] = True
        st.cand_of_row[a] = best
        st.row_ok[a] = updater(st, k, meas[st.valid[best]], best, KIND_BOX, origin)
        confirm_hit(st, k, t_s)
        st.counters[C_UNRESOLVED] += 1
