"""Constant-velocity and constant-acceleration Kalman models in one 9-D layout.

Both models of the SAFE-IMM tracker (paper IV-C) share the state layout::

    s = (x, y, z, vx, vy, vz, ax, ay, az)      [m, m/s, m/s^2], local NED

and the first six entries are always the Tracks output. Two measurement models
(:func:`linear_measurement`, :func:`radial_measurement`):

* position and velocity, z = (x, y, z, vx, vy, vz), H = [I_6 0] (a candidate with
  a least-squares velocity);
* position and radial velocity from the radar at o, z = (x, y, z, v_r),
  h(s) = (p, u . v) with u = (p - o) / |p - o|, linearised at the predicted state
  as an extended Kalman filter does (a candidate with a Doppler only).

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

    S = H P H^T + R,  K = P H^T S^-1,  x+ = x + K (z - h(x)),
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
    "N_RADIAL",
    "N_STATE",
    "RHO_MIN_M",
    "cholesky",
    "innovation",
    "joseph_update",
    "line_of_sight",
    "linear_measurement",
    "model_dim",
    "predict",
    "process_noise",
    "radial_measurement",
    "radial_second_order",
    "symmetrize",
    "transition_matrix",
]

N_STATE = 9          # (x, y, z, vx, vy, vz, ax, ay, az)
N_MEAS = 6           # (x, y, z, vx, vy, vz): the largest measurement
N_RADIAL = 4         # (x, y, z, v_r): position and radial velocity
#: nearer than this to the radar the line of sight of a radial velocity is undefined [m]
RHO_MIN_M = 1e-3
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
def linear_measurement(x: np.ndarray, m: int, hx: np.ndarray, H: np.ndarray) -> None:
    """h(x) = x[:m] and H = [I_m 0] (m = 3: position; m = 6: position and velocity)."""
    for i in range(m):
        hx[i] = x[i]
        for j in range(N_STATE):
            H[i, j] = 1.0 if i == j else 0.0


@numba.njit(cache=True)
def line_of_sight(origin: np.ndarray, p: np.ndarray) -> tuple[float, float, float, float]:
    """(rho, u) of p seen from origin: rho = |p - o|, u = (p - o) / rho; (0, 0, 0, 0) when
    rho < RHO_MIN_M (the direction is undefined at the radar)."""
    d0 = p[0] - origin[0]
    d1 = p[1] - origin[1]
    d2 = p[2] - origin[2]
    rho = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if not rho >= RHO_MIN_M:
        return 0.0, 0.0, 0.0, 0.0
    return rho, d0 / rho, d1 / rho, d2 / rho


@numba.njit(cache=True)
def radial_measurement(x: np.ndarray, origin: np.ndarray, hx: np.ndarray,
                       H: np.ndarray) -> bool:
    """Position and radial velocity from the radar at ``origin``: h(x) = (p, u . v).

    u = (p - o) / rho, rho = |p - o|, and the Jacobian at x (the EKF's linearisation,
    Bar-Shalom et al. 2001, section 10.3)::

        H = [[I_3,                    0,   0],
             [(v - (u . v) u)^T / rho, u^T, 0]]

    since d(u . v)/dp = (I - u u^T) v / rho. The position row of the Doppler is what
    carries the range-rate curvature r'' = |v - (u . v) u|^2 / rho (the cross-range
    speed, hence the miss distance) into the state. False (hx, H untouched) when
    rho < RHO_MIN_M: the line of sight is undefined at the radar.
    """
    rho, u0, u1, u2 = line_of_sight(origin, x)
    if rho == 0.0:
        return False
    vr = u0 * x[3] + u1 * x[4] + u2 * x[5]
    for i in range(3):
        hx[i] = x[i]
        for j in range(N_STATE):
            H[i, j] = 1.0 if i == j else 0.0
    hx[3] = vr
    for j in range(N_STATE):
        H[3, j] = 0.0
    H[3, 0] = (x[3] - vr * u0) / rho
    H[3, 1] = (x[4] - vr * u1) / rho
    H[3, 2] = (x[5] - vr * u2) / rho
    H[3, 3] = u0
    H[3, 4] = u1
    H[3, 5] = u2
    return True


@numba.njit(cache=True)
def radial_second_order(x: np.ndarray, P: np.ndarray, origin: np.ndarray, Hxx: np.ndarray,
                        A: np.ndarray) -> tuple[float, float]:
    """Mean and variance of the quadratic term of h = u . v under x ~ N(x, P).

    h(x + e) = h(x) + H e + e^T Hxx e / 2 + ..., Hxx the Hessian of h on (p, v).
    For e ~ N(0, P) the quadratic term has mean tr(Hxx P) / 2 and variance
    tr(Hxx P Hxx P) / 2 (exact for a quadratic h; the Gaussian second-order filter
    of Athans, Wishner and Bertolini, IEEE TAC 13(5), 1968, and Bar-Shalom et al.
    2001, section 10.3.3, use them). With g = (v - (u . v) u) / rho and the
    projector Pi = I - u u^T::

        d2h/dp2  = -(u g^T + g u^T) / rho - (u . v) Pi / rho^2
        d2h/dpdv = Pi / rho,   d2h/dv2 = 0

    The tracker keeps the first-order prediction h(x) and adds the term's second
    moment, mean^2 + variance, to the radial velocity's variance: the innovation
    z - h(x) - H e then has exactly that much more spread, so the update is
    honest, and the best-measured component (along the line of sight) is not
    moved by a mean that depends on the unknown cross-range errors.

    Why it matters: h is bilinear in the cross-range position and velocity errors.
    A new track knows its cross-range velocity to ``cross_range_velocity_std_mps``
    (5 m/s) and its cross-range position to an angle std times the range, so the
    first-order EKF alone would trust the Doppler to its 0.1 m/s while the
    linearisation is wrong by metres per second (tr(Pi P_vv Pi P_pp) / rho^2). The
    term fades as the track converges. P's leading 6 x 6 (position, velocity)
    block is read; Hxx and A (6, 6) are scratch. Returns (mean, variance); (0, 0)
    when rho < RHO_MIN_M.
    """
    rho, u0, u1, u2 = line_of_sight(origin, x)
    if rho == 0.0:
        return 0.0, 0.0
    u = (u0, u1, u2)
    vr = u[0] * x[3] + u[1] * x[4] + u[2] * x[5]
    g = ((x[3] - vr * u[0]) / rho, (x[4] - vr * u[1]) / rho, (x[5] - vr * u[2]) / rho)
    for i in range(3):
        for j in range(3):
            proj = (1.0 if i == j else 0.0) - u[i] * u[j]
            Hxx[i, j] = -(u[i] * g[j] + g[i] * u[j]) / rho - vr * proj / (rho * rho)
            Hxx[i, 3 + j] = proj / rho
            Hxx[3 + i, j] = proj / rho
            Hxx[3 + i, 3 + j] = 0.0
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += Hxx[i, k] * P[k, j]
            A[i, j] = s
    bias = 0.0
    var = 0.0
    for i in range(6):
        bias += A[i, i]
        for j in range(6):
            var += A[i, j] * A[j, i]
    return 0.5 * bias, 0.5 * var


@numba.njit(cache=True)
def innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray, hx: np.ndarray, H: np.ndarray,
               R: np.ndarray, m: int, n: int, ridge: float, nu: np.ndarray, PHt: np.ndarray,
               S: np.ndarray, L: np.ndarray, y: np.ndarray) -> tuple[bool, float, float]:
    """nu = z - h(x), PHt = P H^T, S = H P H^T + R, L = chol(S + ridge I).

    m measurement and n state coordinates are used (z, hx, R: m; P: n x n; H: m x n;
    x is not read, h(x) comes in as ``hx``). Returns (ok, nis, log_det_S) with the
    normalised innovation squared nis = nu^T S^-1 nu; the Gaussian log-likelihood of
    z is -(nis + log_det_S + m log 2 pi) / 2. ``y`` (m,) is scratch.
    """
    for i in range(m):
        nu[i] = z[i] - hx[i]
        y[i] = nu[i]
    for r in range(n):
        for k in range(m):
            s = 0.0
            for c in range(n):
                s += P[r, c] * H[k, c]
            PHt[r, k] = s
    for i in range(m):
        for j in range(i, m):
            s = R[i, j] if j == i else 0.5 * (R[i, j] + R[j, i])
            for c in range(n):
                s += H[i, c] * PHt[c, j]
            S[i, j] = s
            S[j, i] = s
    if not cholesky(S, m, ridge, L):
        return False, math.inf, math.inf
    _forward(L, m, y)
    nis = 0.0
    log_det = 0.0
    for i in range(m):
        nis += y[i] * y[i]
        log_det += 2.0 * math.log(L[i, i])
    return True, nis, log_det


@numba.njit(cache=True)
def joseph_update(x: np.ndarray, P: np.ndarray, nu: np.ndarray, H: np.ndarray,
                  R: np.ndarray, L: np.ndarray, PHt: np.ndarray, m: int, n: int,
                  K: np.ndarray, KR: np.ndarray, T: np.ndarray) -> None:
    """(Extended) Kalman update of x[:n], P[:n, :n] in place, Joseph form.

    Takes :func:`innovation`'s nu, PHt = P H^T and L L^T = S. K = PHt S^-1 (rows
    solved through L), x += K nu, T = (I - K H) P = P - K PHt^T and
    P+ = T (I - K H)^T + K R K^T = T + (K R - T H^T) K^T; only c >= r is
    computed and mirrored, so P+ is exactly symmetric. K, KR (9, 6) and T (9, 9)
    are scratch.
    """
    for r in range(n):
        # K[r, :] = S^-1 PHt[r, :]  (forward then backward substitution)
        for i in range(m):
            s = PHt[r, i]
            for k in range(i):
                s -= L[i, k] * K[r, k]
            K[r, i] = s / L[i, i]
        for i in range(m - 1, -1, -1):
            s = K[r, i]
            for k in range(i + 1, m):
                s -= L[k, i] * K[r, k]
            K[r, i] = s / L[i, i]
    for r in range(n):
        s = 0.0
        for k in range(m):
            s += K[r, k] * nu[k]
        x[r] += s
    for r in range(n):
        for c in range(n):
            s = P[r, c]
            for k in range(m):
                s -= K[r, k] * PHt[c, k]
            T[r, c] = s
    for r in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += K[r, k] * R[k, j]
            for c in range(n):
                s -= T[r, c] * H[j, c]
            KR[r, j] = s
    for r in range(n):
        for c in range(r, n):
            s = T[r, c]
            for k in range(m):
                s += KR[r, k] * K[c, k]
            P[r, c] = s
            P[c, r] = s
