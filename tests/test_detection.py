"""Detection: ego compensation, bad input, window, candidates, boxes and honest covariances."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2
from sklearn.cluster import DBSCAN

from doa_daemon.config import Config, DetectionConfig, EgoCheckConfig, MountingConfig
from doa_daemon.pipeline import frames
from doa_daemon.pipeline.detection import (
    COUNTER_NAMES,
    Detector,
    converted_position,
)
from doa_daemon.pipeline.latency import StageTimes

IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
# one frame at a time (the letter's W = 1): these tests look at what a frame gives;
# the window's own tests set window_frames. Their targets err by the range bin and
# the angle std alone, so the centroid's wander is left out (its own test restores it)
DEFAULT = DetectionConfig(window_frames=1, cluster_std_m=(0.0, 0.0, 0.0))


def quat(axis, angle_rad: float) -> np.ndarray:
    out = np.zeros(4)
    frames.quaternion_from_axis_angle(np.asarray(axis, dtype=np.float64), angle_rad, out)
    return out


def euler_q(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """q of R = Rz(yaw) Ry(pitch) Rx(roll), PX4's Tait-Bryan order."""
    cy, sy, cp, sp, cr, sr = (math.cos(yaw), math.sin(yaw), math.cos(pitch),
                              math.sin(pitch), math.cos(roll), math.sin(roll))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    out = np.zeros(4)
    frames.quaternion_from_rotation(rz @ ry @ rx, out)
    return out


def sph(r, az, el) -> np.ndarray:
    """TI spherical -> radar-frame Cartesian, vectorised."""
    r, az, el = np.broadcast_arrays(r, az, el)
    return np.stack([r * np.cos(el) * np.sin(az), r * np.cos(el) * np.cos(az),
                     r * np.sin(el)], axis=-1)


class Scene:
    """The radar's view of NED points from a vehicle at (pos, vel, q): TI's (x, y, z, v_r)."""

    def __init__(self, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), q=IDENTITY_Q,
                 mount: MountingConfig | None = None, det_cfg: DetectionConfig = DEFAULT):
        self.pos = np.asarray(pos, dtype=np.float64)
        self.vel = np.asarray(vel, dtype=np.float64)
        self.q = np.asarray(q, dtype=np.float64)
        r_br, t_b = frames.mounting_arrays(mount or MountingConfig())
        self.rot = np.zeros((3, 3))
        self.origin = np.zeros(3)
        assert frames.radar_pose_ned(r_br, t_b, self.q, self.pos, self.rot, self.origin)
        self.dv = det_cfg.velocity_resolution_mps

    def to_ned(self, p_radar: np.ndarray) -> np.ndarray:
        return p_radar @ self.rot.T + self.origin

    def points(self, p_ned, v_ned=None, angle_std_rad: float = 0.0,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """TI points of NED points moving at v_ned; Doppler in bins of delta_v and,
        with ``angle_std_rad``, Gaussian azimuth/elevation errors on the positions."""
        p_ned = np.atleast_2d(np.asarray(p_ned, dtype=np.float64))
        v_ned = np.zeros_like(p_ned) if v_ned is None else np.broadcast_to(v_ned,
                                                                           p_ned.shape)
        d = p_ned - self.origin
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        v_r = ((v_ned - self.vel) * u).sum(axis=1)
        p_r = d @ self.rot                       # R^T (p - o), row-wise
        if angle_std_rad > 0.0:
            r = np.linalg.norm(p_r, axis=1)
            az = np.arctan2(p_r[:, 0], p_r[:, 1]) + rng.normal(0, angle_std_rad, len(r))
            el = np.arcsin(p_r[:, 2] / r) + rng.normal(0, angle_std_rad, len(r))
            p_r = sph(r, az, el)
        out = np.zeros((len(p_ned), 4), dtype=np.float32)
        out[:, :3] = p_r
        out[:, 3] = np.round(v_r / self.dv) * self.dv  # TI's Doppler bins
        return out

    def run(self, det: Detector, pts, snr=None, times=None, vel=None, **kw) -> int:
        return det.run(pts, snr, self.pos, self.vel if vel is None else vel, self.q, 0.0,
                       times or StageTimes(), **kw)


#: for frames of one target and nothing static: to the ego check a lone object that
#: fills the frame moves as the world would (no frame can tell them apart), so the
#: tests of a cluster's own estimates run without it
NO_EGO_CHECK = EgoCheckConfig(enabled=False)


def detector(ego_check: bool = True, **changes) -> Detector:
    """A detector with DEFAULT's keys but ``changes``; ``ego_check`` False: without the
    static world's check of the ego velocity (it compensates with what it is given)."""
    return Detector(dataclasses.replace(DEFAULT, **changes), MountingConfig(), 256,
                    EgoCheckConfig() if ego_check else NO_EGO_CHECK)


def clutter(rng, scene: Scene, n: int) -> np.ndarray:
    """Static points in the radar's field of view (az +-60 deg, el +-20 deg, 0.5-15 m)."""
    p_r = sph(rng.uniform(0.5, 15.0, n), rng.uniform(-1.05, 1.05, n),
              rng.uniform(-0.35, 0.35, n))
    return scene.to_ned(p_r)


def counters(det: Detector) -> dict[str, int]:
    return det.counters.as_dict()


# ------------------------------------------------------------------------ ego motion
def test_static_clutter_from_a_vehicle_in_flight_is_static() -> None:
    """1-7 m/s in any direction, any heading, roll and pitch up to 30 deg; Doppler
    in 0.295 m/s bins and 0.5 deg angle noise (a strong static reflector's).

    The compensation uses the measured direction, so an angle error d leaves
    d . v_ego: 0.5 deg at 7 m/s is 0.06 m/s per sigma, within the 0.5 m/s
    threshold with the bin's 0.15 m/s; a ball's 15 deg would not be (open problem
    of any Doppler filter, reported)."""
    rng = np.random.default_rng(1)
    det = detector()
    uncompensated = 0
    for _ in range(200):
        direction = rng.normal(size=3)
        vel = rng.uniform(1.0, 7.0) * direction / np.linalg.norm(direction)
        q = euler_q(rng.uniform(-math.pi, math.pi), rng.uniform(-0.52, 0.52),
                    rng.uniform(-0.52, 0.52))
        scene = Scene(pos=rng.uniform(-50, 50, 3), vel=vel, q=q)
        pts = scene.points(clutter(rng, scene, 150), angle_std_rad=math.radians(0.5),
                           rng=rng)
        before = counters(det)
        assert scene.run(det, pts) == 0
        after = counters(det)
        assert after["dynamic_points"] == before["dynamic_points"]
        assert after["static_points"] - before["static_points"] == 150
        # without ego compensation the points the vehicle's motion moves by more
        # than the threshold would pass as dynamic
        probe = detector(ego_check=False)
        scene.run(probe, pts, vel=np.zeros(3))
        moving = int((np.abs(pts[:, 3]) >= DEFAULT.dynamic_threshold_mps).sum())
        assert counters(probe)["dynamic_points"] == moving
        uncompensated += moving
    assert uncompensated > 200 * 150 / 2


@pytest.mark.parametrize("vehicle_speed_mps", [0.0, 5.0])
@pytest.mark.parametrize("az_deg", [-40.0, -20.0, 20.0, 40.0])
def test_ball_crossing_at_4_m_is_found(vehicle_speed_mps, az_deg) -> None:
    """A ball at 4 m moving 3 m/s across the radar (along its x axis), amid clutter."""
    rng = np.random.default_rng(int(abs(az_deg) * 10 + (az_deg < 0) + vehicle_speed_mps))
    scene = Scene(pos=(2.0, -1.0, -1.5), vel=(vehicle_speed_mps, 0.0, 0.0))
    ball_r = sph(4.0, math.radians(az_deg), 0.05)
    ball_v = scene.rot @ np.array([3.0, 0.0, 0.0])
    returns = scene.to_ned(ball_r + rng.normal(0.0, 0.04, (4, 3)))
    pts = np.concatenate([scene.points(returns, ball_v),
                          scene.points(clutter(rng, scene, 120))])
    det = detector()
    assert scene.run(det, pts) == 1
    c = det.candidates
    truth = scene.to_ned(ball_r)
    assert np.linalg.norm(c.centroid[0] - truth) < 0.15
    assert c.n_points[0] == 4
    u = (truth - scene.origin) / np.linalg.norm(truth - scene.origin)
    assert c.radial_velocity_mps[0] == pytest.approx(u @ ball_v, abs=0.2)
    assert abs(c.radial_velocity_mps[0]) > 0.75  # 3 m/s * sin(az), well above 0.5
    err = c.meas[0] - np.concatenate([truth, ball_v])
    assert err @ np.linalg.solve(c.cov[0], err) < chi2.ppf(0.999, 6)
    assert (c.box_min[0] <= c.centroid[0]).all() and (c.centroid[0] <= c.box_max[0]).all()


def test_ball_crossing_exactly_across_the_line_of_sight_is_invisible() -> None:
    """The physical limit of a Doppler filter: on the boresight a 3 m/s crossing has
    v_r = 0 and is static (the tracker must carry the track through this)."""
    scene = Scene(vel=(4.0, 0.0, 0.0))
    ball_v = scene.rot @ np.array([3.0, 0.0, 0.0])
    pts = scene.points(scene.to_ned(sph(4.0, np.zeros(3), np.array([-0.01, 0.0, 0.01]))),
                       ball_v)
    det = detector()
    assert scene.run(det, pts) == 0
    assert counters(det)["static_points"] == 3


# ------------------------------------------------------------------------ bad input
def ball_frame() -> tuple[Scene, np.ndarray]:
    scene = Scene()
    pts = scene.points([[4.0, 0.5, 0.0], [4.1, 0.5, 0.05], [4.0, 0.6, -0.05]],
                       (-5.0, 0.0, 0.0))
    return scene, pts


def test_non_finite_points_are_counted_and_dropped() -> None:
    scene, good = ball_frame()
    bad = np.array([[np.nan, 1, 0, 1], [0, np.inf, 0, 1], [0, 2, -np.inf, 1],
                    [0, 3, 0, np.nan]], dtype=np.float32)
    det = detector()
    assert scene.run(det, np.concatenate([bad[:2], good, bad[2:]])) == 1
    assert counters(det)["nonfinite_points"] == 4
    assert det.candidates.n_points[0] == 3
    assert np.isfinite(det.candidates.meas[0]).all()
    assert np.isfinite(det.candidates.cov[0]).all()


def test_more_points_than_the_buffer_are_counted() -> None:
    scene, good = ball_frame()
    det = Detector(DEFAULT, MountingConfig(), max_points=3)
    extra = scene.points([[6.0, -2.0, 0.0]] * 5, (-5.0, 0.0, 0.0))
    assert scene.run(det, np.concatenate([good, extra])) == 1
    assert counters(det)["input_overflow_points"] == 5
    assert det.candidates.n_points[0] == 3


def test_empty_frame() -> None:
    det = detector()
    scene = Scene()
    assert scene.run(det, np.zeros((0, 4), dtype=np.float32)) == 0
    assert counters(det)["empty_frames"] == 1 and counters(det)["frames"] == 1
    _, good = ball_frame()
    assert scene.run(det, good, n_points=0) == 0
    assert counters(det)["empty_frames"] == 2


@pytest.mark.parametrize("pts", [np.zeros(8, dtype=np.float32),
                                 np.zeros((4, 3), dtype=np.float32),
                                 np.array([["a", "b", "c", "d"]]), [[0.0, 4.0, 0.0, 1.0]]])
def test_malformed_point_arrays_are_rejected(pts) -> None:
    det = detector()
    assert Scene().run(det, pts) == 0
    assert counters(det)["rejected_frames"] == 1


@pytest.mark.parametrize("ego", [
    dict(pos=(0.0, math.nan, 0.0)), dict(vel=(math.inf, 0.0, 0.0)),
    dict(q=(0.0, 0.0, 0.0, 0.0)), dict(q=(math.nan, 0.0, 0.0, 1.0))])
def test_unusable_ego_state_skips_the_frame(ego) -> None:
    _, pts = ball_frame()
    det = detector()
    state = dict(pos=np.zeros(3), vel=np.zeros(3), q=IDENTITY_Q) | ego
    times = StageTimes()
    assert det.run(pts, None, state["pos"], state["vel"], state["q"], 0.0, times) == 0
    assert counters(det)["bad_ego_frames"] == 1
    assert times.get("clustering") >= 0
    # the next good frame is processed normally
    assert Scene().run(det, pts) == 1


def test_snr_mean_ignores_non_finite_values_and_a_wrong_length() -> None:
    scene, pts = ball_frame()
    det = detector()
    snr = np.array([10.0, np.nan, 14.0], dtype=np.float32)
    assert scene.run(det, pts, snr) == 1
    assert det.candidates.snr_db[0] == pytest.approx(12.0)
    assert counters(det)["nonfinite_snr"] == 1
    assert scene.run(det, pts, np.ones(2, dtype=np.float32)) == 1
    assert math.isnan(det.candidates.snr_db[0])
    assert counters(det)["bad_snr_frames"] == 1
    assert scene.run(det, pts, None) == 1 and math.isnan(det.candidates.snr_db[0])


def test_float64_input_gives_the_float32_result() -> None:
    scene, pts = ball_frame()
    a, b = detector(), detector()
    scene.run(a, pts, np.array([1.0, 2.0, 3.0]))
    scene.run(b, pts.astype(np.float64), np.array([1.0, 2.0, 3.0], dtype=np.float32))
    np.testing.assert_array_equal(a.candidates.meas, b.candidates.meas)
    np.testing.assert_array_equal(a.candidates.snr_db, b.candidates.snr_db)


def test_inputs_of_other_layouts_never_compile_a_kernel() -> None:
    """Strided, Fortran-ordered and read-only arrays are copied, not compiled for."""
    from doa_daemon.pipeline.detection.candidates import boxes_stage, candidates_stage
    from doa_daemon.pipeline.detection.window import window_stage

    scene, pts = ball_frame()
    ref = detector()
    scene.run(ref, pts)
    det = detector()
    det.warm_up()
    kernels = (window_stage, candidates_stage, boxes_stage)
    compiled = [len(k.signatures) for k in kernels]
    wide = np.zeros((3, 6), dtype=np.float32)
    wide[:, :4] = pts
    frozen = pts.copy()
    frozen.flags.writeable = False
    for variant in (wide[:, :4], np.asfortranarray(pts), frozen, pts[::-1][::-1]):
        assert scene.run(det, variant, wide[:, 4]) == 1
        np.testing.assert_array_equal(det.candidates.meas[0], ref.candidates.meas[0])
    assert [len(k.signatures) for k in kernels] == compiled


def test_window_overflow_is_counted() -> None:
    scene, pts = ball_frame()
    det = detector(window_frames=3, max_window_points=5)
    for _ in range(3):
        scene.run(det, pts)
    assert det.window_points == 5
    # frame 2 lost one point, frame 3 four (newest first is kept)
    assert counters(det)["window_overflow_points"] == 1 + 4


def test_candidates_beyond_capacity_keep_the_nearest() -> None:
    scene = Scene()
    ranges = np.array([9.0, 3.0, 12.0, 5.0, 7.0, 4.0])
    p = np.concatenate([sph(r, az, 0.0) + [[0, 0, 0], [0.1, 0, 0]]
                        for r, az in zip(ranges, np.linspace(-0.8, 0.8, 6), strict=True)])
    # six objects moving alike and nothing static (NO_EGO_CHECK)
    det = detector(ego_check=False, max_candidates=4)
    assert scene.run(det, scene.points(scene.to_ned(p), (2.0, 0.0, 0.0))) == 4
    assert counters(det)["candidate_overflow"] == 2
    got = np.linalg.norm(det.candidates.centroid[:4], axis=1)
    np.testing.assert_allclose(got, [3.0, 4.0, 5.0, 7.0], atol=0.06)


def test_no_input_raises() -> None:
    """A fuzz of shapes, values and ego states: never an exception, counters add up."""
    rng = np.random.default_rng(9)
    det = detector(max_candidates=4, max_window_points=64, window_frames=2)
    times = StageTimes()
    specials = np.array([np.nan, np.inf, -np.inf, 0.0, 1e30, -1e30, 1e-30])
    for _ in range(300):
        n = int(rng.integers(0, 400))
        pts = rng.normal(0, 5, (n, 4)).astype(np.float32)
        mask = rng.random(pts.shape) < 0.05
        pts[mask] = rng.choice(specials, mask.sum())
        ego = rng.normal(0, 3, 10)
        ego[rng.random(10) < 0.05] = np.nan
        snr = rng.normal(10, 5, n).astype(np.float32) if rng.random() < 0.5 else None
        count = det.run(pts, snr, ego[:3], ego[3:6], ego[6:], 0.0, times)
        c = det.candidates
        assert 0 <= count <= 4
        assert np.isfinite(c.meas[:count]).all() and np.isfinite(c.cov[:count]).all()
        for k in range(count):
            assert np.linalg.eigvalsh(c.cov[k]).min() > 0
    totals = counters(det)
    assert totals["frames"] == 300
    assert set(totals) == set(COUNTER_NAMES)


# ----------------------------------------------------------- clustering and outputs
def random_frame(rng, scene: Scene) -> np.ndarray:
    objects = []
    for _ in range(rng.integers(0, 6)):
        centre = sph(rng.uniform(1, 14), rng.uniform(-1, 1), rng.uniform(-0.3, 0.3))
        m = int(rng.integers(1, 12))
        objects.append(scene.points(scene.to_ned(centre + rng.normal(0, 0.25, (m, 3))),
                                    rng.normal(0, 4, 3)))
    objects.append(scene.points(clutter(rng, scene, int(rng.integers(0, 80)))))
    return np.concatenate(objects)


def test_labels_and_outputs_match_an_independent_computation() -> None:
    rng = np.random.default_rng(4)
    det = detector()
    for _ in range(100):
        scene = Scene(pos=rng.uniform(-5, 5, 3), vel=rng.uniform(-3, 3, 3),
                      q=quat(rng.normal(size=3), rng.uniform(-0.5, 0.5)))
        pts = random_frame(rng, scene)
        snr = rng.uniform(5, 30, len(pts)).astype(np.float32)
        count = scene.run(det, pts, snr)
        n = det.window_points
        win = det.window[:n]
        labels = det.labels
        if n:
            ref = DBSCAN(eps=DEFAULT.eps_m, min_samples=DEFAULT.min_points).fit(win[:, :3])
            np.testing.assert_array_equal(labels == -1, ref.labels_ == -1)
            assert det.n_clusters == len(set(ref.labels_) - {-1})
        c = det.candidates
        assert count == min(det.n_clusters, DEFAULT.max_candidates)
        for k in range(count):
            # find the cluster by its centroid, then check every per-cluster output
            members = [lab for lab in range(det.n_clusters)
                       if np.allclose(win[labels == lab, :3].mean(axis=0), c.centroid[k])]
            assert len(members) == 1
            pts_k = win[labels == members[0]]
            assert c.n_points[k] == len(pts_k)
            np.testing.assert_allclose(c.box_min[k], pts_k[:, :3].min(axis=0))
            np.testing.assert_allclose(c.box_max[k], pts_k[:, :3].max(axis=0))
            np.testing.assert_allclose(c.radial_velocity_mps[k], pts_k[:, 6].mean())
            np.testing.assert_allclose(c.snr_db[k], pts_k[:, 7].mean(), rtol=1e-6)
            d = c.centroid[k] - scene.origin
            np.testing.assert_allclose(c.los_ned[k], d / np.linalg.norm(d), atol=1e-12)
        ranges = np.linalg.norm(c.centroid[:count] - scene.origin, axis=1)
        assert (np.diff(ranges) >= 0).all()


def test_window_aggregates_the_last_w_frames() -> None:
    scene = Scene()
    det = detector(window_frames=3)
    for k in range(3):   # one point per frame, 0.3 m apart: a cluster only together
        p = scene.points([[4.0 + 0.3 * k, 0.0, 0.0]], (-3.0, 0.0, 0.0))
        count = scene.run(det, p)
    # the window found it, the newest frame measures it; the box is the whole cluster's
    c = det.candidates
    assert count == 1 and c.n_points[0] == 1
    np.testing.assert_allclose(c.centroid[0], scene.origin + [4.6, 0.0, 0.0], atol=1e-5)
    assert c.box_min[0, 0] == pytest.approx(scene.origin[0] + 4.0, abs=1e-5)
    assert c.box_max[0, 0] == pytest.approx(scene.origin[0] + 4.6, abs=1e-5)
    empty = np.zeros((0, 4), dtype=np.float32)
    # the two newer frames still hold 2 points: a cluster, but measured before
    assert scene.run(det, empty) == 0 and det.window_points == 2
    assert counters(det)["repeated_clusters"] == 1
    assert scene.run(det, empty) == 0 and det.window_points == 1
    assert scene.run(det, empty) == 0 and det.window_points == 0
    det.reset()
    assert det.window_points == 0


def test_a_look_is_one_measurement_however_long_the_window_holds_it() -> None:
    """Points seen once are measured once: the frames after them repeat the same
    error, and a track updated with them again would be twice as sure for nothing."""
    scene = Scene()
    det = detector(window_frames=4)
    ball = scene.points([[4.0, 0.0, 0.0], [4.1, 0.1, 0.0], [4.0, -0.1, 0.1]], (-3.0, 0.0, 0.0))
    empty = np.zeros((0, 4), dtype=np.float32)
    assert scene.run(det, ball) == 1 and det.candidates.n_points[0] == 3
    for _ in range(3):      # the window still holds them: no candidate
        assert scene.run(det, empty) == 0 and det.window_points == 3
    assert counters(det)["repeated_clusters"] == 3
    assert counters(det)["candidates"] == 1
    # a new look beside the held one is measured by itself (one point, not four)
    one = scene.points([[4.2, 0.0, 0.0]], (-3.0, 0.0, 0.0))
    assert scene.run(det, one) == 0         # the held look dropped out of the window
    assert scene.run(det, ball) == 1 and det.candidates.n_points[0] == 3
    assert scene.run(det, one) == 1 and det.candidates.n_points[0] == 1


@pytest.mark.parametrize(("axes", "expected"), [("xyz", 0), ("xy", 1)])
def test_cluster_axes_choose_the_distance(axes, expected) -> None:
    scene = Scene()
    pts = scene.points([[4.0, 0.0, 0.0], [4.0, 0.0, -1.0]], (-3.0, 0.0, 0.0))
    assert scene.run(detector(cluster_axes=axes), pts) == expected


def test_stage_times_are_written_for_the_papers_stages() -> None:
    scene, pts = ball_frame()
    times = StageTimes()
    scene.run(detector(), pts, times=times)
    for stage in ("clustering", "candidates", "boxes"):
        assert times.get(stage) >= 0
    assert times.get("tracker") == -1


def test_warm_up_leaves_no_trace_and_from_config() -> None:
    det = Detector.from_config(Config())
    assert det.max_points == Config().radar.max_points
    det.warm_up()
    assert all(v == 0 for v in counters(det).values())
    assert det.window_points == 0 and det.candidates.count == 0


def test_the_kernels_allocate_nothing_per_frame() -> None:
    """Numba's runtime counts the arrays it allocates. Per frame it may only wrap
    each array argument of the four stage kernels (one record each, freed on
    return), however many points and clusters the frame has."""
    import inspect

    from numba.core.runtime import _nrt_python, rtsys

    from doa_daemon.pipeline.detection.candidates import boxes_stage, candidates_stage
    from doa_daemon.pipeline.detection.dbscan import dbscan
    from doa_daemon.pipeline.detection.window import window_stage

    wrapped = sum(p.annotation == "np.ndarray"
                  for k in (window_stage, dbscan, candidates_stage, boxes_stage)
                  for p in inspect.signature(k.py_func).parameters.values())
    rng = np.random.default_rng(2)
    det = detector(window_frames=2)
    scene = Scene(vel=(2.0, 0.0, 0.0))
    frames_ = [f for f in (random_frame(rng, scene) for _ in range(60))
               if scene.run(detector(), f) > 0][:20]
    snrs = [rng.uniform(0, 20, len(p)).astype(np.float32) for p in frames_]
    scene.run(det, frames_[0], snrs[0])
    was_enabled = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    per_frame = []
    try:
        for pts, snr in zip(frames_, snrs, strict=True):
            before = rtsys.get_allocation_stats().alloc
            assert scene.run(det, pts, snr) > 0
            per_frame.append(rtsys.get_allocation_stats().alloc - before)
    finally:
        if not was_enabled:
            _nrt_python.memsys_disable_stats()
    assert len(frames_) == 20 and len({len(p) for p in frames_}) > 5
    assert per_frame == [wrapped] * len(frames_), "a kernel allocated in the per-frame path"


# ------------------------------------------------------------------------ covariance
def test_converted_position_tends_to_the_spherical_jacobian() -> None:
    """For small angle errors the covariance is J diag(sr^2, sa^2, sa^2) J^T."""
    r, az, el, sr, sa = 6.0, 0.4, -0.2, 0.07, 1e-3
    z = np.zeros(3)
    p = np.zeros((3, 3))
    converted_position(*sph(r, az, el), sr, sa, z, p)
    jac = np.zeros((3, 3))
    frames.spherical_jacobian(r, az, el, jac)
    lin = jac @ np.diag([sr ** 2, sa ** 2, sa ** 2]) @ jac.T
    np.testing.assert_allclose(p, lin, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(z, sph(r, az, el), rtol=1e-5)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.3, 15.0), st.floats(-1.2, 1.2), st.floats(-1.5, 1.5),
       st.integers(1, 30), st.floats(-0.5, 0.5), st.floats(-8.0, 8.0))
def test_covariance_is_symmetric_positive_definite(r, az, el, n, yaw, speed) -> None:
    scene = Scene(vel=(1.0, -2.0, 0.5), q=quat([0.2, 0.1, 1.0], yaw))
    rng = np.random.default_rng(n)
    p = sph(r, az, el) + rng.normal(0, 0.1, (n, 3))
    det = detector(eps_m=50.0, min_points=1, max_independent_points=4)
    if scene.run(det, scene.points(scene.to_ned(p), (speed + 0.6, 1.0, 0.0))) == 0:
        return  # every point static at this speed and geometry
    cov = det.candidates.cov[0]
    np.testing.assert_array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0.0


def nees_trials(det: Detector, scene: Scene, rng, trials: int, make_target):
    """Mean NEES of position, velocity and the scalar radial velocity over trials.

    ``make_target(rng)`` -> (true radar-frame points (n, 3), true velocity (radar
    frame), measured radar-frame points (n, 3), measured v_r (n,)).
    """
    c = det.cfg
    out = {"pos": [], "vel": [], "vr": [], "full": 0}
    for _ in range(trials):
        p_true, v_true, p_meas, vr_meas = make_target(rng)
        pts = np.zeros((len(p_meas), 4), dtype=np.float32)
        pts[:, :3] = p_meas
        pts[:, 3] = vr_meas
        assert scene.run(det, pts) == 1
        cand = det.candidates
        centre = scene.to_ned(p_true.mean(axis=0))
        v_ned = scene.rot @ v_true
        err = cand.meas[0] - np.concatenate([centre, v_ned])
        out["pos"].append(err[:3] @ np.linalg.solve(cand.cov[0, :3, :3], err[:3]))
        out["vel"].append(err[3:] @ np.linalg.solve(cand.cov[0, 3:, 3:], err[3:]))
        u = (centre - scene.origin) / np.linalg.norm(centre - scene.origin)
        out["vr"].append((cand.radial_velocity_mps[0] - u @ v_ned) ** 2
                         / cand.radial_velocity_var_mps2[0])
        out["full"] += bool(cand.full_velocity[0])
    assert c.eps_m > 10  # the whole target is one cluster
    return {k: (float(np.mean(v)) if isinstance(v, list) else v) for k, v in out.items()}


def spherical_errors(rng, k, cfg: DetectionConfig):
    return (rng.uniform(-0.5, 0.5, k) * cfg.range_resolution_m,
            rng.normal(0, cfg.angle_std_rad, k), rng.normal(0, cfg.angle_std_rad, k),
            rng.uniform(-0.5, 0.5, k) * cfg.velocity_resolution_mps)


# The converted measurement's covariance, evaluated at the measured angles, is
# known to be slightly optimistic (Bordonaro, Willett, Bar-Shalom, IEEE TAES 50(2),
# 2014); here about 9 %. The bands allow it, and the sampling spread of the mean
# NEES over the trials, and would fail a linearised covariance (mean NEES 30-170).
NEES_BAND = (0.85, 1.15)


def assert_nees(mean: float, dof: int, trials: int, band=NEES_BAND) -> None:
    lo = chi2.ppf(0.001, dof * trials) / trials * band[0]
    hi = chi2.ppf(0.999, dof * trials) / trials * band[1]
    assert lo <= mean <= hi, f"mean NEES {mean:.2f} outside [{lo:.2f}, {hi:.2f}] ({dof} dof)"


@pytest.mark.parametrize(("r", "az", "el"), [(1.5, 0.3, 0.1), (4.0, -0.5, 0.2), (10.0, 0.9, -0.3)])
def test_nees_of_a_point_target_is_consistent(r, az, el) -> None:
    """A cluster of 4 returns sharing the target's error (max_independent_points 1);
    cross-range velocity drawn from the configured prior; a tilted, yawed vehicle."""
    cfg = dataclasses.replace(DEFAULT, eps_m=50.0, min_points=1)
    det = Detector(cfg, MountingConfig(offset_body_m=(0.1, 0.0, -0.05)), 64)
    scene = Scene(pos=(3.0, -2.0, -1.0), vel=(1.0, 0.5, 0.0),
                  q=euler_q(0.7, -0.1, 0.0),
                  mount=MountingConfig(offset_body_m=(0.1, 0.0, -0.05)))
    u = sph(1.0, az, el)
    e_az = np.array([math.cos(az), -math.sin(az), 0.0])
    e_el = np.cross(e_az, u)

    def target(rng):
        v = -4.0 * u + rng.normal(0, cfg.cross_range_velocity_std_mps, 2) @ [e_az, e_el]
        dr, da, de, dv = spherical_errors(rng, 1, cfg)
        p_meas = np.repeat(sph(r + dr, az + da, el + de), 4, axis=0)
        # the radar measures the radial velocity of the vehicle-relative motion
        v_rel_r = v - scene.rot.T @ scene.vel
        return sph(r, az, el)[None], v, p_meas, np.repeat(u @ v_rel_r + dv, 4)

    trials = 1500
    got = nees_trials(det, scene, np.random.default_rng(int(r * 10)), trials, target)
    assert_nees(got["pos"], 3, trials)
    assert_nees(got["vel"], 3, trials)
    assert_nees(got["vr"], 1, trials)
    assert got["full"] == 0


@pytest.mark.parametrize("r", [1.5, 4.0])
def test_nees_with_the_centroids_wander_is_consistent(r) -> None:
    """The default detection.cluster_std_m: each frame the whole cluster is offset in
    the radar frame by N(0, diag(s_c^2)), as the letter's Table II measures, on top of
    the shared angle and range error. Without the term the position NEES is 5-30."""
    cfg = dataclasses.replace(DEFAULT, eps_m=50.0, min_points=1,
                              cluster_std_m=DetectionConfig().cluster_std_m)
    det = Detector(cfg, MountingConfig(), 64, NO_EGO_CHECK)
    scene = Scene(vel=(0.0, 0.0, 0.0), q=euler_q(0.3, 0.0, 0.0))
    az, el = 0.2, 0.1
    u = sph(1.0, az, el)
    wander = np.asarray(cfg.cluster_std_m)

    def target(rng):
        v = -4.0 * u
        dr, da, de, dv = spherical_errors(rng, 1, cfg)
        p = sph(r + dr, az + da, el + de) + rng.normal(0.0, wander, (1, 3))
        return sph(r, az, el)[None], v, np.repeat(p, 4, axis=0), np.repeat(u @ v + dv, 4)

    trials = 1500
    got = nees_trials(det, scene, np.random.default_rng(int(r * 10)), trials, target)
    assert_nees(got["pos"], 3, trials)
    bare = Detector(dataclasses.replace(cfg, cluster_std_m=(0.0, 0.0, 0.0)),
                    MountingConfig(), 64, NO_EGO_CHECK)
    assert nees_trials(bare, scene, np.random.default_rng(1), 200, target)["pos"] > 5.0


def test_nees_of_independent_returns_is_not_optimistic() -> None:
    """8 returns with independent errors, counted as 8 measurements."""
    cfg = dataclasses.replace(DEFAULT, eps_m=50.0, min_points=1, max_independent_points=8)
    det = Detector(cfg, MountingConfig(), 64, NO_EGO_CHECK)
    scene = Scene()
    r, az, el = 5.0, 0.2, 0.05

    def target(rng):
        dr, da, de, dv = spherical_errors(rng, 8, cfg)
        return (sph(r, az, el)[None], -3.0 * sph(1.0, az, el),
                sph(r + dr, az + da, el + de), -3.0 + dv)

    trials = 1500
    got = nees_trials(det, scene, np.random.default_rng(8), trials, target)
    assert_nees(got["pos"], 3, trials, band=(0.5, NEES_BAND[1]))
    assert_nees(got["vr"], 1, trials)


def test_least_squares_velocity_of_a_wide_target() -> None:
    """40 returns spread over 1.2 x 0.8 rad moving rigidly: the full velocity is
    estimated, and its covariance is consistent (angle noise 0.1 rad)."""
    cfg = dataclasses.replace(DEFAULT, eps_m=50.0, min_points=1, max_independent_points=40,
                              angle_std_rad=0.1)
    det = Detector(cfg, MountingConfig(), 64, NO_EGO_CHECK)
    scene = Scene(q=quat([0, 0, 1], -0.4))
    v = np.array([1.0, -3.0, 2.0])

    def target(rng):
        az = 0.3 + rng.uniform(-0.6, 0.6, 40)
        el = 0.1 + rng.uniform(-0.4, 0.4, 40)
        dr, da, de, dv = spherical_errors(rng, 40, cfg)
        p_true = sph(2.0, az, el)
        return p_true, v, sph(2.0 + dr, az + da, el + de), p_true @ v / 2.0 + dv

    trials = 1000
    got = nees_trials(det, scene, np.random.default_rng(3), trials, target)
    assert got["full"] == trials
    assert_nees(got["vel"], 3, trials)


def test_least_squares_is_refused_when_the_spread_is_angle_noise() -> None:
    """At the default 0.26 rad a compact target's spread is noise: radial only."""
    det = detector(eps_m=50.0, min_points=1, max_independent_points=30)
    scene = Scene()
    rng = np.random.default_rng(6)
    for _ in range(200):
        dr, da, de, dv = spherical_errors(rng, 30, DEFAULT)
        pts = np.zeros((30, 4), dtype=np.float32)
        pts[:, :3] = sph(3.0 + dr, 0.1 + da, de)
        pts[:, 3] = -4.0 + dv
        assert scene.run(det, pts) == 1
        assert not det.candidates.full_velocity[0]
    assert counters(det)["full_velocity_candidates"] == 0


# ------------------------------------------------------------------ real radar data
def real_frames(path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(points, snr_db) of each frame of an SDK 3.x capture: only what this test
    needs (40-byte header, TLV 1 points, TLV 7 side info); radar_tlv is the parser."""
    import struct

    data = path.read_bytes()
    magic = bytes([2, 1, 4, 3, 6, 5, 8, 7])
    out = []
    start = data.find(magic)
    while start >= 0:
        total, n_tlv = struct.unpack_from("<I", data, start + 12)[0], struct.unpack_from(
            "<I", data, start + 32)[0]
        pos, pts, snr = start + 40, None, None
        for _ in range(n_tlv):
            kind, length = struct.unpack_from("<2I", data, pos)
            if kind == 1:
                pts = np.frombuffer(data, "<f4", length // 4, pos + 8).reshape(-1, 4)
            elif kind == 7:
                snr = np.frombuffer(data, "<i2", length // 2, pos + 8)[::2] * 0.1
            pos += 8 + length
        out.append((pts.astype(np.float32), snr.astype(np.float32)))
        start = data.find(magic, start + total)
    return out


def test_real_static_scene_from_a_moving_vehicle(captures) -> None:
    """IWR1843 frames of a static scene: static as recorded, static when the same
    geometry is seen from a vehicle at 5 m/s (Doppler -u . v_ego added)."""
    recorded = real_frames(captures / "iwr1843-sdk3.5-oob" / "clean-15-frames.bin")
    assert len(recorded) == 15
    det = detector()
    scene = Scene(pos=(1.0, 2.0, -1.5), vel=(4.0, -3.0, 0.0), q=euler_q(-0.6, 0.05, 0.0))
    for pts, snr in recorded:
        assert Scene().run(det, pts, snr) == 0
        moving = pts.copy()
        u_ned = scene.to_ned(pts[:, :3].astype(np.float64)) - scene.origin
        u_ned /= np.linalg.norm(u_ned, axis=1, keepdims=True)
        moving[:, 3] += -(u_ned @ scene.vel)
        assert scene.run(det, moving, snr) == 0
    totals = counters(det)
    assert totals["dynamic_points"] == 0
    assert totals["static_points"] + totals["out_of_range_points"] == 2 * sum(
        len(p) for p, _ in recorded)


def test_real_point_clouds_cluster_as_sklearn(captures) -> None:
    """With every point let through (threshold 0), the real clouds' labels equal
    scikit-learn's and every candidate is finite with a positive definite R."""
    det = detector(dynamic_threshold_mps=0.0)
    for pts, snr in real_frames(captures / "iwr1843-sdk3.5-oob" / "clean-15-frames.bin"):
        count = Scene().run(det, pts, snr)
        win = det.window[:det.window_points]
        ref = DBSCAN(eps=DEFAULT.eps_m, min_samples=DEFAULT.min_points).fit(win[:, :3])
        np.testing.assert_array_equal(det.labels == -1, ref.labels_ == -1)
        assert det.n_clusters == len(set(ref.labels_) - {-1}) and count > 0
        c = det.candidates
        assert np.isfinite(c.meas[:count]).all() and np.isfinite(c.snr_db[:count]).all()
        assert all(np.linalg.eigvalsh(c.cov[k]).min() > 0 for k in range(count))
