"""Constant-velocity and constant-acceleration Kalman models in one 9-D layout.

Both models of the SAFE-IMM tracker (paper IV-C) share the state layout::

    s = (x, y, z, vx, vy, vz, ax, ay, az)      [m, m/s, m/s^2], local NED

so that the measurement matrix is H = [I_6  0] (z = (x, y, z, vx, vy, vz), the
Candidates contract) and the first six entries are always the Tracks output.
The CA model uses all nine coordinates. The CV model uses the first six: its
acceleration entries and their covariance rows are identically zero (its
transition maps any acceleration to zero), which lets every kernel work on the
leading ``n`` = 6 or 9 coordinates only.

Per axis, with h = dt^2 / 2 (the models of the authors' SAFE-IMM code, and of
Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, sections 6.3.2-6.3.3)::

    CV:  F = [[1, dt], [0, 1]]                       (discrete white noise acceleration)
         Q = q_cv [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]  q_cv: variance of the
                                                      piecewise-constant acceleration
    CA:  F = [[1, dt, h], [0, 1, dt], [0, 0, 1]]      (continuous white noise jerk)
         Q = q_ca [[dt^5/20, dt^4/8, dt^3/6],
                   [dt^4/8,  dt^3/3, dt^2/2],
                   [dt^3/6,  dt^2/2, dt    ]]         q_ca: jerk power spectral density

The three axes are independent in F and Q, so F is block upper-triangular with
scalar multiples of I_3 as blocks; :func:`predict` applies it in place without
forming F. The update is the Joseph form (Bucy and Joseph 1968)::

    S = H P H^T + R,  K = P H^T S^-1,  x+ = x + K (z - H x),
    P+ = (I - K H) P (I - K H)^T + K R K^T

which keeps P+ symmetric positive semi-definite for any gain, with S factored by
Cholesky after a small ridge (``covariance_ridge``). All kernels are Numba
nopython functions on preallocated arrays; none allocates or reads a clock.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "CA_DIM",
    "CV_DIM",
    "LOG_2PI",
    "MODEL_CA",
    "MODEL_CV",
    "MODEL_DIMS",
    "N_MEAS",
    "N_STATE",
    "cholesky",
    "innovation",
    "joseph_update",
    "model_dim",
    "predict",
    "process_noise",
    "symmetrize",
    "transition_matrix",
]

N_STATE = 9          # (x, y, z, vx, vy, vz, ax, ay, az)
N_MEAS = 6           # (x, y, z, vx, vy, vz)
N_AXES = 3
MODEL_CV = 0
MODEL_CA = 1
CV_DIM = 6
CA_DIM = 9
MODEL_DIMS = (CV_DIM, CA_DIM)
LOG_2PI = math.log(2.0 * math.pi)


@numba.njit(cache=True)
def model_dim(model: int) -> int:
    """Leading coordinates the model uses: 6 for CV, 9 for CA."""
    return CV_DIM if model == MODEL_CV else CA_DIM


@numba.njit(cache=True)
def _f_block(a: int, b: int, dt: float) -> float:
    """Scalar of block (a, b) of F (blocks: 0 position, 1 velocity, 2 acceleration)."""
    if b < a:
        return 0.0
    k = b - a
    if k == 0:
        return 1.0
    if k == 1:
        return dt
    return 0.5 * dt * dt


@numba.njit(cache=True)
def _q_block(model: int, a: int, b: int, dt: float, q: float) -> float:
    """Scalar of block (a, b) of Q for the model (see the module docstring)."""
    if model == MODEL_CV:
        p = 4 - a - b            # dt^4/4, dt^3/2, dt^2
        if p == 4:
            return q * dt ** 4 / 4.0
        if p == 3:
            return q * dt ** 3 / 2.0
        return q * dt * dt
    p = 5 - a - b                # dt^5/20, dt^4/8, dt^3/6 | dt^3/3, dt^2/2 | dt
    if a == b:
        return q * (dt ** 5 / 20.0 if a == 0 else (dt ** 3 / 3.0 if a == 1 else dt))
    if p == 4:
        return q * dt ** 4 / 8.0
    if p == 3:
        return q * dt ** 3 / 6.0
    return q * dt * dt / 2.0


@numba.njit(cache=True)
def transition_matrix(model: int, dt: float, F: np.ndarray) -> None:
    """Fill F (9, 9) with the model's transition matrix in the common layout.

    The CV matrix has zero acceleration rows and columns. Used by tests and
    benchmarks (filterpy gets the same matrices); :func:`predict` never forms F.
    """
    F[:, :] = 0.0
    nb = model_dim(model) // N_AXES
    for a in range(nb):
        for b in range(nb):
            f = _f_block(a, b, dt)
            for i in range(N_AXES):
                F[N_AXES * a + i, N_AXES * b + i] = f


@numba.njit(cache=True)
def process_noise(model: int, dt: float, q: float, Q: np.ndarray) -> None:
    """Fill Q (9, 9) with the model's process noise in the common layout."""
    Q[:, :] = 0.0
    nb = model_dim(model) // N_AXES
    for a in range(nb):
        for b in range(nb):
            v = _q_block(model, a, b, dt, q)
            for i in range(N_AXES):
                Q[N_AXES * a + i, N_AXES * b + i] = v


@numba.njit(cache=True)
def symmetrize(P: np.ndarray, n: int) -> None:
    """P[:n, :n] <- (P + P^T) / 2 in place."""
    for r in range(n):
        for c in range(r + 1, n):
            m = 0.5 * (P[r, c] + P[c, r])
            P[r, c] = m
            P[c, r] = m


@numba.njit(cache=True)
def _apply_f_rows(P: np.ndarray, n: int, dt: float) -> None:
    """P[:n, :n] <- F P[:n, :n], in place (block rows ascending: F is block upper-triangular)."""
    nb = n // N_AXES
    for a in range(nb):
        for i in range(N_AXES):
            r = N_AXES * a + i
            for c in range(n):
                s = 0.0
                for b in range(a, nb):
                    s += _f_block(a, b, dt) * P[N_AXES * b + i, c]
                P[r, c] = s


@numba.njit(cache=True)
def _transpose(P: np.ndarray, n: int) -> None:
    for r in range(n):
        for c in range(r + 1, n):
            P[r, c], P[c, r] = P[c, r], P[r, c]


@numba.njit(cache=True)
def predict(model: int, x: np.ndarray, P: np.ndarray, dt: float, q: float) -> None:
    """x <- F x, P <- F P F^T + Q for the model, in place (x (9,), P (9, 9)).

    F P F^T is formed as F (F P)^T, valid because P is symmetric; each product
    is applied block-row by block-row in ascending order, which is safe in
    place because F is block upper-triangular. For CV the acceleration entries
    are reset to zero, as its F maps them to zero.
    """
    n = model_dim(model)
    nb = n // N_AXES
    for a in range(nb):
        for i in range(N_AXES):
            s = 0.0
            for b in range(a, nb):
                s += _f_block(a, b, dt) * x[N_AXES * b + i]
            x[N_AXES * a + i] = s
    _apply_f_rows(P, n, dt)
    _transpose(P, n)
    _apply_f_rows(P, n, dt)
    for a in range(nb):
        for b in range(nb):
            v = _q_block(model, a, b, dt, q)
            for i in range(N_AXES):
                P[N_AXES * a + i, N_AXES * b + i] += v
    symmetrize(P, n)
    for r in range(n, N_STATE):
        x[r] = 0.0
        for c in range(N_STATE):
            P[r, c] = 0.0
            P[c, r] = 0.0


@numba.njit(cache=True)
def cholesky(A: np.ndarray, n: int, ridge: float, L: np.ndarray) -> bool:
    """L L^T = A[:n, :n] + ridge I (L lower, in L[:n, :n]); False if not positive definite.

    Only the lower triangle of A is read. A non-finite entry or a pivot that is
    not strictly positive fails the factorisation instead of producing NaN.
    """
    for j in range(n):
        s = A[j, j] + ridge
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0 or not math.isfinite(s):
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@numba.njit(cache=True)
def _forward(L: np.ndarray, n: int, b: np.ndarray) -> None:
    """b <- L^-1 b (L lower triangular, n x n)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]


@numba.njit(cache=True)
def innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, ridge: float,
               nu: np.ndarray, S: np.ndarray, L: np.ndarray, y: np.ndarray
               ) -> tuple[bool, float, float]:
    """nu = z - H x, S = H P H^T + R, L = chol(S + ridge I).

    Returns (ok, nis, log_det_S) with the normalised innovation squared
    nis = nu^T S^-1 nu; the Gaussian log-likelihood of z is
    -(nis + log_det_S + 6 log 2 pi) / 2. ``y`` is scratch (6,).
    """
    for i in range(N_MEAS):
        nu[i] = z[i] - x[i]
        y[i] = nu[i]
        for j in range(N_MEAS):
            S[i, j] = P[i, j] + R[i, j]
    if not cholesky(S, N_MEAS, ridge, L):
        return False, math.inf, math.inf
    _forward(L, N_MEAS, y)
    nis = 0.0
    log_det = 0.0
    for i in range(N_MEAS):
        nis += y[i] * y[i]
        log_det += 2.0 * math.log(L[i, i])
    return True, nis, log_det


@numba.njit(cache=True)
def joseph_update(x: np.ndarray, P: np.ndarray, nu: np.ndarray, R: np.ndarray,
                  L: np.ndarray, n: int, K: np.ndarray, KR: np.ndarray,
                  T: np.ndarray) -> None:
    """Kalman update of x[:n], P[:n, :n] in place, Joseph form, given ``innovation``'s nu, L.

    With H = [I_6 0]: K = P[:, :6] S^-1 (rows solved through L L^T = S),
    T = (I - K H) P, and P+ = T (I - K H)^T + K R K^T, i.e.
    P+[r, c] = T[r, c] + sum_k (K R - T)[r, k] K[c, k]; only c >= r is computed
    and mirrored, so P+ is exactly symmetric. K (9, 6), KR (9, 6), T (9, 9): scratch.
    """
    for r in range(n):
        # K[r, :] = S^-1 P[:6, r]  (forward then backward substitution)
        for i in range(N_MEAS):
            s = P[i, r]
            for k in range(i):
                s -= L[i, k] * K[r, k]
            K[r, i] = s / L[i, i]
        for i in range(N_MEAS - 1, -1, -1):
            s = K[r, i]
            for k in range(i + 1, N_MEAS):
                s -= L[k, i] * K[r, k]
            K[r, i] = s / L[i, i]
    for r in range(n):
        s = 0.0
        for k in range(N_MEAS):
            s += K[r, k] * nu[k]
        x[r] += s
    for r in range(n):
        for c in range(n):
            s = P[r, c]
            for k in range(N_MEAS):
                s -= K[r, k] * P[k, c]
            T[r, c] = s
        for c in range(N_MEAS):
            s = 0.0
            for k in range(N_MEAS):
                s += K[r, k] * R[k, c]
            KR[r, c] = s - T[r, c]
    for r in range(n):
        for c in range(r, n):
            s = T[r, c]
            for k in range(N_MEAS):
                s += KR[r, k] * K[c, k]
            P[r, c] = s
            P[c, r] = s
