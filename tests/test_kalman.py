"""CV/CA Kalman kernels against filterpy's KalmanFilter and ExtendedKalmanFilter, numerical
derivatives, Monte Carlo and direct linear algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.pipeline.tracking.kalman import (
    CA_DIM,
    CV_DIM,
    LOG_2PI,
    MODEL_CA,
    MODEL_CV,
    N_MEAS,
    N_RADIAL,
    N_STATE,
    RHO_MIN_M,
    cholesky,
    innovation,
    joseph_update,
    linear_measurement,
    predict,
    process_noise,
    radial_measurement,
    radial_second_order,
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
                T=np.zeros((N_STATE, N_STATE)), hx=np.zeros(N_MEAS),
                H=np.zeros((N_MEAS, N_STATE)), PHt=np.zeros((N_STATE, N_MEAS)))


def _update(x, P, z, R, m, n, w, origin=None, ridge=0.0):
    """One (E)KF update in place: linear [I_m 0] or, with ``origin``, (p, u . v)."""
    if origin is None:
        linear_measurement(x, m, w["hx"], w["H"])
    else:
        assert radial_measurement(x, origin, w["hx"], w["H"])
    ok, nis, log_det = innovation(x, P, z, w["hx"], w["H"], R, m, n, ridge, w["nu"], w["PHt"],
                                  w["S"], w["L"], w["y"])
    assert ok
    joseph_update(x, P, w["nu"], w["H"], R, w["L"], w["PHt"], m, n, w["K"], w["KR"], w["T"])
    return nis, log_det


def _predict_update(model, x, P, dt, q, z, R):
    x, P = x.copy(), P.copy()
    predict(model, x, P, dt, q)
    nis, log_det = _update(x, P, z, R, N_MEAS, CV_DIM if model == MODEL_CV else CA_DIM,
                           _work())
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
    _update(x, P, z, R, N_MEAS, CA_DIM, _work(), ridge=1e-9)
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() >= -1e-9 * np.abs(P).max()


def test_innovation_log_likelihood_is_the_gaussian_density() -> None:
    rng = np.random.default_rng(11)
    x, P = _model_state(rng, MODEL_CA)
    R = _spd(rng, N_MEAS, 0.3, 100.0)
    z = rng.normal(size=N_MEAS)
    w = _work()
    linear_measurement(x, N_MEAS, w["hx"], w["H"])
    ok, nis, log_det = innovation(x, P, z, w["hx"], w["H"], R, N_MEAS, CA_DIM, 0.0, w["nu"],
                                  w["PHt"], w["S"], w["L"], w["y"])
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


# ------------------------------------------------------------------ radial velocity (EKF)
def _radial_h(s: np.ndarray, origin: np.ndarray) -> np.ndarray:
    d = s[:3] - origin
    return np.concatenate([s[:3], [d @ s[3:6] / np.linalg.norm(d)]])


def _radial_state(rng: np.random.Generator, model: int):
    x, P = _model_state(rng, model)
    x[:3] = rng.uniform(1.0, 8.0, 3) * rng.choice([-1.0, 1.0], 3)
    return x, P


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), model=st.sampled_from([MODEL_CV, MODEL_CA]))
def test_radial_jacobian_is_the_derivative(seed: int, model: int) -> None:
    rng = np.random.default_rng(seed)
    x, _ = _radial_state(rng, model)
    origin = rng.normal(scale=0.3, size=3)
    hx, H_ = np.zeros(N_MEAS), np.zeros((N_MEAS, N_STATE))
    assert radial_measurement(x, origin, hx, H_)
    np.testing.assert_allclose(hx[:N_RADIAL], _radial_h(x, origin), rtol=1e-12, atol=1e-12)
    eps = 1e-6
    for j in range(N_STATE):
        dx = np.zeros(N_STATE)
        dx[j] = eps
        num = (_radial_h(x + dx, origin) - _radial_h(x - dx, origin)) / (2 * eps)
        np.testing.assert_allclose(H_[:N_RADIAL, j], num, rtol=1e-6, atol=1e-7)


def test_radial_measurement_at_the_radar_is_refused() -> None:
    x = np.zeros(N_STATE)
    x[:3] = (1.0, 2.0, 3.0)
    hx, H_ = np.full(N_MEAS, 7.0), np.full((N_MEAS, N_STATE), 7.0)
    assert not radial_measurement(x, x[:3] + 0.1 * RHO_MIN_M, hx, H_)
    assert (hx == 7.0).all() and (H_ == 7.0).all()
    assert radial_second_order(x, np.eye(N_STATE), x[:3].copy(), np.zeros((6, 6)),
                               np.zeros((6, 6))) == (0.0, 0.0)


@settings(max_examples=100, deadline=None)
@given(model=st.sampled_from([MODEL_CV, MODEL_CA]), seed=st.integers(0, 2**32 - 1),
       dt=st.floats(1e-3, 0.2))
def test_radial_update_equals_filterpy_extended_kalman_filter(model: int, seed: int,
                                                              dt: float) -> None:
    """Predict, then the (position, radial velocity) update, as filterpy's EKF does it
    (Joseph form, Jacobian and h supplied as functions of the prior)."""
    filterpy_kalman = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(seed)
    x, P = _radial_state(rng, model)
    origin = rng.normal(scale=0.3, size=3)
    R = _spd(rng, N_RADIAL, 0.3, 1e3)
    z = _radial_h(x, origin) + rng.normal(scale=0.5, size=N_RADIAL)
    n = CV_DIM if model == MODEL_CV else CA_DIM
    F = np.zeros((N_STATE, N_STATE))
    Q = np.zeros((N_STATE, N_STATE))
    transition_matrix(model, dt, F)
    process_noise(model, dt, 0.5, Q)

    ekf = filterpy_kalman.ExtendedKalmanFilter(dim_x=N_STATE, dim_z=N_RADIAL)
    ekf.x, ekf.P, ekf.F, ekf.Q, ekf.R = x.copy(), P.copy(), F, Q, R
    ekf.predict()
    hx, H_ = np.zeros(N_MEAS), np.zeros((N_MEAS, N_STATE))

    def jacobian(s):
        assert radial_measurement(s, origin, hx, H_)
        return H_[:N_RADIAL].copy()

    ekf.update(z, jacobian, lambda s: _radial_h(s, origin))

    ours_x, ours_P = x.copy(), P.copy()
    predict(model, ours_x, ours_P, dt, 0.5)
    nis, log_det = _update(ours_x, ours_P, z, R, N_RADIAL, n, _work(), origin=origin)
    np.testing.assert_allclose(ours_x, ekf.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours_P, ekf.P, rtol=1e-9, atol=1e-9)
    assert nis == pytest.approx(float(ekf.y @ np.linalg.solve(ekf.S, ekf.y)), rel=1e-9)
    assert log_det == pytest.approx(np.linalg.slogdet(ekf.S)[1], rel=1e-9, abs=1e-9)


@pytest.mark.parametrize(("sigma_p", "sigma_v", "speed", "rel"),
                         [(1.3, 10.0, 5.0, None), (0.2, 10.0, 5.0, 0.02),
                          (0.2, 1.0, 8.0, 0.02), (0.05, 0.3, 3.0, 0.02)])
def test_radial_second_order_terms_match_monte_carlo(sigma_p: float, sigma_v: float,
                                                     speed: float, rel: float | None) -> None:
    """Mean and second moment of the remainder h(x + e) - h(x) - H e, e ~ N(0, P): within
    2 % of Monte Carlo for a settled track's spread and a new one's velocity spread; at
    a new track's full spread (0.28 rad across, 10 m/s) the terms beyond the quadratic
    make the true remainder smaller, so the figure the tracker adds errs on the safe side
    (by less than 25 %)."""
    rng = np.random.default_rng(7)
    x = np.zeros(N_STATE)
    x[:3] = (4.5, 1.0, -0.4)
    x[3:6] = -speed * x[:3] / np.linalg.norm(x[:3]) + (0.5, -0.3, 0.1)
    origin = np.array([0.1, -0.1, 0.05])
    u = (x[:3] - origin) / np.linalg.norm(x[:3] - origin)
    cross = np.eye(3) - np.outer(u, u)
    P = np.zeros((N_STATE, N_STATE))
    P[:3, :3] = sigma_p**2 * cross + 0.07**2 * np.outer(u, u)
    P[3:6, 3:6] = sigma_v**2 * cross + 0.1**2 * np.outer(u, u)
    P[:3, 3:6] = P[3:6, :3] = 0.3 * sigma_p * sigma_v * cross
    hx, H_ = np.zeros(N_MEAS), np.zeros((N_MEAS, N_STATE))
    assert radial_measurement(x, origin, hx, H_)
    mean2, var2 = radial_second_order(x, P, origin, np.zeros((6, 6)), np.zeros((6, 6)))
    e = rng.multivariate_normal(np.zeros(6), P[:6, :6], size=400_000)
    s = x[None, :6] + e
    d = s[:, :3] - origin
    h = np.einsum("ij,ij->i", d, s[:, 3:]) / np.linalg.norm(d, axis=1)
    remainder = h - hx[3] - e @ H_[3, :6]
    rms_ours, rms_mc = math.sqrt(mean2**2 + var2), math.sqrt(float(np.mean(remainder**2)))
    if rel is not None:
        assert mean2 == pytest.approx(remainder.mean(), rel=rel)
        assert rms_ours == pytest.approx(rms_mc, rel=rel)
    else:
        assert rms_mc <= rms_ours <= 1.25 * rms_mc
        assert remainder.mean() <= mean2 <= 1.25 * remainder.mean()
