"""Detection: ego-compensated dynamic filter, sliding window, DBSCAN, candidates, boxes.

The letter's detection model (section IV-B, after Mandaokar and Rinner, WiDroIT
2025) keeps the points whose radial velocity shows motion, aggregates the last W
frames, clusters them with DBSCAN (eps 0.5 m, minPts 2) and turns each cluster
into a box and a candidate state (x, y, z, vx, vy, vz). Here, the stages of the
paper's timing table (section V, Table IV):

``clustering``
    :func:`window_stage`: the frame's points enter (finite check, range gate,
    radar -> NED by :mod:`~doa_daemon.pipeline.frames`, ego compensation
    v_c = v_r + u_L . v_ego and the dynamic test |v_c| >= ``dynamic_threshold_mps``),
    the dynamic points fill the window's newest slot and the window is gathered,
    newest frame first; then :func:`~doa_daemon.pipeline.detection.dbscan.dbscan` labels it
    on ``cluster_axes`` of the NED coordinates. The paper counts acquisition into
    this stage ("DBSCAN applied to the raw pointcloud, including acquisition"),
    so everything up to the labels is timed here. (Two kernel calls: compiled
    into one, the DBSCAN ran 30 % slower at 2,000 points.)
``candidates``
    per cluster (nearest ``max_candidates`` first): centroid, point count, mean
    SNR, the measurement z = (x, y, z, vx, vy, vz) and its covariance R.
``boxes``
    per candidate the axis-aligned NED box (min and max corners).

Measurement and covariance of a cluster of n points:

* Independent points. The points of one cluster are not independent
  measurements of the object: a small target's returns share its angle error
  (one steering vector, one multipath) and the paper's position errors are
  bias-dominated (means up to 0.15 / 0.93 / 0.87 m against std <= 0.58 m).
  Averaged errors are divided by n_eff = min(n, ``max_independent_points``),
  default 1: a cluster is one measurement.
* Position: the centroid's unbiased converted measurement
  (:func:`converted_position`): range std sigma_r = delta_R / sqrt(12) (uniform
  over a range bin), azimuth and elevation std sigma_a = ``angle_std_rad``,
  converted in the radar frame and rotated into NED, z = o + R z_R,
  P = R P_R R^T / n_eff. Its first-order term is the spherical Jacobian
  J diag(sigma_r^2, sigma_a^2, sigma_a^2) J^T; the second-order terms matter at
  sigma_a = 0.26 rad. (With n_eff > 1, P_R is the single measurement's
  covariance given the measurement divided by n_eff; along the range that is
  larger than the averaged error, so it errs on the safe side.) To it comes the
  centroid's wander about a small target, which does not shrink with range or
  with the points (``cluster_std_m`` s_c, radar frame): P += R diag(s_c^2) R^T.
* Radial velocity: a point's ego-compensated v_r + u_meas . v_ego errs by the
  Doppler's sigma_vr = delta_v / sqrt(12) and by the compensation through its
  direction error, (u_meas - u) . v_ego, of std sigma_a |v_ego across u| (the
  cos(el) of the azimuth direction included): sigma_p^2 = sigma_vr^2
  + sigma_a^2 (cos^2(el) (v_ego . e_az)^2 + (v_ego . e_el)^2). The mean v_bar has
  variance sigma_p^2 / n_eff (``radial_velocity_var_mps2``).
* Velocity, radial only (``full_velocity`` False): z_v = v_bar u, the mean
  ego-compensated radial velocity along the centroid's line of sight u. Its
  error has three sources, written in the line-of-sight frame (u, e_az, e_el)
  with the Gaussian moments lambda_k = exp(-s_k^2 / 2) of the direction error
  of u (s_1 = sigma_a cos(el) / sqrt(n_eff), s_2 = sigma_a / sqrt(n_eff)): the
  error of v_bar, the radial velocity put along a slightly wrong direction,
  and the cross-range velocity that nothing observes, with prior std
  sigma_cr = ``cross_range_velocity_std_mps`` per axis, seen partly along u
  through the direction error::

      var_along = sigma_p^2 / n_eff + v2 (1 - 2 l1 l2 + (1 + l1^4)(1 + l2^4) / 4)
                  + sigma_cr^2 ((1 - l1^4) / 2 + (1 + l1^4)(1 - l2^4) / 4)
      var_az    = v2 (1 - l1^4)(1 + l2^4) / 4
                  + sigma_cr^2 ((1 + l1^4) / 2 + (1 - l1^4)(1 - l2^4) / 4)
      var_el    = v2 (1 - l2^4) / 2 + sigma_cr^2 (1 + l2^4) / 2

  (v2 = v_bar^2 + sigma_p^2 / n_eff). The third term makes the 6-D
  measurement honest for a crossing object (a 3 m/s crossing speed moves
  v_bar u by sigma_a * 3 = 0.8 m/s along u) at the price of the Doppler's
  precision; the Doppler itself is kept in ``radial_velocity_mps`` (variance
  ``radial_velocity_var_mps2``) with ``los_ned``, for a tracker that applies it
  as the scalar measurement u . v along its own, better, line of sight.
* Velocity, least squares (``full_velocity`` True): v_r,i = u_i . v for the
  points. The directions are noisy, so plain least squares is biased towards
  zero across the line of sight (regression dilution); the corrected normal
  matrix removes the noise's share of the moments (corrected least squares;
  Fuller, "Measurement Error Models", 1987, sec. 2.2). The fit is made only
  when the lines of sight span enough angle once the noise is removed:
  lambda_min(A_c / n) >= (``min_full_velocity_span_rad`` / sqrt(12))^2, the
  variance of a uniform spread of that width, and >= sigma_a^2: below the
  directions' own noise the second-order correction is no longer accurate
  (at sigma_a = 0.26 rad it leaves biases of half a standard deviation). A
  Cholesky test checks it, which also guarantees a well-conditioned solve;
  n >= 3. To second order in sigma_a, E[sum u u^T] = (1 - 3 sigma_a^2) A_true
  + n sigma_a^2 I and E[sum u v_r] = (1 - sigma_a^2) sum u_true v_r, so
  A_c = (A - n sigma_a^2 I) / (1 - 3 sigma_a^2) and
  v = A_c^-1 sum u_i v_r,i / (1 - sigma_a^2), with covariance
  sigma_e^2 (n / n_eff) A_c^-1 A A_c^-1 / (1 - sigma_a^2)^2, sigma_e^2 =
  sigma_p^2 + sigma_a^2 |v_cross|^2 (a direction error times the cross-range
  velocity).
* Position and velocity errors are taken as independent (range and angle
  against Doppler; the direction error both see is left out of the cross terms).

Bad input never raises: non-finite points are counted and dropped, points
beyond the buffer counted and dropped, a frame with a non-finite ego state or a
zero quaternion counted and skipped (it leaves an empty slot in the window), a
point array of the wrong shape counted and taken as an empty frame.
"""

from __future__ import annotations

import math
import time

import numpy as np

from doa_daemon.config import Config, DetectionConfig, EgoCheckConfig, MountingConfig
from doa_daemon.pipeline import frames
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.detection import dbscan as _db
from doa_daemon.pipeline.detection import ego_motion as _em
from doa_daemon.pipeline.detection.candidates import boxes_stage, candidates_stage
from doa_daemon.pipeline.detection.layout import (
    COUNTER_NAMES,
    C_BAD_SNR,
    C_CLUSTERS,
    C_REJECTED,
    EGO_POS,
    EGO_Q,
    EGO_SIZE,
    EGO_VEL,
    N_COLUMNS,
)
from doa_daemon.pipeline.detection.window import window_stage
from doa_daemon.pipeline.latency import StageTimes

__all__ = ["Candidates", "DetectionCounters", "Detector"]

#: sqrt(12): a uniform error over a bin of width w has std w / sqrt(12).
SQRT12 = math.sqrt(12.0)

_AXES = {"xyz": (1.0, 1.0, 1.0), "xy": (1.0, 1.0, 0.0), "xz": (1.0, 0.0, 1.0),
         "yz": (0.0, 1.0, 1.0)}


# ----------------------------------------------------------------------- the owner
def _kernel_ready(a: np.ndarray, dtype: type) -> bool:
    """Whether ``a`` has the type the kernels were compiled (warmed up) for."""
    return a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable


class Candidates:
    """Obstacle candidates of one frame, local NED, float64 (docs/architecture.md).

    Capacity K = ``detection.max_candidates``; rows ``[:count]`` are valid, nearest
    first; ``t_s`` is the frame's time. Beyond the contract's fields:
    ``radial_velocity_mps`` (the mean ego-compensated radial velocity of the
    cluster), ``radial_velocity_var_mps2`` (its variance), ``los_ned`` (the
    unit line of sight from the radar to the centroid) and ``radar_origin_ned_m``
    (the radar's position in NED in this frame), with which the tracker applies
    the Doppler as a measurement of u . v along its own line of sight.
    """

    __slots__ = ("box_max", "box_min", "centroid", "count", "cov", "full_velocity",
                 "los_ned", "meas", "n_points", "radar_origin_ned_m", "radial_velocity_mps",
                 "radial_velocity_var_mps2", "snr_db", "t_s")

    def __init__(self, capacity: int) -> None:
        self.count = 0
        self.t_s = 0.0
        self.meas = np.zeros((capacity, 6))
        self.cov = np.zeros((capacity, 6, 6))
        self.box_min = np.zeros((capacity, 3))
        self.box_max = np.zeros((capacity, 3))
        self.centroid = np.zeros((capacity, 3))
        self.n_points = np.zeros(capacity, dtype=np.int32)
        self.snr_db = np.full(capacity, np.nan)
        self.full_velocity = np.zeros(capacity, dtype=np.bool_)
        self.radial_velocity_mps = np.zeros(capacity)
        self.radial_velocity_var_mps2 = np.zeros(capacity)
        self.los_ned = np.zeros((capacity, 3))
        self.radar_origin_ned_m = np.zeros(3)

    @property
    def capacity(self) -> int:
        return self.meas.shape[0]


class DetectionCounters:
    """Cumulative counts since the detector was made (names: :data:`COUNTER_NAMES`).

    ``counters.nonfinite_points`` etc. read one; :meth:`as_dict` gives them all.
    """

    __slots__ = ("values",)

    def __init__(self) -> None:
        self.values = np.zeros(len(COUNTER_NAMES), dtype=np.int64)

    def __getattr__(self, name: str) -> int:
        try:
            return int(self.values[COUNTER_NAMES.index(name)])
        except ValueError:
            raise AttributeError(name) from None

    def as_dict(self) -> dict[str, int]:
        return {name: int(v) for name, v in zip(COUNTER_NAMES, self.values, strict=True)}

    def reset(self) -> None:
        self.values.fill(0)


def _ego_check_params(ego_cfg: EgoCheckConfig, det_cfg: DetectionConfig) -> np.ndarray:
    """The ego check's parameter vector (``ego_motion.E_*``): its keys, and detection's
    Doppler and angle noise and range gate."""
    p = np.zeros(_em.N_EPARAMS)
    p[_em.E_ENABLED] = 1.0 if ego_cfg.enabled else 0.0
    p[_em.E_MIN_POINTS] = ego_cfg.min_static_points
    p[_em.E_MIN_FRACTION] = ego_cfg.min_inlier_fraction
    p[_em.E_SIGMAS] = ego_cfg.inlier_sigmas
    p[_em.E_TOLERANCE] = ego_cfg.tolerance_mps
    p[_em.E_MAX_CORRECTION] = ego_cfg.max_correction_mps
    p[_em.E_PRIOR_STD] = ego_cfg.prior_std_mps
    p[_em.E_PRIOR_STD_DOWN] = ego_cfg.vertical_prior_std_mps
    p[_em.E_HYPOTHESES] = ego_cfg.hypotheses
    p[_em.E_SIGMA_VR] = det_cfg.velocity_resolution_mps / SQRT12
    p[_em.E_SIGMA_A] = det_cfg.angle_std_rad
    p[_em.E_MIN_RANGE] = det_cfg.min_range_m
    p[_em.E_MAX_RANGE] = det_cfg.max_range_m
    p[_em.E_HOLD] = ego_cfg.hold_s
    w = math.radians(ego_cfg.min_azimuth_spread_deg)
    p[_em.E_MIN_SPREAD] = (w - math.sin(w)) / (2.0 * w)    # a uniform spread of width w
    p[_em.E_CHI2] = chi2_quantile(ego_cfg.agreement_probability, 3)
    p[_em.E_MIN_RANGE_SPAN] = ego_cfg.min_range_span_m
    return p


class Detector:
    """The detection stage's owner: buffers sized once, one kernel call per stage.

    ``Detector(det_cfg, mount_cfg, max_points, ego_cfg)``: ``max_points`` is the most
    points a frame may bring (``radar.max_points``); more are counted and dropped;
    ``ego_cfg`` the ego check (default: the configuration's defaults).
    :meth:`run` fills :attr:`candidates` and returns their number; it never raises
    on bad data, it counts it in :attr:`counters`. After it,
    :attr:`radar_velocity_ned_mps` is the velocity the frame was compensated with and
    :attr:`ego_check` the verdict on the ego velocity (``pipeline.detection.ego_motion``).
    """

    def __init__(self, det_cfg: DetectionConfig, mount_cfg: MountingConfig,
                 max_points: int, ego_cfg: EgoCheckConfig | None = None) -> None:
        if max_points < 1:
            raise ValueError("max_points must be at least 1")
        self.cfg = det_cfg
        self.max_points = int(max_points)
        self._rot_br, self._offset_b = frames.mounting_arrays(mount_cfg)
        self._axis_mask = np.array(_AXES[det_cfg.cluster_axes])
        self._sigma_r = det_cfg.range_resolution_m / SQRT12
        self._sigma_vr = det_cfg.velocity_resolution_mps / SQRT12
        self._cluster_var = np.square(np.asarray(det_cfg.cluster_std_m, dtype=float))
        # the least spread of the lines of sight for a least-squares velocity: the
        # configured span, and never below the directions' own noise (module doc)
        self._span_var = max((det_cfg.min_full_velocity_span_rad / SQRT12) ** 2,
                             det_cfg.angle_std_rad ** 2)
        m = det_cfg.max_window_points
        # inputs converted to the kernels' types (ego: pos, vel, q)
        self._ego = np.zeros(EGO_SIZE)
        self._points_f32 = np.zeros((self.max_points, 4), dtype=np.float32)
        self._snr_f32 = np.zeros(self.max_points, dtype=np.float32)
        self._no_snr = np.zeros(1, dtype=np.float32)
        # the radar's pose in NED of the current frame, and its boresight (the radar's y
        # axis) in NED
        self.rot_ned_from_radar = np.eye(3)
        self.origin_ned_m = np.zeros(3)
        self.boresight_ned = np.zeros(3)
        # the ego check: parameters, scratch, the velocity used and the verdict's row
        self._ego_params = _ego_check_params(ego_cfg or EgoCheckConfig(), det_cfg)
        self._ego_held = np.full(_em.N_HELD, np.nan)
        self._ego_u = np.zeros((self.max_points, _em.U_COLUMNS))
        self._ego_e = np.zeros(self.max_points)
        self._ego_idx = np.zeros(self.max_points, dtype=np.int64)
        self._ego_best = np.zeros(self.max_points, dtype=np.int64)
        self._ego_a = np.zeros((3, 3))
        self._ego_work = np.zeros((4, 3))
        self.radar_velocity_ned_mps = np.zeros(3)
        self.ego_check_stats = np.zeros(_em.N_STATS)
        # the last frame's static returns: static_mask[:static_mask_points] (-1 when
        # its pose was unusable: no mask)
        self.static_mask = np.zeros(self.max_points, dtype=np.uint8)
        self.static_mask_points = -1
        self._last_t_s = 0.0
        # sliding window: one slot of dynamic points per frame, the newest in state[0]
        self._slots = np.zeros((det_cfg.window_frames, self.max_points, N_COLUMNS))
        self._slot_count = np.zeros(det_cfg.window_frames, dtype=np.int64)
        self._state = np.zeros(3, dtype=np.int64)  # newest slot, window points, newest frame's points
        self.window = np.zeros((m, N_COLUMNS))
        self._xyz = np.zeros((m, 3))
        self._dbscan = _db.DbscanWorkspace(m)
        # per-cluster grouping and candidate selection
        self._cluster_start = np.zeros(m + 2, dtype=np.int32)
        self._order = np.zeros(m, dtype=np.int32)
        self._selected = np.zeros(det_cfg.max_candidates, dtype=np.int32)
        self._selected_range = np.zeros(det_cfg.max_candidates)
        self._scratch = np.zeros((4, 3, 3))
        self.candidates = Candidates(det_cfg.max_candidates)
        self.counters = DetectionCounters()
        self.n_clusters = 0

    @classmethod
    def from_config(cls, cfg: Config, max_points: int | None = None) -> Detector:
        """A detector for ``cfg``; ``max_points`` defaults to ``cfg.radar.max_points``."""
        return cls(cfg.detection, cfg.mounting,
                   cfg.radar.max_points if max_points is None else max_points, cfg.ego_check)

    @property
    def ego_check(self) -> int:
        """The last frame's verdict on the ego velocity (``ego_motion.UNCHECKED`` ...)."""
        return int(self.ego_check_stats[_em.S_STATUS])

    @property
    def ego_may_start(self) -> bool:
        """Whether the last frame may start a manoeuvre (``ego_motion.may_start``)."""
        return bool(_em.may_start(self._last_t_s, self.ego_check, self._ego_held,
                                  self._ego_params))

    @property
    def window_points(self) -> int:
        """Points in the current window (clustered in the last frame)."""
        return int(self._state[1])

    @property
    def labels(self) -> np.ndarray:
        """DBSCAN labels of ``window[:window_points]`` (a view; -1 noise)."""
        return self._dbscan.labels[:self.window_points]

    def reset(self) -> None:
        """Empty the window (e.g. after a gap in the radar stream); counters stay."""
        self._slot_count.fill(0)
        self._state.fill(0)
        self._ego_held.fill(np.nan)
        self.static_mask_points = -1
        self.candidates.count = 0
        self.n_clusters = 0

    def warm_up(self) -> None:
        """Compile (or load from cache) and run every kernel once on dummy data."""
        pts = np.zeros((3, 4), dtype=np.float32)
        pts[:, 1] = (2.0, 2.1, 2.2)
        pts[:, 3] = 1.0
        times = StageTimes()
        q = np.array([1.0, 0.0, 0.0, 0.0])
        saved = self.counters.values.copy()
        for snr in (None, np.zeros(3, dtype=np.float32)):
            self.run(pts, snr, np.zeros(3), np.zeros(3), q, 0.0, times)
        self.counters.values[:] = saved
        self.reset()

    def run(self, points_xyzv: np.ndarray, snr_db: np.ndarray | None,
            ego_pos_ned: np.ndarray, ego_vel_ned: np.ndarray, ego_q: np.ndarray,
            t_s: float, stage_times: StageTimes, n_points: int | None = None) -> int:
        """Detect the obstacle candidates of one radar frame; returns their number.

        ``points_xyzv`` (n, 4) float32 radar-frame (x, y, z, v_r), rows
        ``[:n_points]`` used (default all); ``snr_db`` (n,) or None; the ego state in
        NED with q = (w, x, y, z) body -> NED; ``t_s`` the frame's time, kept as
        the candidates' measurement time (the window counts frames, not seconds).
        Fills :attr:`candidates` and the ``clustering``, ``candidates`` and
        ``boxes`` entries of ``stage_times``.
        """
        counters = self.counters.values
        cands = self.candidates
        self._last_t_s = float(t_s)
        t0 = time.perf_counter_ns()
        pts, n_in, snr, has_snr = self._inputs(points_xyzv, snr_db, n_points)
        ego = self._ego
        ego[EGO_POS:EGO_POS + 3] = ego_pos_ned
        ego[EGO_VEL:EGO_VEL + 3] = ego_vel_ned
        ego[EGO_Q:EGO_Q + 4] = ego_q
        if pts is None:  # the frame still passes: the window moves on, empty
            counters[C_REJECTED] += 1
            pts, n_in, snr, has_snr = self._points_f32, 0, self._no_snr, False
        ws = self._dbscan
        c = self.cfg
        n_win = window_stage(
            pts, n_in, snr, has_snr, ego, self._rot_br, self._offset_b,
            c.dynamic_threshold_mps, c.min_range_m, c.max_range_m, self._axis_mask,
            self.rot_ned_from_radar, self.origin_ned_m, self._slots, self._slot_count,
            self._state, self.window, self._xyz, float(t_s), self._ego_params,
            self._ego_held, self._ego_u, self._ego_e,
            self._ego_idx, self._ego_best, self._ego_a, self._ego_work,
            self.radar_velocity_ned_mps, self.ego_check_stats, self.static_mask, counters)
        self.static_mask_points = min(n_in, self.max_points) if n_win >= 0 else -1
        rot, boresight = self.rot_ned_from_radar, self.boresight_ned
        for j in range(3):
            boresight[j] = rot[j, 1]
        n_clusters = 0
        if n_win > 0:
            n_clusters = _db.dbscan(
                self._xyz, n_win, c.eps_m, c.min_points, c.brute_force_max_points,
                ws.labels, ws.core, ws.count, ws.stack, ws.neighbours, ws.adjacency,
                ws.adjacency_start, ws.cell_of, ws.cell_order, ws.cell_start)
            counters[C_CLUSTERS] += n_clusters
        t1 = time.perf_counter_ns()
        count = 0
        if n_clusters > 0:
            count = candidates_stage(
                self.window, int(self._state[1]), int(self._state[2]), self._dbscan.labels,
                n_clusters,
                self.rot_ned_from_radar, self.origin_ned_m, self.radar_velocity_ned_mps,
                self._sigma_r,
                c.angle_std_rad, self._sigma_vr, c.cross_range_velocity_std_mps,
                self._cluster_var, self._span_var, c.max_independent_points, self._cluster_start,
                self._order, self._selected, self._selected_range, cands.meas, cands.cov,
                cands.centroid, cands.n_points, cands.snr_db, cands.full_velocity,
                cands.radial_velocity_mps, cands.radial_velocity_var_mps2,
                cands.los_ned, self._scratch, counters)
        t2 = time.perf_counter_ns()
        if count > 0:
            boxes_stage(self.window, self._cluster_start, self._order, self._selected,
                        count, cands.box_min, cands.box_max)
        t3 = time.perf_counter_ns()
        cands.count = count
        cands.t_s = t_s
        cands.radar_origin_ned_m[:] = self.origin_ned_m
        self.n_clusters = max(n_clusters, 0)
        stage_times.set("clustering", t1 - t0)
        stage_times.set("candidates", t2 - t1)
        stage_times.set("boxes", t3 - t2)
        return count

    def _inputs(self, points: np.ndarray, snr: np.ndarray | None, n_points: int | None,
                ) -> tuple[np.ndarray | None, int, np.ndarray, bool]:
        """The kernels' view of the inputs: (points, n, snr, has_snr), float32 arrays.

        Arrays the kernels were not compiled for (another dtype, not C-contiguous,
        read-only) are copied into the detector's own float32 buffers, so that no
        frame ever triggers a compilation; an array that is not (n, >= 4) numbers
        gives None (the frame is rejected); an SNR array that is not (>= n,) is
        counted and the frame used without SNR.
        """
        if (not isinstance(points, np.ndarray) or points.ndim != 2
                or points.shape[1] < 4 or points.dtype.kind not in "fiu"):
            return None, 0, self._no_snr, False
        n = points.shape[0] if n_points is None else min(int(n_points), points.shape[0])
        if n < 0:
            return None, 0, self._no_snr, False
        m = min(n, self.max_points)  # the kernel counts the rest as overflow
        if not _kernel_ready(points, np.float32):
            self._points_f32[:m] = points[:m, :4]
            points = self._points_f32
        if snr is None:
            return points, n, self._no_snr, False
        if (not isinstance(snr, np.ndarray) or snr.ndim != 1 or snr.shape[0] < m
                or snr.dtype.kind not in "fiu"):
            self.counters.values[C_BAD_SNR] += 1
            return points, n, self._no_snr, False
        if not _kernel_ready(snr, np.float32):
            self._snr_f32[:m] = snr[:m]
            snr = self._snr_f32
        return points, n, snr, True
