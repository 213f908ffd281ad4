"""CV/CA Kalman kernels against filterpy's KalmanFilter and direct linear algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.pipeline.kalman import (
    CA_DIM,
    CV_DIM,
    LOG_2PI,
    MODEL_CA,
    MODEL_CV,
    N_MEAS,
    N_STATE,
    cholesky,
    innovation,
    joseph_update,
    predict,
    process_noise,
    transition_matrix,
)

H = np.hstack([np.eye(N_MEAS), np.zeros((N_MEAS, N_STATE - N_MEAS))])


def _spd(rng: np.random.Generator, n: int, scale: float, cond: float) -> np.ndarray:
    """A random symmetric positive definite matrix with eigenvalues in scale*[1/cond, 1]."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = scale * np.exp(rng.uniform(-math.log(cond), 0.0, size=n))
    a = (q * eig) @ q.T
    return 0.5 * (a + a.T)


def _model_state(rng: np.random.Generator, model: int) -> tuple[np.ndarray, np.ndarray]:
    """A state and covariance in the common layout (CV: zero acceleration block)."""
    n = CV_DIM if model == MODEL_CV else CA_DIM
    x = np.zeros(N_STATE)
    P = np.zeros((N_STATE, N_STATE))
    x[:n] = rng.normal(scale=5.0, size=n)
    P[:n, :n] = _spd(rng, n, 4.0, 1e4)
    return x, P


def _work():
    return dict(nu=np.zeros(N_MEAS), S=np.zeros((N_MEAS, N_MEAS)),
                L=np.zeros((N_STATE, N_STATE)), y=np.zeros(N_MEAS),
                K=np.zeros((N_STATE, N_MEAS)), KR=np.zeros((N_STATE, N_MEAS)),
                T=np.zeros((N_STATE, N_STATE)))


def _predict_update(model, x, P, dt, q, z, R):
    x, P = x.copy(), P.copy()
    w = _work()
    predict(model, x, P, dt, q)
    ok, nis, log_det = innovation(x, P, z, R, 0.0, w["nu"], w["S"], w["L"], w["y"])
    assert ok
    joseph_update(x, P, w["nu"], R, w["L"], CV_DIM if model == MODEL_CV else CA_DIM,
                  w["K"], w["KR"], w["T"])
    return x, P, nis, log_det


@settings(max_examples=200, deadline=None)
@given(model=st.sampled_from([MODEL_CV, MODEL_CA]), seed=st.integers(0, 2**32 - 1),
       dt=st.floats(1e-4, 0.5), q=st.floats(1e-3, 10.0))
def test_predict_update_equals_filterpy(model: int, seed: int, dt: float, q: float) -> None:
    filterpy_kalman = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(seed)
    x, P = _model_state(rng, model)
    R = _spd(rng, N_MEAS, 0.5, 1e3)
    z = H @ x + rng.normal(scale=2.0, size=N_MEAS)
    F = np.zeros((N_STATE, N_STATE))
    Q = np.zeros((N_STATE, N_STATE))
    transition_matrix(model, dt, F)
    process_noise(model, dt, q, Q)

    kf = filterpy_kalman.KalmanFilter(dim_x=N_STATE, dim_z=N_MEAS)
    kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = x.copy(), P.copy(), F, Q, H, R
    kf.predict()
    kf.update(z)

    x_ours, P_ours, nis, log_det = _predict_update(model, x, P, dt, q, z, R)
    np.testing.assert_allclose(x_ours, kf.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P_ours, kf.P, rtol=1e-9, atol=1e-9)
    assert -0.5 * (nis + log_det + N_MEAS * LOG_2PI) == pytest.approx(kf.log_likelihood,
                                                                     rel=1e-9, abs=1e-9)


def test_matrices_are_the_notes_models() -> None:
    dt, q = 0.01, 0.7
    F = np.zeros((N_STATE, N_STATE))
    Q = np.zeros((N_STATE, N_STATE))
    transition_matrix(MODEL_CA, dt, F)
    process_noise(MODEL_CA, dt, q, Q)
    axis = [0, 3, 6]                      # x, vx, ax
    np.testing.assert_allclose(F[np.ix_(axis, axis)],
                               [[1, dt, dt**2 / 2], [0, 1, dt], [0, 0, 1]])
    np.testing.assert_allclose(Q[np.ix_(axis, axis)], q * np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
         [dt**3 / 6, dt**2 / 2, dt]]))
    transition_matrix(MODEL_CV, dt, F)
    process_noise(MODEL_CV, dt, q, Q)
    np.testing.assert_allclose(F[np.ix_(axis, axis)], [[1, dt, 0], [0, 1, 0], [0, 0, 0]])
    np.testing.assert_allclose(Q[np.ix_(axis[:2], axis[:2])],
                               q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]))
    assert not Q[6:, :].any() and not Q[:, 6:].any()
    np.testing.assert_allclose(F[:3, 3:6], dt * np.eye(3))   # velocity drives position


def test_cv_acceleration_stays_zero() -> None:
    rng = np.random.default_rng(3)
    x, P = _model_state(rng, MODEL_CA)     # even if fed acceleration, CV drops it
    predict(MODEL_CV, x, P, 0.02, 0.5)
    assert not x[CV_DIM:].any()
    assert not P[CV_DIM:, :].any() and not P[:, CV_DIM:].any()


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cond=st.floats(1.0, 1e12))
def test_joseph_update_keeps_p_symmetric_psd(seed: int, cond: float) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=N_STATE)
    P = _spd(rng, N_STATE, 10.0, cond)
    R = _spd(rng, N_MEAS, 1e-4, cond)
    z = rng.normal(size=N_MEAS)
    w = _work()
    ok, _, _ = innovation(x, P, z, R, 1e-9, w["nu"], w["S"], w["L"], w["y"])
    assert ok
    joseph_update(x, P, w["nu"], R, w["L"], CA_DIM, w["K"], w["KR"], w["T"])
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() >= -1e-9 * np.abs(P).max()


def test_innovation_log_likelihood_is_the_gaussian_density() -> None:
    rng = np.random.default_rng(11)
    x, P = _model_state(rng, MODEL_CA)
    R = _spd(rng, N_MEAS, 0.3, 100.0)
    z = rng.normal(size=N_MEAS)
    w = _work()
    ok, nis, log_det = innovation(x, P, z, R, 0.0, w["nu"], w["S"], w["L"], w["y"])
    S = H @ P @ H.T + R
    nu = z - H @ x
    assert ok
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-10)
    assert log_det == pytest.approx(np.linalg.slogdet(S)[1], rel=1e-10)


@pytest.mark.parametrize("bad", ["nan", "indefinite", "zero"])
def test_cholesky_refuses_instead_of_producing_nan(bad: str) -> None:
    A = np.eye(6)
    if bad == "nan":
        A[2, 1] = A[1, 2] = np.nan
    elif bad == "indefinite":
        A[3, 3] = -1.0
    else:
        A[:] = 0.0
    L = np.zeros((6, 6))
    assert not cholesky(A, 6, 0.0, L)


def test_cholesky_with_ridge_factors_a_semidefinite_matrix() -> None:
    v = np.arange(1.0, 7.0)
    A = np.outer(v, v)                     # rank one
    L = np.zeros((6, 6))
    assert cholesky(A, 6, 1e-9, L)
    np.testing.assert_allclose(L @ L.T, A + 1e-9 * np.eye(6), rtol=1e-6, atol=1e-9)
