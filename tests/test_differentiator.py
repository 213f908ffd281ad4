"""Sliding-mode differentiator: convergence, no chattering at 100 Hz, noise."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance.differentiator import smd_envelope, smd_reset, smd_step

CFG = Config().avoidance
GAMMA = CFG.smd_lipschitz
L0, L1, L2 = CFG.smd_gains
EPS = CFG.smd_regularisation
DT = 0.01                               # 100 Hz frames


def _run(signal, seconds: float, noise_m: float = 0.0, seed: int = 0,
         z_init=(0.0, 0.0, 0.0)):
    rng = np.random.default_rng(seed)
    z = np.zeros((3, 3))
    f0, v0, a0 = signal(0.0)
    smd_reset(z, f0, np.full(3, z_init[1]), np.full(3, z_init[2]))
    out = []
    for k in range(1, int(seconds / DT) + 1):
        t = k * DT
        f, v, a = signal(t)
        smd_step(z, f + rng.normal(0.0, noise_m, 3), DT, GAMMA, L0, L1, L2, EPS)
        out.append((t, z.copy(), v, a))
    return out


def _parabola(acc):
    acc = np.asarray(acc, dtype=float)

    def f(t):
        return 0.5 * acc * t * t, acc * t, acc
    return f


def test_converges_to_a_constant_acceleration() -> None:
    out = _run(_parabola([1.0, -0.5, 0.25]), 8.0)
    late = [(z, v, a) for t, z, v, a in out if t > 6.0]
    acc_err = max(np.abs(z[:, 2] - a).max() for z, v, a in late)
    vel_err = max(np.abs(z[:, 1] - v).max() for z, v, a in late)
    assert acc_err < 0.12 and vel_err < 0.05, (acc_err, vel_err)


def test_exact_on_a_constant_acceleration_it_already_knows() -> None:
    # started on the right state, the Livne-Levant step keeps it (no drift)
    acc = np.array([0.0, 0.0, 9.80665])
    z = np.zeros((3, 3))
    smd_reset(z, np.zeros(3), np.zeros(3), acc)
    for k in range(1, 101):
        t = k * DT
        smd_step(z, 0.5 * acc * t * t, DT, GAMMA, L0, L1, L2, EPS)
    assert np.abs(z[:, 2] - acc).max() < 1e-9
    assert smd_envelope(z) == np.linalg.norm(z[:, 2])


def test_tracks_a_smooth_signal_within_the_lipschitz_bound() -> None:
    # f = sin(t): |f'''| = |cos t| <= 1 < gamma
    def sine(t):
        s = np.full(3, np.sin(t))
        return s, np.full(3, np.cos(t)), -s
    out = _run(sine, 12.0, z_init=(0.0, 1.0, 0.0))
    late = [(z, v, a) for t, z, v, a in out if t > 8.0]
    assert max(np.abs(z[:, 1] - v).max() for z, v, a in late) < 0.06
    assert max(np.abs(z[:, 2] - a).max() for z, v, a in late) < 0.3


def test_does_not_chatter_at_100_hz_on_noisy_positions() -> None:
    # filtered track positions: 5 cm noise; the estimate must stay smooth
    out = _run(_parabola([1.0, 0.0, 0.0]), 8.0, noise_m=0.05, seed=1)
    acc = np.array([z[0, 2] for t, z, v, a in out if t > 4.0])
    # the discontinuous term moves z2 by at most dt * L2 * gamma per frame
    assert np.abs(np.diff(acc)).max() <= DT * L2 * GAMMA + 1e-12
    assert abs(acc.mean() - 1.0) < 0.15 and acc.std() < 0.15


@settings(max_examples=50, deadline=None)
@given(st.floats(-5, 5), st.floats(0.001, 0.05))
def test_acceleration_slew_is_bounded_by_l2_gamma(jump: float, dt: float) -> None:
    z = np.zeros((3, 3))
    smd_reset(z, np.zeros(3), np.zeros(3), np.zeros(3))
    before = z[:, 2].copy()
    smd_step(z, np.full(3, jump), dt, GAMMA, L0, L1, L2, EPS)
    assert np.all(np.abs(z[:, 2] - before) <= dt * L2 * GAMMA + 1e-12)
    assert np.all(np.isfinite(z))


def test_non_finite_initial_acceleration_starts_at_zero() -> None:
    z = np.ones((3, 3))
    smd_reset(z, np.zeros(3), np.zeros(3), np.array([np.nan, 0.0, 0.0]))
    assert np.array_equal(z[:, 2], np.zeros(3))
