"""Sliding-mode (robust exact) differentiator for obstacle acceleration envelopes.

The letter (section V) estimates obstacle acceleration envelopes with an SMD
differentiator with (gamma, L0, L1, L2) = (1.5, 4.0, 3.0, 2.0) and a
regularisation alpha_smd = 1e-2. We read them as Levant's second-order
robust exact differentiator in non-recursive form (Levant, "Higher-order
sliding modes, differentiation and output-feedback control", Int. J. Control
76(9-10), 2003, eq. 8; Levant, "Homogeneity approach to high-order sliding mode
design", Automatica 41(5), 2005). For a signal f with |f'''| <= gamma and
e = z0 - f::

    z0' = -L0 gamma^(1/3) |e|^(2/3) sgn(e) + z1        (z0 -> f)
    z1' = -L1 gamma^(2/3) |e|^(1/3) sgn(e) + z2        (z1 -> f')
    z2' = -L2 gamma       sgn(e)                       (z2 -> f'')

Here L0 weighs the position correction and L2 the discontinuous term. That term
must dominate the Lipschitz bound, which needs L2 > 1. L2 = 2 with L1 = 3 and
L0 = 4 converges (see tests/test_differentiator.py).

Two choices keep it from chattering at the 100 Hz frame rate, both ours:

* The discontinuous sgn(e) is replaced by the smoothed sign s / (|s| + eps)
  with eps = alpha_smd (the letter's regularisation). This is the standard
  boundary-layer approximation (Slotine and Li, "Applied Nonlinear Control",
  1991, sec. 7.3). Inside |e| < eps the correction is continuous, so the
  estimate does not flip sign from frame to frame on measurement noise.
* The update is the Livne-Levant discretisation (Livne and Levant, "Proper
  discretization of homogeneous differentiators", Automatica 50(8), 2014,
  eq. 9): explicit Euler for the corrections, plus the Taylor term dt^2/2 z2 in
  the z0 update. That keeps the accuracy of the continuous differentiator
  instead of letting the sampling excite the sliding mode. It is arranged as a
  prediction to the sample's time followed by the correction with that sample's
  error, so the estimate at t uses the sample at t (Livne and Levant's form
  lags one sample) and a parabola it already knows is kept exactly.

The slowest thing in the differentiator is z2: it can change by at most
L2 gamma = 3 m/s^2 per second. A ball tracked for half a second therefore keeps
roughly its initial z2, the tracker's acceleration (zero for CV tracks). That
is the honest consequence of the letter's small Lipschitz constant. The
*envelope* used by the avoider is ||z2||, the magnitude of the estimated
acceleration; the avoider treats the obstacle's acceleration as any vector of
at most that norm.

Kernels run per axis and per track slot in place; the :class:`~doa_daemon.pipeline.
avoidance.Avoider` owns the (T, 3, 3) state.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["smd_envelope", "smd_reset", "smd_step"]


@numba.njit(cache=True)
def smd_reset(z: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
    """Start the differentiator of one track: z[axis] = (pos, vel, acc) per axis.

    z (3, 3): rows = axes (N, E, D), columns = (z0, z1, z2). A non-finite
    acceleration (a CV-only tracker) starts z2 at zero.
    """
    acc_ok = math.isfinite(acc[0]) and math.isfinite(acc[1]) and math.isfinite(acc[2])
    for k in range(3):
        z[k, 0] = pos[k]
        z[k, 1] = vel[k]
        z[k, 2] = acc[k] if acc_ok else 0.0


@numba.njit(cache=True)
def smd_step(z: np.ndarray, f: np.ndarray, dt: float, gamma: float, l0: float,
             l1: float, l2: float, eps: float) -> None:
    """Advance the differentiator z (3, 3) by ``dt`` [s] to the samples f (3,) at t + dt.

    Predict with the Taylor terms, then correct with that sample's error
    e = z0^- - f (module docstring):

        z0^- = z0 + dt z1 + dt^2/2 z2,  z1^- = z1 + dt z2,  z2^- = z2
        z0 = z0^- - dt L0 gamma^(1/3) |e|^(2/3) s(e)
        z1 = z1^- - dt L1 gamma^(2/3) |e|^(1/3) s(e)
        z2 = z2^- - dt L2 gamma s(e),      s(e) = e / (|e| + eps)
    """
    g13 = gamma ** (1.0 / 3.0)
    g23 = gamma ** (2.0 / 3.0)
    half_dt2 = 0.5 * dt * dt
    for k in range(3):
        z0 = z[k, 0] + dt * z[k, 1] + half_dt2 * z[k, 2]
        z1 = z[k, 1] + dt * z[k, 2]
        e = z0 - f[k]
        ae = abs(e)
        se = e / (ae + eps)
        z[k, 0] = z0 - dt * l0 * g13 * ae ** (2.0 / 3.0) * se
        z[k, 1] = z1 - dt * l1 * g23 * ae ** (1.0 / 3.0) * se
        z[k, 2] -= dt * l2 * gamma * se


@numba.njit(cache=True)
def smd_envelope(z: np.ndarray) -> float:
    """||z2||: magnitude of the estimated acceleration [m/s^2]."""
    s = 0.0
    for k in range(3):
        s += z[k, 2] * z[k, 2]
    return math.sqrt(s)
