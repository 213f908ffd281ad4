"""The SAFE-IMM + GNN tracker end to end: consistency, identities, life-cycle, numerics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config, DetectionConfig, TrackerConfig, config_from_mapping
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.tracking.kalman import MODEL_CA, MODEL_CV, process_noise, transition_matrix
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
NEES_MEAN_BAND = (0.85, 1.15)  # mean NEES / dof over the settled steps of all runs
NEES_ABOVE_MAX = 0.10  # most settled steps whose run-averaged NEES is above the 95 % band
SWITCH_NEES_MAX = 2.5  # bound on the mean NEES / 6 during the switching window


class Candidates:
    """The minimal Candidates the tracker reads: (position, velocity) measurements only."""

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


class RadarCandidates(Candidates):
    """Detection's whole contract: radial-only candidates with their Doppler, boxes and
    the radar's origin, made as the radar and the detector make them: range, azimuth
    and elevation errors (the angles' std ``angle_std_rad`` times sqrt(noise_scale)),
    the detector's converted position and covariance at the *measured* angles
    (:func:`~doa_daemon.pipeline.detection.converted_position`, told ``angle_std_rad``),
    the Doppler of the true line of sight, and the velocity prior v_r u with
    ``cross_prior_mps`` across it. The radar looks north: its (x, y, z) = NED (E, N, -D).
    """

    ROT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # NED from radar

    def __init__(self, capacity: int = 8) -> None:
        super().__init__(capacity)
        self.full_velocity = np.zeros(capacity, dtype=np.bool_)
        self.radial_velocity_mps = np.zeros(capacity)
        self.radial_velocity_var_mps2 = np.zeros(capacity)
        self.box_min = np.zeros((capacity, 3))
        self.box_max = np.zeros((capacity, 3))
        self.radar_origin_ned_m = np.zeros(3)
        self._z = np.zeros(3)
        self._p = np.zeros((3, 3))

    def radial(self, truths, rng: np.random.Generator, *, angle_std_rad: float = 0.05,
               range_std_m: float = 0.066, vr_std_mps: float = 0.085,
               cross_prior_mps: float = 10.0, noise_scale: float = 1.0,
               origin=(0.0, 0.0, 0.0)) -> RadarCandidates:
        """One candidate per true state (6,)."""
        from doa_daemon.pipeline.detection import converted_position

        self.radar_origin_ned_m[:] = origin
        self.count = len(truths)
        rot = self.ROT
        angle_noise = angle_std_rad * math.sqrt(noise_scale)
        for i, x in enumerate(truths):
            d = x[:3] - self.radar_origin_ned_m
            u = d / np.linalg.norm(d)
            xr, yr, zr = rot.T @ d
            r = math.sqrt(xr * xr + yr * yr + zr * zr)
            az = math.atan2(xr, yr) + rng.normal(0.0, angle_noise)
            el = math.asin(zr / r) + rng.normal(0.0, angle_noise)
            r += rng.normal(0.0, range_std_m)
            pm = (r * math.cos(el) * math.sin(az), r * math.cos(el) * math.cos(az),
                  r * math.sin(el))
            converted_position(*pm, range_std_m, angle_std_rad, self._z, self._p)
            p = self.radar_origin_ned_m + rot @ self._z
            vr = u @ x[3:6] + rng.normal(0.0, vr_std_mps)
            u_m = (p - self.radar_origin_ned_m) / np.linalg.norm(p - self.radar_origin_ned_m)
            self.meas[i, :3] = p
            self.meas[i, 3:] = vr * u_m
            self.cov[i] = 0.0
            self.cov[i, :3, :3] = rot @ self._p @ rot.T
            self.cov[i, 3:, 3:] = (vr_std_mps**2 * np.outer(u_m, u_m)
                                   + cross_prior_mps**2 * (np.eye(3) - np.outer(u_m, u_m)))
            self.full_velocity[i] = False
            self.radial_velocity_mps[i] = vr
            self.radial_velocity_var_mps2[i] = vr_std_mps**2
            self.box_min[i] = p
            self.box_max[i] = p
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


def target_nees(tracks, truth: np.ndarray) -> float:
    """NEES of the target's track (the one with the most hits: a track born of a rare gate
    miss is not it) against the true (x, y, z, vx, vy, vz)."""
    active = np.flatnonzero(tracks.status != STATUS_FREE)
    i = active[np.argmax(tracks.hits[active])]
    err = truth[:6] - np.concatenate([tracks.pos[i], tracks.vel[i]])
    return float(err @ np.linalg.solve(tracks.cov[i], err))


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
            nees[run, k] = target_nees(tracks, truth[k])
    return nees


def band(dim: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """The two-sided p band of a step's NEES averaged over ``runs`` runs.

    If the filter is consistent, the sum over R runs of a step's NEES is
    chi-square with dim * R degrees of freedom (Bar-Shalom et al. 2001, 5.4.2),
    so the average lies in [chi2_{(1-p)/2}(dim R), chi2_{(1+p)/2}(dim R)] / R
    with probability p at each step.
    """
    return (chi2_quantile(0.5 * (1.0 - p), dim * runs) / runs,
            chi2_quantile(0.5 * (1.0 + p), dim * runs) / runs)


def consistency(nees: np.ndarray, dim: int = 6) -> tuple[float, float, float]:
    """(mean NEES / dim over the settled steps, fraction of settled steps above the 95 %
    band, peak mean NEES / dim while switching).

    Why three numbers. The mean over runs and settled steps is what consistency
    asks for (1 at a consistent filter); an IMM for a straight target is a little
    underconfident (its CA model keeps some mass and variance: 0.90-1.01 over
    seeds), so the mean is held to 0.85-1.15, which flags R x 4 (0.38), R / 4 (5.7)
    and q / 10 (1.44). Overconfidence is the unsafe side and is checked step by step
    as well: at a consistent filter 2.5 % of the steps lie above the band;
    neighbouring steps are correlated, so up to 10 % are allowed. During the first
    0.2 s of a target already manoeuvring when first seen, the IMM needs a few
    frames to move its mode probabilities from the prior (0.9 CV) to CA, and the
    CV-dominated output is optimistic: that window is bounded separately instead of
    being hidden in the mean (measured peak 1.5-2.0 x dim).
    """
    settled = nees[:, SETTLE_STEPS:]
    _, hi = band(dim, nees.shape[0])
    mean = settled.mean(axis=0)
    return (float(settled.mean()) / dim, float(np.mean(mean > hi)),
            float(nees[:, :SETTLE_STEPS].mean(axis=0).max()) / dim)


def assert_consistent(nees: np.ndarray, label: str, dim: int = 6) -> None:
    mean, above, switch_peak = consistency(nees, dim)
    assert NEES_MEAN_BAND[0] <= mean <= NEES_MEAN_BAND[1], f"{label}: mean NEES/dof {mean:.2f}"
    assert above <= NEES_ABOVE_MAX, f"{label}: {above:.0%} of steps above the 95 % band"
    assert switch_peak <= SWITCH_NEES_MAX, f"{label}: switching peak {switch_peak:.2f}"


def is_consistent(nees: np.ndarray, dim: int = 6) -> bool:
    try:
        assert_consistent(nees, "", dim)
    except AssertionError:
        return False
    return True


@pytest.mark.parametrize("kind", ["straight", "accelerating", "turning"])
def test_nees_is_consistent(warm, kind: str) -> None:
    assert_consistent(nees_runs(kind, TrackerConfig(), seed=0), kind)


@pytest.mark.parametrize(("r_scale", "label"), [(4.0, "underconfident"),
                                                (0.25, "overconfident")])
def test_nees_criterion_flags_a_miscalibrated_filter(warm, r_scale: float, label: str) -> None:
    nees = nees_runs("straight", TrackerConfig(), r_scale=r_scale, seed=0)
    assert not is_consistent(nees), f"an {label} filter passed"
    mean, above, switch_peak = consistency(nees)
    if r_scale < 1.0:
        assert above > NEES_ABOVE_MAX and switch_peak > SWITCH_NEES_MAX
    else:
        assert mean < NEES_MEAN_BAND[0]


def test_nees_criterion_flags_process_noise_too_small(warm) -> None:
    """The truth moves with q_cv = 0.5; a tracker told q_cv = 0.05 is overconfident."""
    cfg = dataclasses.replace(TrackerConfig(), q_cv=0.05)
    nees = nees_runs("straight", cfg, seed=0, truth_cfg=TrackerConfig())
    assert not is_consistent(nees)
    assert consistency(nees)[1] > NEES_ABOVE_MAX


# ------------------------------------------------------------------------- Doppler
def doppler_nees_runs(cfg: TrackerConfig, *, seed: int = 0, runs: int = RUNS,
                      vr_scale: float = 1.0, noise_scale: float = 1.0,
                      scales: np.ndarray | None = None) -> np.ndarray:
    """NEES of the output against the straight target of :func:`simulate`, measured as
    radial-only candidates from a radar at the origin (RadarCandidates). The tracker
    is told the Doppler variance times ``vr_scale``; with ``scales``, each run starts
    from these position noise scales (what a flight would have measured so far)."""
    rng = np.random.default_rng(seed)
    tracker = Tracker(cfg)
    cands = RadarCandidates()
    nees = np.zeros((runs, STEPS))
    for run in range(runs):
        tracker.reset()
        if scales is not None:
            tracker._noise[:4] = scales[:4]     # the estimate, as if just learnt
            tracker._noise[4] = math.nan
        truth = simulate("straight", rng, cfg)
        for k in range(STEPS):
            cands.radial([truth[k, :6]], rng, noise_scale=noise_scale)
            cands.radial_velocity_var_mps2[0] *= vr_scale
            tracks = tracker.step(100.0 * run + k * DT_S, cands)
            nees[run, k] = target_nees(tracks, truth[k])
    return nees


def test_doppler_update_is_consistent(warm) -> None:
    """The (position, radial velocity) EKF with the second-order remainder: consistent
    once settled, and never optimistic before (a first-order EKF trusts the 0.085 m/s
    Doppler while a new track's 5 m/s cross-range prior makes u . v uncertain by
    metres per second)."""
    cfg = TrackerConfig()
    nees = doppler_nees_runs(cfg, seed=1)
    assert_consistent(nees, "Doppler")
    assert tracker_counters_after(cfg)["doppler_updates"] > 0


def tracker_counters_after(cfg: TrackerConfig) -> dict[str, int]:
    tracker = Tracker(cfg)
    cands = RadarCandidates()
    rng = np.random.default_rng(0)
    truth = simulate("straight", rng, cfg)
    for k in range(10):
        tracker.step(k * DT_S, cands.radial([truth[k, :6]], rng))
    return tracker.counters.as_dict()


@pytest.mark.parametrize("vr_scale", [0.1, 10.0])
def test_doppler_nees_flags_a_miscalibrated_doppler(warm, vr_scale: float) -> None:
    nees = doppler_nees_runs(TrackerConfig(), seed=1, runs=50, vr_scale=vr_scale)
    assert not is_consistent(nees), f"Doppler variance x {vr_scale} passed"


def _pass_by_miss_errors(doppler: bool, *, miss_m: float, speed_mps: float,
                         angle_std_rad: float, after_s: float,
                         throws: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Miss-vector errors (m) and their NEES (2 dof) ``after_s`` after the first candidate
    of a tennis ball passing ``miss_m`` from a hovering vehicle, thrown from 5 m, through
    the radar model and the real detector. The tracker gets the detector's candidates
    whole, or only their (meas, cov): the 6-D measurement that puts the radial
    velocity along the centroid's line of sight."""
    from doa_daemon.pipeline.detection import Detector
    from doa_daemon.sim.radar import RadarModel, SimObject
    from doa_daemon.sim.throw import throw_at

    cfg = config_from_mapping({"detection": {"angle_std_rad": angle_std_rad}})
    errors, nees = [], []
    q = np.array([1.0, 0.0, 0.0, 0.0])
    ego = np.array([0.0, 0.0, -1.5])
    for seed in range(throws):
        rng = np.random.default_rng(seed)
        radar = RadarModel(cfg.mounting, seed=seed)
        det = Detector.from_config(cfg)
        tracker = Tracker.from_config(cfg)
        az = rng.uniform(-0.2, 0.2)
        start = ego + 5.0 * np.array([math.cos(az), math.sin(az), 0.0])
        throw = throw_at(ego, start, speed_mps, miss_m=miss_m,
                         miss_angle_rad=rng.uniform(0, 2 * math.pi))
        plain = Candidates(cfg.detection.max_candidates)
        first = None
        for k in range(150):
            t = k * DT_S
            ball = SimObject(throw.position(t), throw.velocity(t), 0.05, 0.001)
            pts, snr, _ = radar.observe([ball], ego, np.zeros(3), q)
            det.run(pts, snr, ego, np.zeros(3), q, t, StageTimes())
            c = det.candidates
            if doppler:
                tracks = tracker.step(t, c)
            else:
                plain.meas[:], plain.cov[:], plain.count = c.meas, c.cov, c.count
                tracks = tracker.step(t, plain)
            if first is None and c.count:
                first = t
            if first is not None and t >= first + after_s - 1e-9:
                active = np.flatnonzero(tracks.status == STATUS_CONFIRMED)
                if not active.size:      # deleted in a run of frames without a cluster
                    break
                i = active[np.argmax(tracks.hits[active])]
                r_est, v_est = ego - tracks.pos[i], -tracks.vel[i]
                r_true, v_true = ego - throw.position(t), -throw.velocity(t)
                t_est = max(0.0, -(r_est @ v_est) / (v_est @ v_est))
                m_est = r_est + v_est * t_est
                m_true = r_true + v_true * max(0.0, -(r_true @ v_true) / (v_true @ v_true))
                e = m_est - m_true
                cov = tracks.cov[i]
                s_t = (cov[:3, :3] + t_est * (cov[:3, 3:] + cov[3:, :3])
                       + t_est**2 * cov[3:, 3:])
                n = v_est / np.linalg.norm(v_est)
                a = np.cross(n, [0.0, 0.0, 1.0])
                a /= np.linalg.norm(a)
                basis = np.stack([a, np.cross(n, a)])
                e2 = basis @ e
                errors.append(np.linalg.norm(e))
                nees.append(e2 @ np.linalg.solve(basis @ s_t @ basis.T, e2))
                break
    return np.array(errors), np.array(nees)


def test_doppler_sharpens_the_miss_distance_of_a_fast_pass_by(warm) -> None:
    """The range-rate curvature r'' = v_perp^2 / r reaches the state: a ball passing 3 m
    away at 8.4 m/s, 0.2 s after its first candidate, at the default angle std
    (measured medians 0.12 m with the Doppler, 0.16 m without; at 0.1 s 0.46 / 0.71 m)."""
    kw = dict(miss_m=3.0, speed_mps=8.4, angle_std_rad=DetectionConfig().angle_std_rad,
              after_s=0.2, throws=16)
    with_doppler, nees = _pass_by_miss_errors(True, **kw)
    without, _ = _pass_by_miss_errors(False, **kw)
    # a few balls give no cluster for the 5 frames around 0.2 s (1-point frames at 4-5 m)
    assert len(with_doppler) >= 10 and len(without) >= 10
    assert np.median(with_doppler) < 0.85 * np.median(without)
    assert np.mean(nees) < 2.0 * 1.5          # NEES_2 of a consistent estimate: 2


def test_doppler_keeps_a_pass_by_a_pass_by_under_a_pessimistic_angle_std(warm) -> None:
    """With the angle std of the previous default (0.26 rad, six times the radar model's),
    the position track hardly tells where the ball goes, and the radial velocity put
    along the centroid's line of sight makes a 2 m pass-by look head-on (median error
    0.95 m at 0.3 s); along the track's own line of sight the Doppler recovers it
    (0.27 m)."""
    kw = dict(miss_m=2.0, speed_mps=5.0, angle_std_rad=0.26, after_s=0.3)
    with_doppler, nees = _pass_by_miss_errors(True, **kw)
    without, _ = _pass_by_miss_errors(False, **kw)
    assert np.median(with_doppler) < 0.5 * np.median(without)
    assert np.mean(nees) < 2.0 * 1.5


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


@pytest.mark.parametrize(("missed", "reidentify_s", "kept", "same_id"),
                         [(4, 0.0, True, True), (5, 0.0, False, False),
                          (5, 0.5, False, True), (30, 0.5, False, True),
                          (60, 0.5, False, False)])
def test_missed_frames_keep_delete_or_reidentify_the_track(warm, missed: int,
                                                           reidentify_s: float, kept: bool,
                                                           same_id: bool) -> None:
    """delete_misses (5) misses delete a track; a candidate in the gate of its prediction
    within reidentify_s of its last update continues it with its id, a later one starts
    a new track."""
    tracker = Tracker(dataclasses.replace(TrackerConfig(), reidentify_s=reidentify_s))
    cands = Candidates()
    _single_target(tracker, cands, range(30))
    first_id = int(tracker.tracks.track_id[tracker.tracks.status == STATUS_CONFIRMED][0])
    _single_target(tracker, cands, range(30, 30 + missed), present=lambda k: False)
    tracks = tracker.tracks
    alive = tracks.track_id[tracks.status != STATUS_FREE].tolist()
    assert alive == ([first_id] if kept else [])
    _single_target(tracker, cands, range(30 + missed, 40 + missed))
    ids = tracks.track_id[tracks.status != STATUS_FREE].tolist()
    assert ids == ([first_id] if same_id else [first_id + 1])
    assert tracker.counters.tracks_deleted == (0 if kept else 1)
    assert tracker.counters.tracks_reidentified == (1 if same_id and not kept else 0)
    assert tracker.counters.tracks_created == (1 if same_id else 2)


def test_confirmation_after_configured_hits(warm) -> None:
    tracker = Tracker(dataclasses.replace(TrackerConfig(), confirm_hits=3))
    cands = Candidates()
    _single_target(tracker, cands, range(2))
    assert tracker.tracks.status.max() == 1                 # tentative
    _single_target(tracker, cands, range(2, 3))
    assert tracker.tracks.status.max() == STATUS_CONFIRMED
    assert Tracker(TrackerConfig()).cfg.confirm_hits == 1   # the paper: confirmed at once


def test_one_target_gives_one_track(warm) -> None:
    """The previous tracker started a short-lived duplicate in 14-18 % of these 1.5 s runs
    (a 0.999 gate misses one frame in a thousand, and confirm-after-1 confirmed the new
    track at once). The exclusion gate takes such a candidate for its track's object."""
    rng = np.random.default_rng(0)
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    duplicated = 0
    for run in range(RUNS):
        tracker.reset()
        created = tracker.counters.tracks_created
        R = measurement_cov(rng)
        truth = simulate("turning", rng, TrackerConfig())
        noise = rng.multivariate_normal(np.zeros(6), R, size=STEPS)
        for k in range(STEPS):
            tracker.step(100.0 * run + k * DT_S, cands.set([truth[k, :6] + noise[k]], [R]))
        duplicated += tracker.counters.tracks_created - created > 1
    assert duplicated <= 0.01 * RUNS
    assert tracker.counters.initiations_excluded > 0      # the gate misses happened


def test_a_ball_split_into_two_clusters_keeps_one_track(warm) -> None:
    """Angle noise can cut a small ball's few points into two clusters; the second, inside
    the association gate of the track that took the first (or that the first started,
    in the frame the ball is first seen), starts no track."""
    rng = np.random.default_rng(2)
    tracker = Tracker(TrackerConfig())
    cands = RadarCandidates()
    x = np.array([6.0, 1.0, -1.5, -4.0, 0.0, 0.0])
    for k in range(100):
        t = k * DT_S
        truth = x.copy()
        truth[:3] += t * x[3:]
        twins = [truth, truth] if k % 3 == 0 else [truth]     # the first frame too
        tracker.step(t, cands.radial(twins, rng))
    assert tracker.counters.tracks_created == 1
    assert tracker.counters.initiations_excluded >= 30


def test_two_balls_merged_into_one_cluster_keep_their_two_tracks(warm) -> None:
    """Two balls aimed at the vehicle converge; within DBSCAN's eps they give one cluster
    between their tracks. Each track takes it as an unresolved measurement (the ball is
    somewhere in its box) and no third track starts."""
    rng = np.random.default_rng(4)
    tracker = Tracker(TrackerConfig())
    cands = RadarCandidates()
    target = np.array([0.5, 0.0, -1.5])
    starts = [target + 5.0 * np.array([math.cos(a), math.sin(a), 0.0]) for a in (-0.45, 0.45)]
    vels = [(target - s) / 1.0 for s in starts]              # both arrive at t = 1 s
    ids = None
    merged_frames = 0
    for k in range(100):
        t = k * DT_S
        balls = [np.concatenate([s + v * t, v]) for s, v in zip(starts, vels)]
        if np.linalg.norm(balls[0][:3] - balls[1][:3]) < 0.5:
            merged_frames += 1
            cands.radial([0.5 * (balls[0] + balls[1])], rng)
            cands.box_min[0] = np.minimum(balls[0][:3], balls[1][:3]) - 0.05
            cands.box_max[0] = np.maximum(balls[0][:3], balls[1][:3]) + 0.05
        else:
            cands.radial(balls, rng)
        tracks = tracker.step(t, cands)
        if k == 40:
            ids = sorted(tracks.track_id[tracks.status == STATUS_CONFIRMED].tolist())
    assert merged_frames >= 8 and len(ids) == 2
    assert sorted(tracks.track_id[tracks.status == STATUS_CONFIRMED].tolist()) == ids
    assert tracker.counters.tracks_created == 2
    assert tracker.counters.unresolved_updates >= merged_frames


def test_a_new_object_is_not_taken_for_a_lost_track(warm) -> None:
    """Re-identification is gated: a candidate far from a deleted track's prediction
    starts a track of its own."""
    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    _single_target(tracker, cands, range(30))
    _single_target(tracker, cands, range(30, 40), present=lambda k: False)
    z = np.array([2.0, -3.0, -1.0, 0.0, 3.0, 0.0])
    tracker.step(40 * DT_S, cands.set([z], [R_TEST]))
    assert tracker.counters.tracks_reidentified == 0
    assert tracker.tracks.track_id[tracker.tracks.status != STATUS_FREE].tolist() == [2]


def _learn(noise_scale: float, targets: int = 12) -> Tracker:
    """A tracker after ``targets`` targets of 1.5 s, one after the other, whose
    candidates' angle variance is noise_scale times the stated one."""
    rng = np.random.default_rng(6)
    cfg = TrackerConfig()
    tracker = Tracker(cfg)
    cands = RadarCandidates()
    for run in range(targets):
        tracker.reset()                   # forgets the tracks, keeps the noise scales
        truth = simulate("straight", rng, cfg)
        for k in range(STEPS):            # one target after the other, 1 s apart
            tracker.step((STEPS * DT_S + 1.0) * run + k * DT_S,
                         cands.radial([truth[k, :6]], rng, noise_scale=noise_scale))
    return tracker


def test_the_noise_scales_are_forgotten_after_a_quiet_spell(warm) -> None:
    """Learnt from a radar twice as noisy as configured, the scales are above 1; after
    ``noise_memory_s`` without a track they are exactly 1 again (a fresh tracker's), so
    an episode cannot widen a later ball's covariance; within the memory they stay."""
    tracker = _learn(4.0)
    t_end = float(tracker._noise[4])
    assert tracker.cross_range_noise_scale > 2.0 and tracker.along_range_noise_scale > 1.2
    memory = tracker.cfg.noise_memory_s
    empty = Candidates().set([], [])
    tracker.step(t_end + 0.9 * memory, empty)
    assert tracker.cross_range_noise_scale > 2.0
    tracker.step(t_end + 1.1 * memory, empty)
    assert tracker.cross_range_noise_scale == 1.0 and tracker.along_range_noise_scale == 1.0
    fresh = Tracker(tracker.cfg)
    assert np.array_equal(tracker._noise, fresh._noise, equal_nan=True)


@pytest.mark.parametrize(("noise_scale", "cross", "along"),
                         [(1.0, (1.0, 1.2), (1.0, 1.2)), (4.0, (3.0, 5.5), (1.5, 4.0))])
def test_the_position_noise_scales_follow_the_radar(warm, noise_scale: float, cross,
                                                    along) -> None:
    """The radar twice as noisy in angle as configured (noise_scale 4): the tracker finds
    the factor across the line of sight, and a smaller one along it (the detector's
    converted measurement has an angle term along the range); a radar as configured
    leaves R alone (the scales never go below 1)."""
    tracker = _learn(noise_scale)
    assert cross[0] <= tracker.cross_range_noise_scale <= cross[1]
    assert along[0] <= tracker.along_range_noise_scale <= along[1]


def test_a_radar_noisier_than_configured_is_less_trusted_once_measured(warm) -> None:
    """The same 2x noisier radar: told nothing the tracker is optimistic (mean NEES / dof
    3.4); with the scales learnt from earlier targets, as in a flight, it is 1.5. What is
    left is a bias: the detector's debiasing factor 1 / lambda^2 of the converted
    position uses the configured angle std, so the range errs by r (sigma_true^2 -
    sigma^2) (4.5 cm at 6 m), which no variance scale removes."""
    learnt = _learn(4.0)
    naive = doppler_nees_runs(dataclasses.replace(TrackerConfig(), cross_range_noise_window=0),
                              seed=3, runs=30, noise_scale=4.0)
    warmed = doppler_nees_runs(TrackerConfig(), seed=3, runs=30, noise_scale=4.0,
                               scales=learnt._noise.copy())
    assert consistency(naive)[0] > 2.5
    assert consistency(warmed)[0] < 0.6 * consistency(naive)[0]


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
    from doa_daemon.pipeline.tracking.imm import mix
    from doa_daemon.pipeline.tracking.kalman import predict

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


def nrt_allocations(fn) -> int:
    """Numba runtime allocations made while ``fn()`` runs."""
    from numba.core.runtime import _nrt_python, rtsys

    was_enabled = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        before = rtsys.get_allocation_stats().alloc
        fn()
        return rtsys.get_allocation_stats().alloc - before
    finally:
        if not was_enabled:
            _nrt_python.memsys_disable_stats()


def test_a_frame_allocates_nothing_beyond_numbas_argument_wrappers(warm) -> None:
    """NRT allocation counts of 100 busy frames equal those of 100 calls of an empty kernel
    with the same arguments (the dispatcher wraps each array argument in a MemInfo)."""
    import numba

    @numba.njit
    def empty_kernel(t_s, meas, cov, full, vr, vr_var, origin, box_min, box_max, doppler, n,
                     st):
        return n

    tracker = Tracker(TrackerConfig())
    cands = Candidates()
    zs = [np.array([5.0 + 3.0 * i, 0.0, -1.5, -3.0, 0.0, 0.0]) for i in range(5)]
    cands.set(zs, [R_TEST] * 5)
    tracker.step(0.0, cands)
    args = (cands.meas, cands.cov, tracker._no_full, tracker._no_vr, tracker._no_vr,
            tracker._no_origin, tracker._no_box, tracker._no_box, False)
    empty_kernel(0.0, *args, 5, tracker._state)

    def busy_frames() -> None:
        for k in range(1, 101):
            cands.meas[:5, 0] -= 0.03
            tracker.step(k * DT_S, cands)

    def empty_calls() -> None:
        for k in range(100):
            empty_kernel(k * DT_S, *args, 5, tracker._state)

    busy, baseline = nrt_allocations(busy_frames), nrt_allocations(empty_calls)
    assert int((tracker.tracks.status != STATUS_FREE).sum()) == 5
    assert busy == baseline, f"{busy} NRT allocations in 100 frames, {baseline} for the arguments"


def test_a_frame_with_the_doppler_allocates_nothing_beyond_numbas_argument_wrappers(warm) -> None:
    """The same with the detector's whole contract, through every seam: Doppler updates,
    a split cluster, a merged one, a deletion and a re-identification, the noise scales."""
    import numba

    @numba.njit
    def empty_kernel(t_s, meas, cov, full, vr, vr_var, origin, box_min, box_max, doppler, n,
                     st):
        return n

    rng = np.random.default_rng(1)
    tracker = Tracker(TrackerConfig())
    cands = RadarCandidates(8)
    starts = [np.array([5.0 + 3.0 * i, -4.0 + 2.0 * i, -1.5]) for i in range(4)]
    vel = np.array([-3.0, 0.5, 0.0])

    def frame(k: int) -> RadarCandidates:
        t = k * DT_S
        balls = [np.concatenate([s + vel * t, vel]) for s in starts]
        if 30 <= k % 60 < 37:          # the first ball unseen for 7 frames: deleted, then back
            balls = balls[1:]
        merged = k % 7 == 0            # the last two balls in one cluster between them
        if merged:
            pair = balls[-2:]
            balls = balls[:-2] + [0.5 * (pair[0] + pair[1])]
        if k % 5 == 0:                 # a split cluster
            balls = balls + [balls[0]]
        cands.radial(balls, rng)
        if merged:
            j = len(balls) - 1 - (k % 5 == 0)
            cands.box_min[j] = np.minimum(pair[0][:3], pair[1][:3])
            cands.box_max[j] = np.maximum(pair[0][:3], pair[1][:3])
        return cands

    for k in range(20):
        tracker.step(k * DT_S, frame(k))
    args = (cands.meas, cands.cov, cands.full_velocity, cands.radial_velocity_mps,
            cands.radial_velocity_var_mps2, cands.radar_origin_ned_m, cands.box_min,
            cands.box_max, True)
    empty_kernel(0.0, *args, 4, tracker._state)
    saved = []                       # the frames drawn before counting (rng allocates)
    for k in range(20, 120):
        c = frame(k)
        saved.append((c.meas.copy(), c.cov.copy(), c.radial_velocity_mps.copy(),
                      c.box_min.copy(), c.box_max.copy(), c.count))

    def busy_frames() -> None:
        for k, (m, c, v, b0, b1, n) in zip(range(20, 120), saved):
            cands.meas[:], cands.cov[:], cands.radial_velocity_mps[:] = m, c, v
            cands.box_min[:], cands.box_max[:], cands.count = b0, b1, n
            tracker.step(k * DT_S, cands)

    def empty_calls() -> None:
        for k in range(100):
            empty_kernel(k * DT_S, *args, 4, tracker._state)

    busy, baseline = nrt_allocations(busy_frames), nrt_allocations(empty_calls)
    c = tracker.counters
    assert c.doppler_updates > 0 and c.initiations_excluded > 0 and c.unresolved_updates > 0
    assert c.tracks_reidentified > 0
    assert busy == baseline, f"{busy} NRT allocations in 100 frames, {baseline} for the arguments"
