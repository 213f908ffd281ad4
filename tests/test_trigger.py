"""DR-CVaR trigger: risk coefficients, timing, and what it must and must not fire on."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import trigger as T
from doa_daemon.pipeline.avoidance import Avoider, TrackArrays

CFG = Config().avoidance
FRAME = 0.01


def _avoider(**changes) -> Avoider:
    return Avoider(dataclasses.replace(CFG, **changes), 4)


def _tracks(pos, vel, pos_var=0.01, vel_var=0.04, status=2) -> TrackArrays:
    tr = TrackArrays(4)
    tr.status[0] = status
    tr.track_id[0] = 1
    tr.pos[0] = pos
    tr.vel[0] = vel
    tr.cov[0] = np.diag([pos_var] * 3 + [vel_var] * 3)
    return tr


def _fly(av: Avoider, start, vel, seconds: float, **kw):
    """Noise-free straight obstacle against a hovering ego; yields (t, command, row).

    The command is copied: the avoider reuses its command object.
    """
    start = np.asarray(start, float)
    vel = np.asarray(vel, float)
    z = np.zeros(3)
    tr = _tracks(start, vel, **kw)
    for k in range(int(seconds / FRAME)):
        t = k * FRAME
        tr.pos[0] = start + vel * t
        cmd = copy.copy(av.step(t, z, z, z, tr))
        yield t, cmd, av.obstacles[0].copy()


def test_gaussian_cvar_coefficient_matches_monte_carlo() -> None:
    c = T.gaussian_cvar_coefficient(0.01)
    assert c == pytest.approx(2.6652, abs=1e-4)
    x = np.sort(np.random.default_rng(0).standard_normal(4_000_000))
    tail = x[int(0.99 * x.size):]
    assert tail.mean() == pytest.approx(c, abs=0.01)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.01, 0.5), st.floats(0.05, 0.95), st.floats(0.1, 5.0))
def test_cantelli_bound_holds_for_any_distribution(eps, p, spread) -> None:
    """P(X <= mu - kappa sigma) <= eps for two-point and heavy-tailed laws alike."""
    kappa = T.cantelli_kappa(eps)
    rng = np.random.default_rng(1)
    samples = [
        np.where(rng.random(200_000) < p, -spread, spread * p / (1 - p)),   # two-point
        rng.standard_t(3, 200_000),
        rng.exponential(spread, 200_000),
    ]
    for x in samples:
        mu, sd = x.mean(), x.std()
        assert np.mean(x <= mu - kappa * sd) <= eps + 0.005
    # and tight: X = -kappa with probability eps, 1/kappa otherwise, has mean 0,
    # variance 1 and P(X <= 0 - kappa * 1) = eps exactly
    mean = eps * -kappa + (1 - eps) / kappa
    var = eps * kappa ** 2 + (1 - eps) / kappa ** 2 - mean ** 2
    assert mean == pytest.approx(0.0, abs=1e-12) and var == pytest.approx(1.0)


def test_wasserstein_widening_is_attained_by_shifting_the_tail() -> None:
    """Moving the worst alpha-tail of N(0,1) by theta/sqrt(alpha) costs W2 = theta."""
    alpha, theta = CFG.cvar_alpha, CFG.wasserstein_radius
    x = np.sort(np.random.default_rng(2).standard_normal(2_000_000))
    n_tail = int(alpha * x.size)
    shifted = x.copy()
    shifted[-n_tail:] += theta / math.sqrt(alpha)
    w2 = math.sqrt(np.mean((shifted - x) ** 2))       # monotone coupling
    assert w2 == pytest.approx(theta, rel=1e-3)
    cvar = shifted[-n_tail:].mean()
    assert cvar == pytest.approx(T.gaussian_cvar_coefficient(alpha)
                                 + theta / math.sqrt(alpha), abs=0.01)


def test_head_on_fires_with_the_timing_margin_over_the_vehicle_model() -> None:
    v = 6.0
    av = _avoider()
    rows = list(_fly(av, (9.0, 0.0, 0.0), (-v, 0.0, 0.0), 1.2))
    fired = [(t, cmd, row) for t, cmd, row in rows if cmd.triggered]
    assert len(fired) == 1
    t_fire, cmd, row = fired[0]
    # t_hit = (r - R_sum) / v reaches k_t (t_act + sqrt(2 R_sum / a_lat)) + t_dec, t_dec
    # the next decision's latency and the time until the radar may see it again
    t_act = CFG.actuation_delay_s + CFG.actuation_lag_s
    t_need = t_act + math.sqrt(2 * CFG.r_sum_m / CFG.lateral_accel_mps2)
    t_dec = CFG.decision_latency_s + CFG.look_gap_s
    assert row[T.C_TNEED] == pytest.approx(t_need)
    d_expected = CFG.r_sum_m + v * (CFG.timing_margin * t_need + t_dec)
    assert d_expected - v * FRAME <= cmd.d_t_m <= d_expected + 1e-9
    assert row[T.C_THIT] <= CFG.timing_margin * row[T.C_TNEED] + t_dec
    # one frame earlier the timing condition did not hold yet
    before = [r for t, c, r in rows if t < t_fire][-1]
    assert before[T.C_THIT] > CFG.timing_margin * before[T.C_TNEED] + t_dec
    # d_crit = v_rel (t_end + t_evade) and the trigger leaves a margin over it
    assert cmd.d_crit_m == pytest.approx(v * (0.015 + math.sqrt(2 * 0.8 / 15)))
    assert cmd.d_t_m > cmd.d_crit_m


def test_a_slower_vehicle_model_fires_earlier() -> None:
    """Timing follows the configured response: less lateral acceleration, earlier fire."""
    def d_t(**changes) -> float:
        rows = _fly(_avoider(**changes), (12.0, 0.0, 0.0), (-6.0, 0.0, 0.0), 1.8)
        return next(c.d_t_m for _, c, _ in rows if c.triggered)

    base = d_t()
    assert d_t(lateral_accel_mps2=2.5) > base + 0.5
    assert d_t(actuation_lag_s=0.3) > base + 0.5
    assert d_t(timing_margin=1.0) < base - 0.5


@pytest.mark.parametrize("speed", [3.0, 6.0, 8.4])
@pytest.mark.parametrize("angle", [0.0, math.pi / 2, math.pi])
def test_three_metre_pass_by_never_fires(speed, angle) -> None:
    start = np.array([4.0, 3.0 * math.cos(angle), -3.0 * math.sin(angle)])
    av = _avoider()
    for _, cmd, row in _fly(av, start, (-speed, 0.0, 0.0), 8.0 / speed):
        assert not cmd.triggered and not cmd.active
    assert av.counters["obstacles_firing"] == 0


def test_receding_obstacle_never_fires() -> None:
    av = _avoider()
    for _, cmd, row in _fly(av, (0.9, 0.0, 0.0), (4.0, 0.0, 0.0), 0.5):
        assert row[T.C_FIRE] == 0.0 and not cmd.active


def test_only_confirmed_finite_tracks_count() -> None:
    av = _avoider()
    z = np.zeros(3)
    tr = _tracks((2.0, 0.0, 0.0), (-8.0, 0.0, 0.0), status=1)
    av.step(0.0, z, z, z, tr)
    assert av.obstacles[0, T.C_VALID] == 0.0
    tr.status[0] = 2
    tr.cov[0, 3, 4] = np.nan
    cmd = av.step(0.01, z, z, z, tr)
    assert av.counters["nonfinite_tracks"] == 1 and not cmd.triggered
    tr.cov[0, 3, 4] = 0.0
    tr.cov[0, 2, 2] = -1.0                 # a covariance with a negative variance
    av.step(0.02, z, z, z, tr)
    assert av.counters["nonfinite_tracks"] == 2
    assert av.counters["obstacles_considered"] == 0


def test_widening_is_the_dr_cvar_margin() -> None:
    """delta = c_alpha sigma + theta / sqrt(alpha) + abar t^2 / 2 at the worst grid time."""
    av = _avoider()
    pos_var, vel_var = 0.04, 0.09
    z = np.zeros(3)
    tr = _tracks((8.0, 0.5, 0.0), (-4.0, 0.0, 0.0), pos_var=pos_var, vel_var=vel_var)
    av.step(0.0, z, z, z, tr)
    row = av.obstacles[0]
    c_alpha = T.gaussian_cvar_coefficient(CFG.cvar_alpha)
    w = CFG.wasserstein_radius / math.sqrt(CFG.cvar_alpha)
    # isotropic covariance: sigma(t)^2 = pos_var + t^2 vel_var in every direction
    best = -math.inf
    for t in [k * CFG.prediction_step_s for k in range(16)] + [row[T.C_TCA]]:
        mu = np.array([-8.0 + 4.0 * t, -0.5, 0.0])
        widen = c_alpha * math.sqrt(pos_var + t * t * vel_var) + w
        loss = CFG.r_sum_m - np.linalg.norm(mu) + widen
        if loss > best:
            best, best_widen = loss, widen
    assert row[T.C_LOSS] == pytest.approx(best)
    assert row[T.C_WIDEN] == pytest.approx(best_widen)
    assert row[T.C_ENV] == 0.0                # a CV track: the envelope starts at zero


def test_acceleration_envelope_brings_the_trigger_forward() -> None:
    """A ballistic track (CA model's acc = g) triggers earlier than a CV one."""
    g = 9.81
    plain = _avoider()
    d_plain = [c.d_t_m for _, c, _ in _fly(plain, (10.0, 0, 0), (-6.0, 0, 0), 1.6)
               if c.triggered][0]
    av = _avoider()
    z = np.zeros(3)
    v0 = np.array([-6.0, 0.0, -0.5 * g * 10.0 / 6.0])    # lobbed to reach the ego
    tr = _tracks((10.0, 0, 0), v0)
    tr.acc[0] = (0.0, 0.0, g)
    d_env = None
    for k in range(160):
        t = k * FRAME
        tr.pos[0] = np.array([10.0, 0, 0]) + v0 * t + 0.5 * np.array([0, 0, g]) * t * t
        tr.vel[0] = v0 + np.array([0, 0, g]) * t
        cmd = av.step(t, z, z, z, tr)
        if cmd.triggered:
            d_env = cmd.d_t_m
            break
    assert av.obstacles[0, T.C_ENV] == pytest.approx(g, abs=0.05)
    assert d_env is not None and d_env > d_plain


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=6, max_size=6),
       st.floats(1e-6, 100.0), st.floats(1e-6, 100.0))
def test_table_is_always_finite(state, pos_var, vel_var) -> None:
    av = _avoider()
    tr = _tracks(state[:3], state[3:], pos_var=pos_var, vel_var=vel_var)
    z = np.zeros(3)
    for k in range(3):
        cmd = av.step(k * FRAME, z, z, z, tr)
        assert np.all(np.isfinite(av.obstacles))
        assert np.all(np.isfinite(cmd.accel_ned_mps2))
        assert np.all(np.abs(cmd.accel_ned_mps2) <= CFG.a_max_mps2)
