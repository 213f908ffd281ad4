"""The SAFE-IMM step of one track: predict, measure, update, output (paper IV-C).

Prediction mixes the CV/CA models and predicts each to the frame time; the update is
the per-model (extended) Kalman update in Joseph form with the candidate's
measurement; the output goes through the SAFE gate (the tracker's module docstring
has the equations).
"""

from __future__ import annotations

import math

import numba

from doa_daemon.pipeline.tracking.imm import (
    mix,
    mixture_mean,
    mode_posterior,
    safe_bound,
    second_moment,
    winner,
)
from doa_daemon.pipeline.tracking.kalman import (
    LOG_2PI,
    MODEL_CV,
    N_MEAS,
    N_STATE,
    cholesky,
    innovation,
    joseph_update,
    line_of_sight,
    linear_measurement,
    predict,
    radial_measurement,
    radial_second_order,
)
from doa_daemon.pipeline.tracking.noise import cross_range_basis
from doa_daemon.pipeline.tracking.state import (
    C_DOPPLER,
    C_SAFE_WINNER,
    FLAG_DOPPLER,
    G_MODEL,
    KIND_BOX,
    KIND_DIMS,
    KIND_P,
    KIND_PR,
    KIND_PV,
    N_MODELS,
    N_OUT,
    P_Q_CA,
    P_Q_CV,
    P_RIDGE,
    P_SAFE_BOUND,
    P_SAFE_DOMINANCE,
    all_finite,
    copy1,
    copy2,
)

__all__ = [
    "measurement",
    "measurement_kind",
    "output",
    "persistence",
    "predict_models",
    "predictor",
    "updater",
]


@numba.njit(cache=True)
def _decorrelate(st, x, z, mc, origin):
    """st.Rp = candidate mc's position covariance turned from its measured line of sight
    to x's (the prediction's): Q R Q^T, Q the rotation taking one onto the other.

    The detector states R at the measured angles (its converted measurement's
    covariance given the measurement). Its thin direction, the range, then lies
    along the measured line of sight, which errs by the very angle error R
    describes: R is correlated with the error, and a filter fed it grows
    optimistic as the angle noise grows (mean NEES / dof 2.6 at 0.1 rad, 3.6 at
    0.26 rad in the straight-target test, position alone). Taken about the
    prediction, which the current error does not know, the covariance is
    decorrelated, as in Bordonaro, Willett and Bar-Shalom, "Decorrelated unbiased
    converted measurement Kalman filter", IEEE TAES 50(2), 2014 (who evaluate the
    conversion at the prediction; turning the stated R is the same for a
    covariance whose shape is the range's and the angles' about the line of sight).
    """
    R = st.R[mc]
    na, a0, a1, a2 = line_of_sight(origin, z)
    nb, b0, b1, b2 = line_of_sight(origin, x)
    for i in range(3):
        for j in range(3):
            st.Rp[i, j] = R[i, j]
    if na == 0.0 or nb == 0.0:
        return
    c = a0 * b0 + a1 * b1 + a2 * b2
    if not c > -0.5:                 # more than 120 deg apart: not the same object's R
        return
    v0, v1, v2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    f = 1.0 / (1.0 + c)
    Q = st.Qrot                      # Rodrigues: I + [v]x + [v]x^2 / (1 + c)
    Q[0, 0] = 1.0 - f * (v1 * v1 + v2 * v2)
    Q[1, 1] = 1.0 - f * (v0 * v0 + v2 * v2)
    Q[2, 2] = 1.0 - f * (v0 * v0 + v1 * v1)
    Q[0, 1] = -v2 + f * v0 * v1
    Q[1, 0] = v2 + f * v0 * v1
    Q[0, 2] = v1 + f * v0 * v2
    Q[2, 0] = -v1 + f * v0 * v2
    Q[1, 2] = -v0 + f * v1 * v2
    Q[2, 1] = v0 + f * v1 * v2
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                for l in range(3):
                    acc += Q[i, k] * R[k, l] * Q[j, l]
            st.Rp[i, j] = acc
    for i in range(3):
        for j in range(i + 1, 3):
            m = 0.5 * (st.Rp[i, j] + st.Rp[j, i])
            st.Rp[i, j] = m
            st.Rp[j, i] = m


@numba.njit(cache=True)
def measurement(st, x, P, z_in, mc, kind, origin, persist=1.0) -> bool:
    """z, h(x), H, R of candidate mc (valid index; z_in its meas row) at x ~ (x, P) in
    st.z, st.hx, st.H, st.Rm for the measurement ``kind``; False if it is undefined.

    The radial velocity's variance carries the second moment of the linearisation's
    quadratic remainder (:func:`~doa_daemon.pipeline.tracking.kalman.radial_second_order`).
    KIND_BOX: the object is somewhere in the candidate's box, z = its centre and
    R = R_pos + diag(w^2 / 3), w the half-widths (a uniform spread over the box).
    With the detector's candidates the position covariance is taken about x's line
    of sight (:func:`_decorrelate`).
    """
    m = KIND_DIMS[kind]
    remainder = 0.0
    if st.flags[FLAG_DOPPLER]:
        _decorrelate(st, x, z_in, mc, origin)
    else:
        copy2(st.Rp, st.R[mc])
    if kind == KIND_PR:
        if not radial_measurement(x, origin, st.hx, st.H):
            return False
        mean2, var2 = radial_second_order(x, P, origin, st.Hxx, st.A6)
        remainder = (mean2 * mean2 + var2) * _memory(st, x, P, origin, persist)
    else:
        linear_measurement(x, m, st.hx, st.H)
    R = st.R[mc]
    for i in range(m):
        for j in range(m):
            if i < 3 and j < 3:
                st.Rm[i, j] = st.Rp[i, j]
            else:
                st.Rm[i, j] = R[i, j] if kind == KIND_PV else 0.0
    for i in range(min(m, 3) if kind == KIND_PR else m):
        st.z[i] = z_in[i]
    if kind == KIND_BOX:
        for i in range(3):
            st.z[i] = st.box_c[mc, i]
            st.Rm[i, i] += st.box_w2[mc, i] / 3.0
    if kind == KIND_PR:
        st.z[3] = st.vr[mc]
        st.Rm[3, 3] = st.vr_var[mc] + remainder
    return True


@numba.njit(cache=True)
def persistence(st, hits) -> float:
    """The most updates a track's linearisation remainder can persist over: its hits
    and this one (see :func:`_memory`)."""
    return float(hits + 1)


@numba.njit(cache=True)
def _memory(st, x, P, origin, most) -> float:
    """The updates over which the linearisation remainder of the Doppler is counted.

    The remainder e^T Hxx e / 2 is a function of the estimation error e, which
    changes little from one 10 ms frame to the next: to the filter it is a bias,
    not white noise. A bias b repeated over N updates averages to b, while N
    independent errors of variance b^2 would average to b^2 / N; counting it as
    N b^2 per update keeps the average honest. The error is an average over the
    measurements the filter currently remembers, about N = tr(Pi R Pi) /
    tr(Pi P Pi) of them across the line of sight (R the position measurement's,
    P the prediction's covariance), and it decorrelates over as many updates;
    never more than the track's own (``most``), never less than one. (Counted as
    white, the Doppler made the straight-target test's mean NEES / dof 1.2 at
    0.1 rad of angle noise and 5.6 at 0.2 rad.)
    """
    e = st.Qrot                     # scratch: rows 0-1 the cross-range basis at x
    if not cross_range_basis(x, origin, e):
        return 1.0
    tr_r = 0.0
    tr_p = 0.0
    for i in range(2):
        for r in range(3):
            for c in range(3):
                tr_r += e[i, r] * st.Rp[r, c] * e[i, c]
                tr_p += e[i, r] * P[r, c] * e[i, c]
    if not (tr_p > 0.0 and tr_r > 0.0):
        return most
    return min(max(tr_r / tr_p, 1.0), most)


@numba.njit(cache=True)
def predict_models(st, xs, Ps, mu, c, dt, xs_out, Ps_out, x_fused, P_fused):
    """Interaction and CV/CA prediction by dt of (xs, Ps, mu) into (xs_out, Ps_out), c
    the predicted mode probabilities; the fused mean (9) and pos/vel covariance (6, 6)
    with the spread of the means, which association gates on."""
    fp = st.fparams
    x0, P0 = st.x0, st.P0
    mix(xs, Ps, mu, st.trans, st.dims, c, x0, P0)
    for m in range(N_MODELS):
        predict(m, x0[m], P0[m], dt, fp[P_Q_CV] if m == MODEL_CV else fp[P_Q_CA])
        copy1(xs_out[m], x0[m])
        copy2(Ps_out[m], P0[m])
    mixture_mean(xs_out, c, N_STATE, x_fused)
    second_moment(xs_out, Ps_out, c, x_fused, N_MEAS, P_fused)


@numba.njit(cache=True)
def predictor(st, n_rows, dt):
    """Interaction and prediction of every active track to the frame time (c in st.c_pred,
    the fused prediction in st.x_pred, st.P_pred)."""
    for a in range(n_rows):
        k = st.rows[a]
        predict_models(st, st.xs[k], st.Ps[k], st.mu[k], st.c_pred[k], dt, st.xs[k],
                        st.Ps[k], st.x_pred[k], st.P_pred[k])


@numba.njit(cache=True)
def updater(st, k, z_in, mc, kind, origin) -> bool:
    """IMM update of track k with candidate mc (z_in its meas row); False if numerics failed.

    The measurement ``kind``: (position, radial velocity) for a Doppler-only
    candidate, linearised at each model's own prediction (position alone if the
    line of sight is undefined for a model); (position, velocity) for a
    least-squares one or without the Doppler; the box for an unresolved
    cluster (:func:`unresolved`). Every model's likelihood enters the mode
    probabilities; a model whose NIS is beyond the per-model gate keeps its
    prediction unless it is the most probable one (so at least one model always
    takes the measurement).
    """
    fp = st.fparams
    log_lik = st.log_lik
    if kind == KIND_PR:
        for m in range(N_MODELS):
            if not radial_measurement(st.xs[k, m], origin, st.hx, st.H):
                kind = KIND_P
    m_dim = KIND_DIMS[kind]
    best = winner(st.c_pred[k])
    for m in range(N_MODELS):
        x, P = st.xs[k, m], st.Ps[k, m]
        n = st.dims[m]
        measurement(st, x, P, z_in, mc, kind, origin, persistence(st, st.hits[k]))
        ok, nis, log_det = innovation(x, P, st.z, st.hx, st.H, st.Rm, m_dim, n, fp[P_RIDGE],
                                      st.nu, st.PHt, st.S, st.L, st.y)
        if not ok:
            log_lik[m] = -math.inf
            continue
        log_lik[m] = -0.5 * (nis + log_det + m_dim * LOG_2PI)
        if nis <= st.gates[G_MODEL, m_dim] or m == best:
            joseph_update(x, P, st.nu, st.H, st.Rm, st.L, st.PHt, m_dim, n, st.K, st.KR, st.T)
            if kind == KIND_PR:
                st.counters[C_DOPPLER] += 1
    return mode_posterior(st.c_pred[k], log_lik, st.mu[k])


@numba.njit(cache=True)
def measurement_kind(st, mc) -> int:
    """The update's measurement for candidate mc: (p, v) if least squares, else (p, v_r)."""
    return KIND_PV if st.full[mc] else KIND_PR


@numba.njit(cache=True)
def output(st, k) -> bool:
    """Fill track k's Tracks row through the SAFE gate; False if not finite or not PD."""
    fp = st.fparams
    xs, Ps, mu, x_out, cov = st.xs[k], st.Ps[k], st.mu[k], st.x_out, st.cov[k]
    w = winner(mu)
    b = safe_bound(xs, Ps, mu, w, N_OUT, fp[P_RIDGE], st.Pbar, st.L, st.d)
    use_winner = mu[w] >= fp[P_SAFE_DOMINANCE] and b <= fp[P_SAFE_BOUND]
    if use_winner:
        for i in range(N_STATE):
            x_out[i] = xs[w, i]
        for i in range(N_OUT):
            for j in range(N_OUT):
                cov[i, j] = Ps[w, i, j]
    else:
        mixture_mean(xs, mu, N_STATE, x_out)
        second_moment(xs, Ps, mu, x_out, N_OUT, cov)
    if not all_finite(x_out) or not all_finite(cov):
        return False
    if not cholesky(cov, N_OUT, fp[P_RIDGE], st.L):
        return False
    for i in range(3):
        st.pos[k, i] = x_out[i]
        st.vel[k, i] = x_out[3 + i]
        st.acc[k, i] = x_out[6 + i]
    for m in range(N_MODELS):
        st.mode_prob[k, m] = mu[m]
    st.safe_winner[k] = use_winner
    st.safe_b[k] = b if math.isfinite(b) else -1.0
    if use_winner:
        st.counters[C_SAFE_WINNER] += 1
    return True
