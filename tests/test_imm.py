"""IMM interaction, mode probabilities, moment matching and the SAFE bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from doa_daemon.pipeline.tracking.imm import (
    mix,
    mixture_mean,
    mode_posterior,
    safe_bound,
    second_moment,
    winner,
)
from doa_daemon.pipeline.tracking.kalman import (
    CA_DIM,
    CV_DIM,
    MODEL_CA,
    MODEL_CV,
    N_MEAS,
    N_STATE,
    innovation,
    joseph_update,
    linear_measurement,
    predict,
    process_noise,
    transition_matrix,
)

DIMS = np.array([CV_DIM, CA_DIM], dtype=np.int64)
TRANS = np.array([[0.992, 0.008], [0.015, 0.985]])
H = np.hstack([np.eye(N_MEAS), np.zeros((N_MEAS, N_STATE - N_MEAS))])


def _spd(rng: np.random.Generator, n: int, scale: float = 1.0, rank: int | None = None
         ) -> np.ndarray:
    a = rng.normal(scale=math.sqrt(scale), size=(n, rank or n))
    return a @ a.T


def _model_states(rng: np.random.Generator):
    xs = np.zeros((2, N_STATE))
    Ps = np.zeros((2, N_STATE, N_STATE))
    for m, n in enumerate(DIMS):
        xs[m, :n] = rng.normal(scale=3.0, size=n)
        Ps[m, :n, :n] = _spd(rng, n) + 0.1 * np.eye(n)
    return xs, Ps


def _mix_reference(xs, Ps, mu, trans):
    """The module's rule spelled out: fill each component's missing coordinates from the
    receiving model (mean and covariance block, no cross-covariance), mix, truncate."""
    c = trans.T @ mu
    x0 = np.zeros_like(xs)
    P0 = np.zeros_like(Ps)
    for j, nj in enumerate(DIMS):
        w = trans[:, j] * mu / c[j]
        aug_x, aug_P = xs.copy(), Ps.copy()
        for i, ni in enumerate(DIMS):
            aug_x[i, ni:] = xs[j, ni:]
            aug_P[i, ni:, :] = 0.0
            aug_P[i, :, ni:] = 0.0
            aug_P[i, ni:, ni:] = Ps[j, ni:, ni:]
        mean = w @ aug_x
        cov = sum(w[i] * (aug_P[i] + np.outer(aug_x[i] - mean, aug_x[i] - mean))
                  for i in range(2))
        x0[j, :nj] = mean[:nj]
        P0[j, :nj, :nj] = cov[:nj, :nj]
    return c, x0, P0


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), p_cv=st.floats(0.0, 1.0))
def test_mix_follows_the_stated_rule(seed: int, p_cv: float) -> None:
    rng = np.random.default_rng(seed)
    xs, Ps = _model_states(rng)
    mu = np.array([p_cv, 1.0 - p_cv])
    c, x0, P0 = np.zeros(2), np.zeros((2, N_STATE)), np.zeros((2, N_STATE, N_STATE))
    mix(xs, Ps, mu, TRANS, DIMS, c, x0, P0)
    c_ref, x0_ref, P0_ref = _mix_reference(xs, Ps, mu, TRANS)
    np.testing.assert_allclose(c, c_ref, rtol=1e-12)
    np.testing.assert_allclose(x0, x0_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P0, P0_ref, rtol=1e-10, atol=1e-12)


def test_mixing_cv_into_ca_leaves_cas_acceleration_alone() -> None:
    rng = np.random.default_rng(4)
    xs, Ps = _model_states(rng)
    xs[MODEL_CV, :6] = xs[MODEL_CA, :6]          # models agree on position and velocity
    Ps[MODEL_CV, :6, :6] = Ps[MODEL_CA, :6, :6]
    Ps[MODEL_CA, :6, 6:] = Ps[MODEL_CA, 6:, :6] = 0.0
    c, x0, P0 = np.zeros(2), np.zeros((2, N_STATE)), np.zeros((2, N_STATE, N_STATE))
    mix(xs, Ps, np.array([0.99, 0.01]), TRANS, DIMS, c, x0, P0)
    np.testing.assert_allclose(x0[MODEL_CA], xs[MODEL_CA], rtol=1e-12)
    np.testing.assert_allclose(P0[MODEL_CA], Ps[MODEL_CA], rtol=1e-12, atol=1e-15)


def test_imm_cycle_equals_filterpy_imm_estimator() -> None:
    """Interaction, prediction, update, mode probabilities and fusion match IMMEstimator.

    filterpy needs equal state dimensions and zero-pads; to compare the machinery
    rather than the padding rule, both models here have all nine coordinates
    (a CA model with q = 0.5, a CA model with q = 0.2).
    """
    filterpy_kalman = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(5)
    dt, q = 0.01, (0.5, 0.2)
    dims = np.array([CA_DIM, CA_DIM], dtype=np.int64)
    xs, Ps = np.zeros((2, N_STATE)), np.zeros((2, N_STATE, N_STATE))
    z0 = rng.normal(size=N_MEAS)
    R = _spd(rng, N_MEAS, 0.05) + 0.01 * np.eye(N_MEAS)
    for m in range(2):
        xs[m, :N_MEAS] = z0
        Ps[m, :N_MEAS, :N_MEAS] = R
        Ps[m, 6:, 6:] = 25.0 * np.eye(3)
    mu = np.array([0.9, 0.1])
    filters = []
    for m in (0, 1):
        kf = filterpy_kalman.KalmanFilter(dim_x=N_STATE, dim_z=N_MEAS)
        kf.x, kf.P, kf.H, kf.R = xs[m].copy(), Ps[m].copy(), H, R
        transition_matrix(MODEL_CA, dt, kf.F)
        process_noise(MODEL_CA, dt, q[m], kf.Q)
        filters.append(kf)
    imm = filterpy_kalman.IMMEstimator(filters, mu.copy(), TRANS)
    c, x0, P0 = np.zeros(2), np.zeros((2, N_STATE)), np.zeros((2, N_STATE, N_STATE))
    nu, S, L, y = np.zeros(6), np.zeros((6, 6)), np.zeros((9, 9)), np.zeros(6)
    K, KR, T = np.zeros((9, 6)), np.zeros((9, 6)), np.zeros((9, 9))
    hx, Hm, PHt = np.zeros(6), np.zeros((6, 9)), np.zeros((9, 6))
    log_lik = np.zeros(2)
    truth = np.concatenate([z0, [0.0, 3.0, -2.0]])
    F_ca = np.zeros((9, 9))
    transition_matrix(MODEL_CA, dt, F_ca)
    for _ in range(60):
        truth = F_ca @ truth
        z = truth[:N_MEAS] + rng.multivariate_normal(np.zeros(N_MEAS), R)
        imm.predict()
        imm.update(z)
        mix(xs, Ps, mu, TRANS, dims, c, x0, P0)
        for m in range(2):
            predict(MODEL_CA, x0[m], P0[m], dt, q[m])
            linear_measurement(x0[m], N_MEAS, hx, Hm)
            ok, nis, log_det = innovation(x0[m], P0[m], z, hx, Hm, R, N_MEAS, CA_DIM, 0.0, nu,
                                          PHt, S, L, y)
            assert ok
            log_lik[m] = -0.5 * (nis + log_det + N_MEAS * math.log(2 * math.pi))
            joseph_update(x0[m], P0[m], nu, Hm, R, L, PHt, N_MEAS, CA_DIM, K, KR, T)
        xs[:], Ps[:] = x0, P0
        assert mode_posterior(c, log_lik, mu)
        for m in range(2):
            np.testing.assert_allclose(xs[m], imm.filters[m].x, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(Ps[m], imm.filters[m].P, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(mu, imm.mu, rtol=1e-9, atol=1e-12)
        x_mix, P_mix = np.zeros(N_STATE), np.zeros((N_STATE, N_STATE))
        mixture_mean(xs, mu, N_STATE, x_mix)
        second_moment(xs, Ps, mu, x_mix, N_STATE, P_mix)
        np.testing.assert_allclose(x_mix, imm.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P_mix, imm.P, rtol=1e-9, atol=1e-9)



def test_mode_posterior_survives_far_off_likelihoods() -> None:
    c = np.array([0.7, 0.3])
    mu = np.zeros(2)
    log_lik = np.array([-1.0e5, -1.0e5 - 2.0])   # exp() of either underflows
    assert mode_posterior(c, log_lik, mu)
    expected = c * np.exp([0.0, -2.0])
    np.testing.assert_allclose(mu, expected / expected.sum(), rtol=1e-9)  # |log| ~ 1e5
    assert mode_posterior(c, np.array([-np.inf, -3.0]), mu)
    assert mu.tolist() == [0.0, 1.0]
    mu[:] = [0.25, 0.75]
    assert not mode_posterior(c, np.array([-np.inf, -np.inf]), mu)
    assert mu.tolist() == [0.25, 0.75]


def test_second_moment_about_the_winner_adds_the_jump() -> None:
    rng = np.random.default_rng(2)
    xs, Ps = _model_states(rng)
    w = np.array([0.3, 0.7])
    x_mix, P_mix, P_w = np.zeros(9), np.zeros((9, 9)), np.zeros((9, 9))
    mixture_mean(xs, w, 9, x_mix)
    second_moment(xs, Ps, w, x_mix, 9, P_mix)
    second_moment(xs, Ps, w, xs[1], 9, P_w)
    jump = x_mix - xs[1]
    np.testing.assert_allclose(P_w, P_mix + np.outer(jump, jump), rtol=1e-12, atol=1e-12)
    assert winner(w) == 1 and winner(np.array([0.5, 0.5])) == 0


@st.composite
def mixtures(draw):
    """Random means, covariances (some near rank one) and probabilities."""
    m_models = draw(st.integers(2, 4))
    n = draw(st.integers(1, 9))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scale = 10.0 ** draw(st.integers(-3, 3))
    rank = draw(st.one_of(st.none(), st.integers(1, n)))
    xs = rng.normal(scale=scale, size=(m_models, N_STATE))
    Ps = np.zeros((m_models, N_STATE, N_STATE))
    for i in range(m_models):
        Ps[i, :n, :n] = _spd(rng, n, scale**2 * 10.0 ** draw(st.integers(-4, 2)), rank)
    raw = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=m_models, max_size=m_models)))
    assume(raw.sum() > 1e-6)
    return xs, Ps, raw / raw.sum(), n, scale


@settings(max_examples=500, deadline=None)
@given(mixture=mixtures(), ridge=st.sampled_from([1e-12, 1e-9, 1e-6]))
def test_safe_bound_is_never_smaller_than_the_jump(mixture, ridge: float) -> None:
    xs, Ps, w, n, scale = mixture
    w_idx = int(np.argmax(w))
    Pbar, L, d = np.zeros((n, n)), np.zeros((N_STATE, N_STATE)), np.zeros(n)
    B = safe_bound(xs, Ps, w, w_idx, n, ridge, Pbar, L, d)
    jump = np.linalg.norm(w @ xs[:, :n] - xs[w_idx, :n])
    # Rounding only: the mixture mean itself carries ~1e-16 |x| of error.
    assert B >= jump * (1.0 - 1e-12) - 1e-13 * scale


def test_safe_bound_is_tight_for_a_rank_one_rival() -> None:
    v = np.array([1.0, 2.0, -1.0, 0.5, 0.0, 3.0])
    xs = np.zeros((2, N_STATE))
    Ps = np.zeros((2, N_STATE, N_STATE))
    Ps[0, :6, :6] = Ps[1, :6, :6] = np.outer(v, v)
    xs[1, :6] = 0.8 * v
    w = np.array([0.9, 0.1])
    Pbar, L, d = np.zeros((6, 6)), np.zeros((9, 9)), np.zeros(6)
    B = safe_bound(xs, Ps, w, 0, 6, 1e-12, Pbar, L, d)
    jump = np.linalg.norm(w @ xs[:, :6])
    assert jump <= B <= jump * (1.0 + 1e-6)


def test_trace_without_the_ridge_is_not_a_bound() -> None:
    """The authors' variant (ridged inverse, un-ridged trace) undershoots near rank one."""
    v = np.array([1.0, 0.0, 0.0])
    Pbar = np.outer(v, v)
    ridge = 1e-3
    t, d = 0.1, 0.5 * v                      # one rival at d, tail mass t
    jump = t * np.linalg.norm(d)
    avgd2 = d @ np.linalg.solve(Pbar + ridge * np.eye(3), d)
    assert t * math.sqrt(np.trace(Pbar) * avgd2) < jump                     # theirs
    assert t * math.sqrt(np.trace(Pbar + ridge * np.eye(3)) * avgd2) >= jump  # ours


def test_safe_bound_zero_tail_and_unfactorisable() -> None:
    xs = np.ones((2, N_STATE))
    Ps = np.zeros((2, N_STATE, N_STATE))
    Pbar, L, d = np.zeros((6, 6)), np.zeros((9, 9)), np.zeros(6)
    assert safe_bound(xs, Ps, np.array([1.0, 0.0]), 0, 6, 1e-9, Pbar, L, d) == 0.0
    Ps[:] = np.nan
    assert safe_bound(xs, Ps, np.array([0.6, 0.4]), 0, 6, 1e-9, Pbar, L, d) == math.inf
