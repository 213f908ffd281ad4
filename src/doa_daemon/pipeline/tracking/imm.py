"""Interacting multiple models and the SAFE gate (paper IV-C, SAFE-IMM).

Notation: M models (here CV and CA), mode probabilities mu (M,), Markov
transition matrix Pi with Pi[i, j] = P(mode j at k | mode i at k-1), model-
conditioned means x_i and covariances P_i in the common 9-D layout of
:mod:`doa_daemon.pipeline.tracking.kalman`.

Interaction (Blom and Bar-Shalom, IEEE TAC 33(8), 1988; Bar-Shalom et al. 2001,
section 11.6.6)::

    c_j = sum_i Pi[i, j] mu_i                      predicted mode probability
    w_ij = Pi[i, j] mu_i / c_j                      mixing weights
    x0_j = sum_i w_ij x_i
    P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)^T)

The models do not have the same dimension: CV lacks the acceleration. The rule
used here, stated once: *when model i lacks coordinates that the receiving
model j has, those coordinates of component i are taken from model j itself*
(its mean and its covariance block, uncorrelated with i's other coordinates),
following the "unbiased mixing" of Granstrom, Willett and Bar-Shalom,
"Systematic approach to IMM mixing for unequal dimension states", IEEE TAES
51(4), 2015. CV has no opinion on the acceleration, so mixing it into CA neither
pulls CA's acceleration towards zero (zero padding, what filterpy's
IMMEstimator does with a zero-padded CV, is biased towards zero acceleration)
nor inflates its variance (a fixed "N(0, sigma^2)" substitute injects
w_ij sigma^2 of acceleration variance every frame on top of Q; with sigma^2 =
25 m^2/s^4 at 100 Hz that was about ten times CA's own white-jerk noise on an
accelerating target and made CA visibly underconfident in the NEES test).
Mixing into a smaller model simply drops the coordinates it lacks.

Mode update in the log domain (no underflow for far-off models)::

    log mu_j = log c_j + log N(z; H x_j, S_j) - log sum(...)

Fused output (moment matching) and the SAFE gate, see :func:`safe_bound`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline.tracking.kalman import cholesky

__all__ = [
    "mix",
    "mixture_mean",
    "mode_posterior",
    "safe_bound",
    "second_moment",
    "winner",
]


@numba.njit(cache=True)
def _component(xs: np.ndarray, Ps: np.ndarray, dims: np.ndarray, i: int, j: int, r: int,
               col: int) -> tuple[float, float, float]:
    """Model i's (x_r, x_col, P_rc) as seen by model j under the mixing rule."""
    ni = dims[i]
    x_r = xs[i, r] if r < ni else xs[j, r]
    x_c = xs[i, col] if col < ni else xs[j, col]
    if r < ni and col < ni:
        p = Ps[i, r, col]
    elif r >= ni and col >= ni:
        p = Ps[j, r, col]
    else:
        p = 0.0
    return x_r, x_c, p


@numba.njit(cache=True)
def mix(xs: np.ndarray, Ps: np.ndarray, mu: np.ndarray, trans: np.ndarray,
        dims: np.ndarray, c: np.ndarray, x0: np.ndarray, P0: np.ndarray) -> None:
    """IMM interaction: c (M,), mixed x0 (M, 9), P0 (M, 9, 9) from xs, Ps, mu.

    ``dims[i]`` is model i's number of leading coordinates; the coordinates a
    model lacks are taken from the receiving model (module rule). If c_j = 0 (a
    transition matrix with a zero column), model j keeps its state.
    """
    m_models = mu.shape[0]
    n_state = xs.shape[1]
    for j in range(m_models):
        s = 0.0
        for i in range(m_models):
            s += trans[i, j] * mu[i]
        c[j] = s
    for j in range(m_models):
        nj = dims[j]
        x0[j, :] = 0.0
        P0[j, :, :] = 0.0
        if not c[j] > 0.0:
            for r in range(n_state):
                x0[j, r] = xs[j, r]
                for col in range(n_state):
                    P0[j, r, col] = Ps[j, r, col]
            continue
        for i in range(m_models):
            w = trans[i, j] * mu[i] / c[j]
            for r in range(nj):
                x0[j, r] += w * (xs[i, r] if r < dims[i] else xs[j, r])
        for i in range(m_models):
            w = trans[i, j] * mu[i] / c[j]
            if w == 0.0:
                continue
            for r in range(nj):
                for col in range(r, nj):
                    x_r, x_c, p = _component(xs, Ps, dims, i, j, r, col)
                    P0[j, r, col] += w * (p + (x_r - x0[j, r]) * (x_c - x0[j, col]))
        for r in range(nj):
            for col in range(r + 1, nj):
                P0[j, col, r] = P0[j, r, col]


@numba.njit(cache=True)
def mode_posterior(c: np.ndarray, log_lik: np.ndarray, mu: np.ndarray) -> bool:
    """mu_j proportional to c_j exp(log_lik_j), in the log domain; False if no mode is possible.

    A model with c_j = 0 or log_lik_j = -inf gets probability 0. When every model
    is impossible, mu is left unchanged and False is returned.
    """
    m_models = c.shape[0]
    best = -math.inf
    for j in range(m_models):
        if c[j] > 0.0 and log_lik[j] > -math.inf:
            v = math.log(c[j]) + log_lik[j]
            if v > best:
                best = v
    if not best > -math.inf or not math.isfinite(best):
        return False
    total = 0.0
    for j in range(m_models):
        if c[j] > 0.0 and log_lik[j] > -math.inf:
            total += math.exp(math.log(c[j]) + log_lik[j] - best)
    for j in range(m_models):
        if c[j] > 0.0 and log_lik[j] > -math.inf:
            mu[j] = math.exp(math.log(c[j]) + log_lik[j] - best) / total
        else:
            mu[j] = 0.0
    return True


@numba.njit(cache=True)
def winner(w: np.ndarray) -> int:
    """Index of the most probable model (the first one on a tie)."""
    best = 0
    for i in range(1, w.shape[0]):
        if w[i] > w[best]:
            best = i
    return best


@numba.njit(cache=True)
def mixture_mean(xs: np.ndarray, w: np.ndarray, n: int, x_out: np.ndarray) -> None:
    """x_out[:n] = sum_i w_i xs[i, :n] (the moment-matched mean)."""
    for r in range(n):
        s = 0.0
        for i in range(w.shape[0]):
            s += w[i] * xs[i, r]
        x_out[r] = s


@numba.njit(cache=True)
def second_moment(xs: np.ndarray, Ps: np.ndarray, w: np.ndarray, center: np.ndarray,
                  n: int, P_out: np.ndarray) -> None:
    """P_out[:n, :n] = sum_i w_i (P_i + (x_i - center)(x_i - center)^T).

    With center = the mixture mean this is the moment-matched covariance; with
    center = the winner's mean it is the mean-squared error of reporting the
    winner under the mixture posterior, i.e. P_mix + (x_mix - x_w)(x_mix - x_w)^T.
    Either way it includes the spread of the means, so the reported covariance
    is honest about model disagreement.
    """
    for r in range(n):
        for col in range(r, n):
            s = 0.0
            for i in range(w.shape[0]):
                s += w[i] * (Ps[i, r, col] + (xs[i, r] - center[r]) * (xs[i, col] - center[col]))
            P_out[r, col] = s
            P_out[col, r] = s


@numba.njit(cache=True)
def safe_bound(xs: np.ndarray, Ps: np.ndarray, w: np.ndarray, w_idx: int, n: int,
               ridge: float, Pbar: np.ndarray, L: np.ndarray, d: np.ndarray) -> float:
    """SAFE drift bound B >= ||x_mix - x_w|| on the leading n coordinates.

    As in the authors' code (notes, "SAFE-IMM")::

        t      = 1 - w_w = sum_{i != w} w_i                tail mass
        P_bar  = (P_w + sum_{i != w} (w_i / t) P_i) / 2 + ridge I
        avgd2  = sum_{i != w} (w_i / t) (x_i - x_w)^T P_bar^-1 (x_i - x_w)
        B      = t sqrt(trace(P_bar) avgd2)

    Proof that B bounds the jump between the mixture and the winner, for any
    symmetric positive definite A in place of P_bar. With d_i = x_i - x_w and
    normalised weights, x_mix - x_w = sum_{i != w} w_i d_i = t sum_{i != w} (w_i/t) d_i.
    The triangle inequality and Jensen's inequality on the convex square
    (the weights w_i/t sum to one) give
    ||x_mix - x_w|| <= t sum (w_i/t) ||d_i|| <= t sqrt(sum (w_i/t) ||d_i||^2).
    For SPD A, A^-1 >= I / lambda_max(A), so ||d||^2 <= lambda_max(A) d^T A^-1 d
    <= trace(A) d^T A^-1 d. Hence ||x_mix - x_w|| <= t sqrt(trace(A) avgd2) = B.
    The proof needs trace and inverse of the *same* matrix: the trace here
    includes the ridge (n ridge), which the authors' code leaves out (their
    trace(P_bar) without the ridge is not a bound when P_bar is close to rank
    one; nor is a Cholesky factor cached from an earlier P_bar, as they do).
    The bound is tight when one rival's d lies along a rank-one P_bar.

    Returns +inf when P_bar cannot be factorised (the gate then fails) and 0
    when the winner has all the mass. Pbar, L (n, n) and d (n,) are scratch.
    """
    m_models = w.shape[0]
    t = 0.0
    for i in range(m_models):
        if i != w_idx:
            t += w[i]
    if not t > 0.0:
        return 0.0
    for r in range(n):
        for col in range(n):
            s = 0.0
            for i in range(m_models):
                if i != w_idx:
                    s += (w[i] / t) * Ps[i, r, col]
            Pbar[r, col] = 0.5 * (Ps[w_idx, r, col] + s)
    for r in range(n):
        for col in range(r + 1, n):
            v = 0.5 * (Pbar[r, col] + Pbar[col, r])
            Pbar[r, col] = v
            Pbar[col, r] = v
    if not cholesky(Pbar, n, ridge, L):
        return math.inf
    trace = n * ridge
    for r in range(n):
        trace += Pbar[r, r]
    avg_d2 = 0.0
    for i in range(m_models):
        if i == w_idx:
            continue
        for r in range(n):
            s = xs[i, r] - xs[w_idx, r]
            for k in range(r):
                s -= L[r, k] * d[k]
            d[r] = s / L[r, r]
        d2 = 0.0
        for r in range(n):
            d2 += d[r] * d[r]
        avg_d2 += (w[i] / t) * d2
    return t * math.sqrt(trace * avg_d2)
