"""The SAFE-IMM + GNN tracker end to end: consistency, identities, life-cycle, numerics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config, TrackerConfig, config_from_mapping
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.kalman import MODEL_CA, MODEL_CV, process_noise, transition_matrix
from doa_daemon.pipeline.latency import StageTimes
from doa_daemon.pipeline.tracking import (
    COUNTER_NAMES,
    STATUS_CONFIRMED,
    STATUS_FREE,
    Tracker,
)

DT_S = 0.01          # the radar's 100 Hz frame period (paper IV-A)
RUNS = 100           # Monte Carlo runs of the consistency tests
STEPS = 150          # 1.5 s of track: longer than a throw's flight to the drone
SETTLE_STEPS = 20    # the IMM's switching window at track start (0.2 s), judged apart
NEES_IN_BAND = 0.90  # least fraction of settled time steps whose mean NEES is in the band
SWITCH_NEES_MAX = 2.5  # bound on the mean NEES / 6 during the switching window


class Candidates:
    """The Candidates contract's arrays the tracker reads (detection owns the real one)."""

    def __init__(self, capacity: int = 8) -> None:
        self.meas = np.zeros((capacity, 6))
        self.cov = np.zeros((capacity, 6, 6))
        self.count = 0

    def set(self, zs, Rs) -> Candidates:
        self.count = len(zs)
        for i, (z, R) in enumerate(zip(zs, Rs)):
            self.meas[i] = z
            self.cov[i] = R
        return self


@pytest.fixture(scope="module")
def warm() -> None:
    Tracker(TrackerConfig()).warm_up()


# ----------------------------------------------------------------- simulation
def measurement_cov(rng: np.random.Generator) -> np.ndarray:
    """R with position std 0.05/0.05/0.08 m, velocity std 0.1/0.1/0.15 m/s, correlated."""
    std = np.array([0.05, 0.05, 0.08, 0.1, 0.1, 0.15])
    a = rng.normal(size=(6, 6))
    s = a @ a.T + 6.0 * np.eye(6)
    corr = s / np.sqrt(np.outer(np.diag(s), np.diag(s)))
    return corr * np.outer(std, std)


def simulate(kind: str, rng: np.random.Generator, cfg: TrackerConfig) -> np.ndarray:
    """True states (STEPS, 9) in local NED, with the models' own process noise.

    straight: the CV model's process (q_cv). accelerating: the CA model's process
    (q_ca) from a ballistic start, gravity plus a sideways push. turning: the CA
    process with its horizontal acceleration, initially v w normal to the
    velocity, rotated at w about the vertical (a curving throw: v = 8 m/s,
    w = 0.25 rad/s, 2 m/s^2 lateral); the turn's own jerk v w^2 = 0.5 m/s^3 is
    unmodelled and about the CA model's white-jerk envelope sqrt(q_ca / 1 s) =
    0.45 m/s^3 (a sharper turn, w = 0.5 rad/s, is flagged as overconfident).
    """
    x = np.array([6.0, 1.0, -1.5, -3.0, 0.5, 0.5, 0.0, 0.0, 0.0])
    model, q = (MODEL_CV, cfg.q_cv) if kind == "straight" else (MODEL_CA, cfg.q_ca)
    turn_rate = 0.0
    if kind == "accelerating":
        x[6:] = (1.0, -2.0, 9.81)
    elif kind == "turning":
        v, turn_rate = 8.0, 0.25
        x[3:6] = (-v, 0.0, 0.0)
        x[6:] = (0.0, -v * turn_rate, 0.0)
    F = np.zeros((9, 9))
    Q = np.zeros((9, 9))
    transition_matrix(model, DT_S, F)
    process_noise(model, DT_S, q, Q)
    c, s = math.cos(turn_rate * DT_S), math.sin(turn_rate * DT_S)
    n = 6 if model == MODEL_CV else 9
    out = np.zeros((STEPS, 9))
    for k in range(STEPS):
        out[k] = x
        x = F @ x
        x[6], x[7] = c * x[6] - s * x[7], s * x[6] + c * x[7]
        x[:n] += rng.multivariate_normal(np.zeros(n), Q[:n, :n])
    return out


def nees_runs(kind: str, cfg: TrackerConfig, *, r_scale: float = 1.0, seed: int = 0,
              truth_cfg: TrackerConfig | None = None) -> np.ndarray:
    """NEES of the (x, y, z, vx, vy, vz) output, (RUNS, STEPS), over Monte Carlo runs.

    The tracker is given R * r_scale while the noise is drawn from R: r_scale > 1
    makes it underconfident, < 1 overconfident. The truth moves with the process
    noise of ``truth_cfg`` (default: the tracker's own). The target's track is
    the one with the most hits (a track born of a rare gate miss is not it).
    """
    rng = np.random.default_rng(seed)
    tracker = Tracker(cfg)
    cands = Candidates()
    nees = np.zeros((RUNS, STEPS))
    for run in range(RUNS):
        tracker.reset()
        R = measurement_cov(rng)
        truth = simulate(kind, rng, truth_cfg or cfg)
        noise = rng.multivariate_normal(np.zeros(6), R, size=STEPS)
        t0 = 100.0 * run
        for k in range(STEPS):
            tracks = tracker.step(t0 + k * DT_S, cands.set([truth[k, :6] + noise[k]],
                                                           [R * r_scale]))
            active = np.flatnonzero(tracks.status != STATUS_FREE)
            i = active[np.argmax(tracks.hits[active])]
            err = truth[k, :6] - np.concatenate([tracks.pos[i], tracks.vel[i]])
            nees[run, k] = err @ np.linalg.solve(tracks.cov[i], err)
    return nees


def fraction_in_band(nees: np.ndarray, dim: int = 6, p: float = 0.95) -> float:
    """Fraction of time steps whose run-averaged NEES lies in its two-sided p band.

    If the filter is consistent, the sum over R runs of a step's NEES is
    chi-square with dim * R degrees of freedom (Bar-Shalom et al. 2001, 5.4.2),
    so the average lies in [chi2_{(1-p)/2}(dim R), chi2_{(1+p)/2}(dim R)] / R
    with probability p at each step.
    """
    runs = nees.shape[0]
    lo = chi2_quantile(0.5 * (1.0 - p), dim * runs) / runs
    hi = chi2_quantile(0.5 * (1.0 + p), dim * runs) / runs
    mean = nees.mean(axis=0)
    return float(np.mean((mean >= lo) & (mean <= hi)))


def consistency(nees: np.ndarray) -> tuple[float, float]:
    """(fraction of settled steps in the 95 % band, peak mean NEES / 6 while switching).

    Why two numbers. A consistent filter keeps each step's run-averaged NEES in
    the band with probability 0.95; neighbouring steps are correlated, so the
    realised fraction scatters (0.93-0.98 over seeds for the straight target),
    hence the 0.90 threshold. During the first 0.2 s of a target that is already
    manoeuvring when first seen, the IMM needs a few frames to move its mode
    probabilities from the prior (0.9 CV) to CA, and the CV-dominated output is
    optimistic: that window is bounded separately instead of being hidden in
    the fraction (measured peak 1.8-2.3 x 6, i.e. the std up to 1.5 x optimistic).
    """
    mean = nees.mean(axis=0)
    return (fraction_in_band(nees[:, SETTLE_STEPS:]),
            float(mean[:SETTLE_STEPS].max()) / 6.0)


@pytest.mark.parametrize("kind", ["straight", "accelerating", "turning"])
def test_nees_is_consistent(warm, kind: str) -> None:
    in_band, switch_peak = consistency(nees_runs(kind, TrackerConfig(), seed=0))
    assert in_band >= NEES_IN_BAND, f"{kind}: only {in_band:.0%} of steps in the 95% band"
    assert switch_peak <= SWITCH_NEES_MAX


@pytest.mark.parametrize(("r_scale", "label"), [(4.0, "underconfident"),
                                                (0.25, "overconfident")])
def test_nees_criterion_flags_a_miscalibrated_filter(warm, r_scale: float, label: str) -> None:
    in_band, switch_peak = consistency(nees_runs("straight", TrackerConfig(),
                                                 r_scale=r_scale, seed=0))
    assert in_band < NEES_IN_BAND, f"an {label} filter passed"
    if r_scale < 1.0:
        assert switch_peak > SWITCH_NEES_MAX


def test_nees_criterion_flags_process_noise_too_small(warm) -> None:
    """The truth moves with q_cv = 0.5; a tracker told q_cv = 0.05 is overconfident."""
    cfg = dataclasses.replace(TrackerConfig(), q_cv=0.05)
    in_band, _ = consistency(nees_runs("straight", cfg, seed=0, truth_cfg=TrackerConfig()))
    assert in_band < NEES_IN_BAND


# ----------------------------------------------------------------- identities
def crossing_runs(runs: int = RUNS, separation_m: float = 1.0, seed: int = 0) -> int:
    """Runs (of ``runs``) in which two crossing targets keep their track ids.

    Targets at 4 m/s on straight paths 10 deg apart in the horizontal plane
    (0.7 m/s apart in velocity), offset by ``separation_m`` vertically, so they
    pass each other at that distance at t = 0.75 s. Measurement std 0.25 m
    (position) and 0.5 m/s (velocity): the separation is 4 position sigmas.
    Ids are read at 0.2 s and must follow the same targets at 1.5 s.
    """
    rng = np.random.default_rng(seed)
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    speed, half_angle = 4.0, math.radians(5.0)
    t = np.arange(STEPS) * DT_S
    kept = 0
    for run in range(runs):
        tracker.reset()
        truths = []
        for sign, z in ((1.0, -1.5), (-1.0, -1.5 - separation_m)):
            v = speed * np.array([math.cos(half_angle), sign * math.sin(half_angle), 0.0])
            p0 = np.array([5.0, 0.0, z]) - v * 0.75
            truths.append(np.hstack([p0 + np.outer(t, v), np.tile(v, (STEPS, 1))]))
        R = np.diag([0.25, 0.25, 0.25, 0.5, 0.5, 0.5]) ** 2
        ids = None
        ok = True
        for k in range(STEPS):
            zs = [truth[k] + rng.multivariate_normal(np.zeros(6), R) for truth in truths]
            tracks = tracker.step(100.0 * run + t[k], cands.set(zs, [R, R]))
            if k == SETTLE_STEPS or k == STEPS - 1:
                active = np.flatnonzero(tracks.status != STATUS_FREE)
                nearest = [tracks.track_id[active[np.argmin(np.linalg.norm(
                    tracks.pos[active] - truth[k, :3], axis=1))]] for truth in truths]
                if ids is None:
                    ids = nearest
                    ok = ids[0] != ids[1]
                else:
                    ok = ok and nearest == ids
        kept += ok
    return kept


def test_crossing_targets_keep_their_identities(warm) -> None:
    assert crossing_runs() >= 0.95 * RUNS


def _single_target(tracker: Tracker, cands: Candidates, frames, *, t0: float = 0.0,
                   present=lambda k: True):
    """Feed a CV target at (5, 0, -1.5) m moving (-3, 1, 0) m/s; returns the last frame time."""
    R = np.diag([0.05, 0.05, 0.05, 0.1, 0.1, 0.1]) ** 2
    rng = np.random.default_rng(3)
    for k in frames:
        t = t0 + k * DT_S
        x = np.array([5.0 - 3.0 * t, 1.0 * t, -1.5, -3.0, 1.0, 0.0])
        z = x + rng.multivariate_normal(np.zeros(6), R)
        if present(k):
            tracker.step(t, cands.set([z], [R]))
        else:
            tracker.coast(t)
    return t0 + frames[-1] * DT_S


@pytest.mark.parametrize(("missed", "kept"), [(4, True), (5, False)])
def test_missed_frames_keep_or_delete_the_track(warm, missed: int, kept: bool) -> None:
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    _single_target(tracker, cands, range(30))
    first_id = int(tracker.tracks.track_id[tracker.tracks.status == STATUS_CONFIRMED][0])
    _single_target(tracker, cands, range(30, 30 + missed), present=lambda k: False)
    tracks = tracker.tracks
    alive = tracks.track_id[tracks.status != STATUS_FREE].tolist()
    assert alive == ([first_id] if kept else [])
    _single_target(tracker, cands, range(30 + missed, 40 + missed))
    ids = tracks.track_id[tracks.status != STATUS_FREE].tolist()
    assert ids == ([first_id] if kept else [first_id + 1])
    assert tracker.counters.tracks_deleted == (0 if kept else 1)


def test_confirmation_after_configured_hits(warm) -> None:
    tracker = Tracker(dataclasses.replace(TrackerConfig(), confirm_hits=3))
    cands = Candidates()
    _single_target(tracker, cands, range(2))
    assert tracker.tracks.status.max() == 1                 # tentative
    _single_target(tracker, cands, range(2, 3))
    assert tracker.tracks.status.max() == STATUS_CONFIRMED
    assert Tracker(TrackerConfig()).cfg.confirm_hits == 1   # the paper: confirmed at once


# ------------------------------------------------------------------ life-cycle
R_TEST = np.diag([0.05, 0.05, 0.05, 0.1, 0.1, 0.1]) ** 2


def test_time_steps_duplicates_out_of_order_and_gaps(warm) -> None:
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    z = np.array([5.0, 0.0, -1.5, -3.0, 0.0, 0.0])
    tracker.step(1.00, cands.set([z], [R_TEST]))
    before = tracker.tracks.pos.copy()
    tracker.step(1.00, cands.set([z + 1.0], [R_TEST]))        # duplicate time
    tracker.step(0.99, cands.set([z + 1.0], [R_TEST]))        # out of order
    tracker.step(math.nan, cands.set([z + 1.0], [R_TEST]))    # not a time
    assert np.array_equal(tracker.tracks.pos, before)
    c = tracker.counters
    assert (c.frames, c.frames_out_of_order, c.frames_bad_time) == (1, 2, 1)
    tracker.step(1.01 + tracker.cfg.max_dt_s, cands.set([z], [R_TEST]))   # a long gap
    assert c.resets == 1 and c.tracks_deleted == 1
    assert tracker.tracks.track_id[tracker.tracks.status != STATUS_FREE].tolist() == [2]


def test_a_lost_frame_is_a_longer_step_not_a_miss(warm) -> None:
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    _single_target(tracker, cands, [k for k in range(40) if k % 3 != 1])   # every 3rd lost
    tracks = tracker.tracks
    i = np.flatnonzero(tracks.status)[0]
    assert tracks.misses[i] == 0 and tracker.counters.tracks_created == 1
    t = 39 * DT_S
    assert tracks.pos[i] == pytest.approx([5.0 - 3.0 * t, t, -1.5], abs=0.1)
    assert tracks.vel[i] == pytest.approx([-3.0, 1.0, 0.0], abs=0.2)
    assert tracks.last_update_s[i] == pytest.approx(t)


@pytest.mark.parametrize("bad", ["nan_meas", "inf_cov", "indefinite_cov", "zero_cov"])
def test_bad_candidates_are_counted_and_dropped(warm, bad: str) -> None:
    tracker = Tracker(TrackerConfig())
    z = np.array([5.0, 0.0, -1.5, -3.0, 0.0, 0.0])
    R = R_TEST.copy()
    if bad == "nan_meas":
        z[3] = math.nan
    elif bad == "inf_cov":
        R[0, 1] = R[1, 0] = math.inf
    elif bad == "indefinite_cov":
        R[2, 2] = -1.0
    else:
        R[:] = 0.0
    good = np.array([8.0, 3.0, -1.5, -3.0, 0.0, 0.0])
    tracks = tracker.step(0.0, Candidates().set([z, good], [R, R_TEST]))
    assert tracker.counters.candidates_rejected == 1
    assert tracker.counters.tracks_created == 1
    assert tracks.pos[tracks.status != STATUS_FREE][0] == pytest.approx(good[:3])


def test_capacity_limits_are_counted(warm) -> None:
    cfg = dataclasses.replace(TrackerConfig(), max_tracks=2)
    tracker = Tracker(cfg, max_candidates=3)
    zs = [np.array([5.0 + 10.0 * i, 0.0, -1.5, 0.0, 0.0, 0.0]) for i in range(4)]
    cands = Candidates().set(zs, [R_TEST] * 4)
    tracker.step(0.0, cands)
    c = tracker.counters
    assert (c.candidates_overflow, c.tracks_created, c.tracks_full) == (1, 2, 1)
    tracker.step(0.01, cands)
    assert c.gated_out == 1           # the third candidate is inside no track's gate


def test_tracks_follow_the_contract(warm) -> None:
    tracker = Tracker.from_config(config_from_mapping({"tracker": {"max_tracks": 4},
                                                       "detection": {"max_candidates": 3}}))
    tracks = tracker.tracks
    T = 4
    assert tracks.status.dtype == np.int8 and tracks.status.shape == (T,)
    assert tracks.track_id.dtype == np.int64
    for name, shape in (("pos", (T, 3)), ("vel", (T, 3)), ("acc", (T, 3)), ("cov", (T, 6, 6)),
                        ("mode_prob", (T, 2)), ("last_update_s", (T,))):
        arr = getattr(tracks, name)
        assert arr.dtype == np.float64 and arr.shape == shape, name
    assert tracks.hits.dtype == np.int32 and tracks.misses.dtype == np.int32
    assert tracks.safe_winner.dtype == np.bool_
    assert tracker.max_candidates == 3
    times = StageTimes()
    _single_target(tracker, Candidates(), range(5))
    tracker.step(0.05, Candidates().set([np.array([4.85, 0.05, -1.5, -3, 1, 0])], [R_TEST]),
                 times)
    assert times.get("tracker") > 0
    free = tracks.status == STATUS_FREE
    assert not tracks.pos[free].any() and not tracks.cov[free].any()


def test_wrong_candidate_arrays_are_named() -> None:
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    cands.meas = cands.meas.astype(np.float32)
    with pytest.raises(TypeError, match="meas must be C-contiguous float64"):
        tracker.step(0.0, cands)


def test_output_is_the_winner_or_the_mixture(warm) -> None:
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    seen = set()
    rng = np.random.default_rng(8)
    for k in range(120):
        t = k * DT_S
        a = 0.0 if k < 60 else 6.0                                  # a manoeuvre at 0.6 s
        x = np.array([5.0 - 3.0 * t, 0.5 * a * max(0.0, t - 0.6) ** 2, -1.5,
                      -3.0, a * max(0.0, t - 0.6), 0.0])
        tracks = tracker.step(t, cands.set([x + rng.multivariate_normal(np.zeros(6), R_TEST)],
                                           [R_TEST]))
        xs, Ps, mu = tracker.model_states
        i = int(np.flatnonzero(tracks.status)[0])
        out = np.concatenate([tracks.pos[i], tracks.vel[i], tracks.acc[i]])
        if tracks.safe_winner[i]:
            w = int(np.argmax(mu[i]))
            assert mu[i, w] >= tracker.cfg.safe_dominance
            assert 0.0 <= tracker.safe_bound[i] <= tracker.cfg.safe_bound_m
            np.testing.assert_allclose(out, xs[i, w], rtol=0, atol=0)
            np.testing.assert_allclose(tracks.cov[i], Ps[i, w, :6, :6], rtol=0, atol=0)
        else:
            mean = mu[i] @ xs[i]
            spread = sum(mu[i, m] * (Ps[i, m, :6, :6] + np.outer(xs[i, m, :6] - mean[:6],
                                                                   xs[i, m, :6] - mean[:6]))
                         for m in range(2))
            np.testing.assert_allclose(out, mean, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(tracks.cov[i], spread, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(tracks.mode_prob[i], mu[i])
        seen.add(bool(tracks.safe_winner[i]))
    assert seen == {True, False}
    assert tracks.mode_prob[i, 1] > 0.5        # the manoeuvre went to CA


def test_warm_up_leaves_the_tracker_untouched() -> None:
    tracker = Tracker(TrackerConfig())
    tracker.warm_up()
    assert not tracker.tracks.status.any()
    assert all(v == 0 for v in tracker.counters.as_dict().values())
    assert set(tracker.counters.as_dict()) == set(COUNTER_NAMES)


def test_from_config_uses_detection_capacity() -> None:
    cfg = Config()
    tracker = Tracker.from_config(cfg)
    assert tracker.tracks.capacity == cfg.tracker.max_tracks
    assert tracker.max_candidates == cfg.detection.max_candidates


# -------------------------------------------------------------------- numerics
def test_a_track_that_would_overflow_is_dropped_and_counted(warm) -> None:
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    z = np.full(6, 1.7e308)          # finite, but half a second of prediction is not
    tracker.step(0.0, cands.set([z], [R_TEST]))
    tracker.step(0.5, cands.set([], []))
    tracks = tracker.tracks
    for name in ("pos", "vel", "acc", "cov", "mode_prob", "last_update_s"):
        assert np.isfinite(getattr(tracks, name)).all(), name
    assert tracker.counters.tracks_dropped_numeric == 1
    assert not tracks.status.any()


finite_or_not = st.one_of(st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([1e300, -1e300, 1e-300, 0.0]))


@st.composite
def frames(draw):
    """A frame: a time step (possibly <= 0 or non-finite) and a few candidates of any quality."""
    dt = draw(st.one_of(st.floats(0.001, 0.05), st.sampled_from([0.0, -0.01, math.nan, 1.0])))
    n = draw(st.integers(0, 4))
    zs, Rs = [], []
    for _ in range(n):
        z = np.array([draw(st.floats(-20, 20)) for _ in range(3)] +
                     [draw(st.floats(-15, 15)) for _ in range(3)])
        if draw(st.booleans()):
            z[draw(st.integers(0, 5))] = draw(finite_or_not)
        scale = 10.0 ** draw(st.integers(-8, 8))
        R = np.eye(6) * scale
        if draw(st.booleans()):
            i, j = draw(st.integers(0, 5)), draw(st.integers(0, 5))
            R[i, j] = draw(finite_or_not)
        zs.append(z)
        Rs.append(R)
    return dt, zs, Rs


def _check_tracks(tracker: Tracker, last_ids: set[int]) -> set[int]:
    tracks = tracker.tracks
    for name in ("pos", "vel", "acc", "cov", "mode_prob", "last_update_s"):
        assert np.isfinite(getattr(tracks, name)).all(), name
    active = np.flatnonzero(tracks.status != STATUS_FREE)
    assert set(tracks.status.tolist()) <= {0, 1, 2}
    ids = tracks.track_id[active].tolist()
    assert len(set(ids)) == len(ids)
    for i in active:
        cov = tracks.cov[i]
        assert np.array_equal(cov, cov.T)
        assert np.linalg.eigvalsh(cov).min() > -1e-9 * max(1.0, np.abs(cov).max())
        assert tracks.mode_prob[i].sum() == pytest.approx(1.0)
    new = set(ids) - last_ids
    assert all(i > max(last_ids, default=0) for i in new)   # ids increase, never reused
    return last_ids | set(ids)


def _fuzz(frame_list) -> None:
    tracker = Tracker(dataclasses.replace(TrackerConfig(), max_tracks=3), max_candidates=3)
    cands = Candidates()
    t = 0.0
    seen: set[int] = set()
    for dt, zs, Rs in frame_list:
        t = t + dt if math.isfinite(dt) else math.nan
        tracker.step(t, cands.set(zs, Rs))
        if not math.isfinite(t):
            t = 0.0 if not seen else float(np.nanmax(tracker.tracks.last_update_s))
        seen = _check_tracks(tracker, seen)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), min_size=1, max_size=25))
def test_no_nan_ever_leaves_the_tracker(frame_list) -> None:
    _fuzz(frame_list)


@pytest.mark.soak
@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), min_size=1, max_size=200))
def test_no_nan_ever_leaves_the_tracker_soak(frame_list) -> None:
    _fuzz(frame_list)


def test_a_model_beyond_its_gate_keeps_its_prediction(warm) -> None:
    """The per-model gate: CA, pushed far off, coasts; CV (the most probable) updates."""
    from doa_daemon.pipeline.imm import mix
    from doa_daemon.pipeline.kalman import predict

    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    _single_target(tracker, cands, range(20))
    xs, Ps, mu = tracker.model_states
    i = int(np.flatnonzero(tracker.tracks.status)[0])
    xs[i, MODEL_CA, 3] += 1.5                  # CA's vx off by 1.5 m/s: NIS >> 22.5
    mu[i] = (0.5, 0.5)                         # so that mixing hardly pulls CA back
    expected_x = np.zeros((2, 9))
    expected_P = np.zeros((2, 9, 9))
    mix(xs[i], Ps[i], mu[i], np.array(tracker.cfg.transition), np.array([6, 9]), np.zeros(2),
        expected_x, expected_P)
    t = 20 * DT_S
    predict(MODEL_CA, expected_x[MODEL_CA], expected_P[MODEL_CA], DT_S, tracker.cfg.q_ca)
    z = np.array([5.0 - 3.0 * t, t, -1.5, -3.0, 1.0, 0.0])
    tracker.step(t, cands.set([z], [R_TEST]))
    np.testing.assert_allclose(xs[i, MODEL_CA], expected_x[MODEL_CA], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Ps[i, MODEL_CA], expected_P[MODEL_CA], rtol=1e-12, atol=1e-15)
    assert mu[i, MODEL_CA] < 1e-6               # its likelihood still counted
    assert xs[i, MODEL_CV, 0] == pytest.approx(z[0], abs=0.05)


def test_a_frame_allocates_nothing_beyond_numbas_argument_wrappers(warm) -> None:
    """NRT allocation counts of 100 busy frames equal those of 100 calls of an empty kernel
    with the same arguments (the dispatcher wraps each array argument in a MemInfo)."""
    import numba
    from numba.core.runtime import _nrt_python, rtsys

    @numba.njit
    def empty_kernel(t_s, meas, cov, n, st):
        return n

    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    zs = [np.array([5.0 + 3.0 * i, 0.0, -1.5, -3.0, 0.0, 0.0]) for i in range(5)]
    cands.set(zs, [R_TEST] * 5)
    tracker.step(0.0, cands)
    empty_kernel(0.0, cands.meas, cands.cov, 5, tracker._state)
    was_enabled = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        before = rtsys.get_allocation_stats().alloc
        for k in range(1, 101):
            cands.meas[:5, 0] -= 0.03
            tracker.step(k * DT_S, cands)
        busy = rtsys.get_allocation_stats().alloc - before
        before = rtsys.get_allocation_stats().alloc
        for k in range(100):
            empty_kernel(k * DT_S, cands.meas, cands.cov, 5, tracker._state)
        baseline = rtsys.get_allocation_stats().alloc - before
    finally:
        if not was_enabled:
            _nrt_python.memsys_disable_stats()
    assert int((tracker.tracks.status != STATUS_FREE).sum()) == 5
    assert busy == baseline, f"{busy} NRT allocations in 100 frames, {baseline} for the arguments"
