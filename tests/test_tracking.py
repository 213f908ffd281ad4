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
