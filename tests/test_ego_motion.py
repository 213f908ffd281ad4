"""The static world's Doppler against the ego velocity (pipeline/detection/ego_motion.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import DetectionConfig, EgoCheckConfig, MountingConfig
from doa_daemon.pipeline.detection import ego_motion as em
from doa_daemon.pipeline.detection import Detector
from doa_daemon.pipeline.detection.detector import _ego_check_params
from doa_daemon.pipeline.latency import StageTimes

DET = DetectionConfig()
EGO = EgoCheckConfig()
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
DV = DET.velocity_resolution_mps


def _yaw_q(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _room(rng, n: int) -> np.ndarray:
    """Static points in the radar frame: azimuth +-70 deg, elevation +-18 deg, 1-12 m."""
    r = rng.uniform(1.0, 12.0, n)
    az = rng.uniform(-1.2, 1.2, n)
    el = rng.uniform(-0.31, 0.31, n)
    return np.stack([r * np.cos(el) * np.sin(az), r * np.cos(el) * np.cos(az),
                     r * np.sin(el)], axis=1)


def _frame(rng, p_radar: np.ndarray, v_radar_radar: np.ndarray,
           moving: list[tuple[np.ndarray, np.ndarray]] = ()) -> np.ndarray:
    """TI points (x, y, z, v_r) of static points seen by a radar moving at
    ``v_radar_radar`` (radar frame), in Doppler bins, and of moving points
    (position, velocity in the radar frame)."""
    rows = []
    for p in p_radar:
        u = p / np.linalg.norm(p)
        rows.append((*p, float(np.round(-u @ v_radar_radar / DV) * DV)))
    for p, v in moving:
        u = p / np.linalg.norm(p)
        rows.append((*p, float(u @ (v - v_radar_radar))))
    return np.array(rows, dtype=np.float32).reshape(-1, 4)


class _Check:
    """The kernel with its own scratch, on a level radar looking north (R_Lr below)."""

    def __init__(self, cfg: EgoCheckConfig = EGO, n: int = 256) -> None:
        self.p = _ego_check_params(cfg, DET)
        self.held = np.full(em.N_HELD, np.nan)
        self.u = np.zeros((n, em.U_COLUMNS))
        self.e = np.zeros(n)
        self.idx = np.zeros(n, dtype=np.int64)
        self.best = np.zeros(n, dtype=np.int64)
        self.a = np.zeros((3, 3))
        self.work = np.zeros((4, 3))
        self.vel = np.zeros(3)
        self.stats = np.zeros(em.N_STATS)
        # radar x right, y boresight (north), z up -> NED: (y, x, -z)
        self.rot = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

    def __call__(self, t_s: float, points: np.ndarray, v_ego_ned) -> int:
        return em.ego_velocity_check(t_s, points, len(points), self.rot,
                                     np.asarray(v_ego_ned, float), self.p, self.held,
                                     self.u, self.e, self.idx, self.best, self.a,
                                     self.work, self.vel, self.stats)

    def may_start(self, t_s: float, status: int) -> bool:
        return em.may_start(t_s, status, self.held, self.p)


def _ned_from_radar(v_radar: np.ndarray) -> np.ndarray:
    return np.array([v_radar[1], v_radar[0], -v_radar[2]])


def test_the_ego_velocity_agrees_with_a_static_room() -> None:
    rng = np.random.default_rng(1)
    v = np.array([0.4, 2.0, 0.1])                       # radar frame: right, ahead, up
    check = _Check()
    status = check(0.0, _frame(rng, _room(rng, 40), v), _ned_from_radar(v))
    assert status == em.AGREES
    assert np.array_equal(check.vel, _ned_from_radar(v))   # used as it is
    assert check.stats[em.S_INLIERS] == 40


@pytest.mark.parametrize("error_ned", [(0.5, 0.0, 0.0), (-1.2, 0.9, 0.0), (0.0, -2.5, 0.2)])
def test_a_wrong_ego_velocity_is_corrected_to_the_radars_own(error_ned) -> None:
    """PX4's velocity off by 0.5-2.7 m/s (a stale estimate during a sway): the fit finds
    the radar's own velocity to a few cm/s horizontally, despite a ball's points. The
    frame, and those within hold_s after it, start no manoeuvre: a pose as stale as that
    velocity places the room wrong."""
    rng = np.random.default_rng(2)
    v = np.array([0.3, -1.0, 0.0])
    ball = [(np.array([0.2, 4.0, 0.0]) + rng.normal(0, 0.05, 3), np.array([0.0, -6.0, 0.0]))
            for _ in range(5)]
    check = _Check()
    truth_ned = _ned_from_radar(v)
    status = check(0.0, _frame(rng, _room(rng, 30), v, ball), truth_ned + error_ned)
    assert status == em.CORRECTED
    assert check.vel[:2] == pytest.approx(truth_ned[:2], abs=0.06)
    assert check.stats[em.S_INLIERS] >= 28          # the room, not the ball
    assert not check.may_start(0.0, status)
    assert not check.may_start(0.5 * EGO.hold_s, em.AGREES)
    assert check.may_start(1.5 * EGO.hold_s, em.AGREES)


def test_the_fit_matches_a_robust_regression_from_scikit_learn() -> None:
    """Cross-check: the refined difference equals scikit-learn's RANSAC (on the same
    residuals, no intercept) refitted by least squares on its inliers."""
    from sklearn.linear_model import LinearRegression, RANSACRegressor

    rng = np.random.default_rng(3)
    v = np.array([1.0, 0.5, 0.0])
    outliers = [(p, rng.uniform(-6, 6, 3)) for p in _room(rng, 6)]
    pts = _frame(rng, _room(rng, 50), v, outliers)
    check = _Check(EgoCheckConfig(prior_std_mps=1e6, vertical_prior_std_mps=1e6))  # no ridge
    v_ego = _ned_from_radar(v) + (0.8, -0.6, 0.0)
    check(0.0, pts, v_ego)
    p = pts[:, :3].astype(float)
    u = (p / np.linalg.norm(p, axis=1, keepdims=True)) @ check.rot.T
    e = pts[:, 3] + u @ v_ego
    thr = EGO.inlier_sigmas * check.stats[em.S_SIGMA]
    ransac = RANSACRegressor(LinearRegression(fit_intercept=False), min_samples=3,
                             residual_threshold=thr, random_state=0).fit(u, e)
    inl = ransac.inlier_mask_
    ref = np.linalg.lstsq(u[inl], e[inl], rcond=None)[0]
    assert check.stats[em.S_INLIERS] == inl.sum()
    assert check.stats[em.S_DELTA:em.S_DELTA + 3] == pytest.approx(ref, abs=1e-6)


def test_few_points_are_not_checked_unless_a_recent_frame_found_the_ego_wrong() -> None:
    rng = np.random.default_rng(4)
    v = np.array([0.0, 1.0, 0.0])
    check = _Check()
    few = _frame(rng, _room(rng, EGO.min_static_points - 1), v)
    assert check(0.0, few, _ned_from_radar(v) + (1.0, 0.0, 0.0)) == em.UNCHECKED
    assert check(0.01, _frame(rng, _room(rng, 30), v), _ned_from_radar(v) + (1.0, 0, 0)) \
        == em.CORRECTED
    # within hold_s of that, a sparse frame takes its verdict and its correction
    assert check(0.01 + 0.5 * EGO.hold_s, few, _ned_from_radar(v) + (1.0, 0, 0)) \
        == em.CORRECTED
    assert check.vel[0] == pytest.approx(_ned_from_radar(v)[0], abs=0.06)
    # later, it is not checked
    assert check(0.02 + 2 * EGO.hold_s, few, _ned_from_radar(v) + (1.0, 0, 0)) \
        == em.UNCHECKED


def test_a_difference_beyond_max_correction_is_distrusted_for_hold_s() -> None:
    """The room says the ego velocity is off by more than max_correction_mps: the frame
    is distrusted, nothing is corrected (an ego state that far off is wrong in more than
    its velocity), and no manoeuvre starts on it nor within hold_s after it, even on a
    frame that agrees."""
    rng = np.random.default_rng(6)
    v = np.array([0.0, 0.5, 0.0])
    check = _Check()
    error = np.array([EGO.max_correction_mps + 0.5, 0.0, 0.0])
    v_ego = _ned_from_radar(v) + error
    status = check(1.0, _frame(rng, _room(rng, 30), v), v_ego)
    assert status == em.DISTRUSTED and not check.may_start(1.0, status)
    assert np.array_equal(check.vel, v_ego)
    assert check.stats[em.S_DELTA] == pytest.approx(error[0], abs=0.1)   # what it found
    good = _frame(rng, _room(rng, 30), np.zeros(3))
    status = check(1.0 + 0.5 * EGO.hold_s, good, np.zeros(3))
    assert status == em.AGREES and not check.may_start(1.0 + 0.5 * EGO.hold_s, status)
    status = check(1.0 + 1.5 * EGO.hold_s, good, np.zeros(3))
    assert check.may_start(1.0 + 1.5 * EGO.hold_s, status)


def test_a_velocity_off_within_the_inlier_band_is_refined_by_the_room() -> None:
    """Braking at 4 m/s with PX4's velocity 100 ms late: 0.6 m/s off, inside the inlier
    band (every wall is an inlier of PX4's velocity too) but past the dynamic split's
    threshold. The room's own velocity explains the same points significantly better:
    it is the one compensated with, so the walls do not become slow tracks."""
    rng = np.random.default_rng(12)
    v = np.array([2.5, 3.0, 0.0])                     # radar frame, ~3.9 m/s
    truth = _ned_from_radar(v)
    error = np.array([0.35, -0.45, 0.0])
    check = _Check()
    band = EGO.inlier_sigmas * math.hypot(DV / math.sqrt(12.0),
                                          DET.angle_std_rad * np.linalg.norm(truth + error))
    assert np.linalg.norm(error) < band and np.linalg.norm(error) > DET.dynamic_threshold_mps
    status = check(0.0, _frame(rng, _room(rng, 40), v), truth + error)
    assert status == em.CORRECTED
    assert np.linalg.norm(check.vel - truth) < 0.15


def test_radial_velocities_no_rigid_motion_explains_prove_nothing() -> None:
    """Random Dopplers over the room: neither the ego velocity nor any other explains
    them; that is no evidence of a wrong ego state (nothing is corrected, and nothing is
    held back: a disagreement must be one velocity, seen over the scene)."""
    rng = np.random.default_rng(5)
    pts = _frame(rng, _room(rng, 30), np.zeros(3))
    pts[:, 3] = rng.uniform(-3.0, 3.0, len(pts)).astype(np.float32)
    check = _Check()
    status = check(1.0, pts, np.zeros(3))
    assert status == em.UNCHECKED and check.may_start(1.0, status)
    assert np.array_equal(check.vel, np.zeros(3))


def test_a_close_ball_filling_the_frame_is_not_taken_for_the_world() -> None:
    """Nine points of a basketball 1.5 m away closing at 8 m/s, a ghost elsewhere, a
    dozen static points: the ego velocity stands (a velocity that stopped the ball would
    explain more points, but what it moves is compact: one object)."""
    rng = np.random.default_rng(9)
    centre = np.array([0.8, 1.3, 0.0])
    ball = [(centre + rng.normal(0, 0.05, 3), -8.0 * centre / np.linalg.norm(centre))
            for _ in range(9)]
    ghost = [(np.array([-2.0, 1.5, 0.2]), np.array([3.0, -1.0, 0.0]))]
    check = _Check()
    status = check(0.0, _frame(rng, _room(rng, 12), np.zeros(3), ball + ghost), np.zeros(3))
    assert status in (em.AGREES, em.UNCHECKED) and check.may_start(0.0, status)
    assert np.array_equal(check.vel, np.zeros(3))


def test_the_check_is_deterministic() -> None:
    rng = np.random.default_rng(7)
    pts = _frame(rng, _room(rng, 40), np.array([0.0, 1.0, 0.0]),
                 [(p, rng.uniform(-5, 5, 3)) for p in _room(rng, 8)])
    out = []
    for _ in range(2):
        check = _Check()
        check(0.0, pts, (2.0, 0.5, 0.0))
        out.append((check.vel.tobytes(), check.stats.tobytes()))
    assert out[0] == out[1]


@settings(max_examples=200, deadline=None)
@given(speed=st.floats(0.0, 6.0), heading=st.floats(-math.pi, math.pi),
       error=st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5)),
       n=st.integers(12, 80), seed=st.integers(0, 2**31 - 1))
def test_property_the_velocity_used_is_the_radars_within_the_tolerance(speed, heading, error,
                                                                      n, seed) -> None:
    """Any horizontal velocity up to 6 m/s, PX4 wrong by up to 2.5 m/s per axis, a static
    room of 12-80 points: the velocity compensated with is never further from the
    radar's own than PX4's; with 30 points or more (a room) it is the radar's to within
    what a frame can tell (the tolerance, or the inlier band k sigma_p: a smaller
    difference keeps every static point's compensated Doppler inside the band)."""
    rng = np.random.default_rng(seed)
    v = np.array([speed * math.sin(heading), speed * math.cos(heading), 0.0])
    truth = _ned_from_radar(v)
    v_ego = truth + (*error, 0.0)
    check = _Check()
    status = check(0.0, _frame(rng, _room(rng, n), v), v_ego)
    off = math.hypot(*error)
    miss = np.linalg.norm(check.vel[:2] - truth[:2])
    assert miss <= off + 0.1
    if n >= 30:
        if off > EGO.max_correction_mps + 0.2:
            assert status == em.DISTRUSTED
        elif off < EGO.max_correction_mps - 0.2:     # (near the bound: either verdict)
            assert status in (em.AGREES, em.CORRECTED)
            band = EGO.inlier_sigmas * math.hypot(DV / math.sqrt(12.0),
                                                  DET.angle_std_rad * np.linalg.norm(v_ego))
            assert miss <= max(EGO.tolerance_mps, band) + 0.1


def test_detection_compensates_with_the_corrected_velocity() -> None:
    """End to end in the detector: a static room seen from a vehicle whose reported
    velocity lags by 1.5 m/s gives no dynamic point with the check (all of it without)."""
    rng = np.random.default_rng(8)
    v_true_radar = np.array([0.0, 1.5, 0.0])
    pts = _frame(rng, _room(rng, 60), v_true_radar)
    reported = np.zeros(3)                          # PX4 still says hover
    counts = {}
    for enabled in (True, False):
        det = Detector(DET, MountingConfig(), 256, EgoCheckConfig(enabled=enabled))
        det.run(pts, None, np.zeros(3), reported, LEVEL, 0.0, StageTimes())
        counts[enabled] = det.counters.as_dict()
        if enabled:
            assert det.ego_check == em.CORRECTED
            assert det.radar_velocity_ned_mps[0] == pytest.approx(1.5, abs=0.06)
    assert counts[True]["dynamic_points"] == 0
    assert counts[False]["dynamic_points"] > 30


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 60), st.floats(0.01, 2.0),
       st.floats(0.0, 30.0))
def test_property_the_bounded_cost_decides_as_the_full_sum(seed, m, thr, bound) -> None:
    """MSAC's cost with a bound (the best so far) stops once above it: above the bound
    exactly when the full sum is, and the full sum itself when it is not."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(m, 4))
    e = rng.normal(scale=2.0, size=m)
    delta = rng.normal(size=3)
    full = em._cost(u, e, m, delta, thr, math.inf)
    bounded = em._cost(u, e, m, delta, thr, bound)
    assert (bounded > bound) == (full > bound)
    if full <= bound:
        assert bounded == full
