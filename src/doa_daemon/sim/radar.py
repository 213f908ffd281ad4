"""A radar point-cloud model: what a TI FMCW radar reports of balls and a static room.

Not a waveform simulator: it produces the *detected points* the radar's on-chip
CFAR and angle estimation would send, with the errors that matter downstream.

Per object (a sphere of radius r_o and radar cross-section sigma) at range r, the
``clean`` profile (:data:`CLEAN_RADAR`, the defaults):

- SNR from the radar equation, SNR_dB = SNR_ref + 10 log10(sigma / sigma_ref)
  - 40 log10(r / 1 m) (the reference: a tennis ball, 0.001 m^2, is seen to about
  5 m at the 15 dB CFAR threshold, as the letter reports in V-B);
- detected when inside the field of view (+-80 deg azimuth, +-20 deg elevation,
  letter IV-A) and above the CFAR threshold, then 1 + Poisson(lambda) points with
  lambda growing with the SNR margin (more range-Doppler cells light up);
- each point on the near surface (the radar sees the side facing it: the letter's
  MOCAP comparison corrects z by the ball's diameter) with range, azimuth and
  elevation errors of std range_std_m, angle_std_rad, and a radial velocity
  u . (v_obj - v_radar) with std velocity_std_mps.

The ``letter`` profile (:data:`LETTER_RADAR`) is the letter's measured radar instead
(Tables II and III, light condition; calibrated by ``python -m
benchmarks.radar_profile``): a ball is detected in a frame only with the
probability ``detection_probability`` of its size class and range bin (about 2-10 %
of the frames, which makes 42-98 % of the throws seen in a bin), then with 2 to 4
points, and all of a frame's points of it share one error, drawn per radar axis
(x across, y along the boresight, z up) with the std ``cluster_error_std_m`` of its
range bin (across 0.23-0.48 m, along 0.08-0.24 m, up 0.32-0.55 m: the angles err,
the range much less; :mod:`doa_daemon.evaluation.letter`); the points scatter about
it by the range and angle noise.
Frames are lost with ``frame_loss_probability``.

Clutter: fixed static scatterers (walls and floor) observed with the radar's own
motion, v_r = -u . v_radar, and rare ghost points (multipath) with random
velocities. Coordinates follow ``pipeline.frames`` (radar frame: x right, y
boresight, z up; v_r positive away). Everything is drawn from one seeded generator:
the same seed gives the same frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from doa_daemon.config import MountingConfig
from doa_daemon.pipeline.frames import (
    inverse_transform_points,
    mounting_arrays,
    radar_pose_ned,
)

__all__ = ["CLEAN_RADAR", "LETTER_RADAR", "RADAR_PROFILES", "RadarModel", "RadarModelParams",
           "SimObject"]

#: Reference target of the SNR model: a tennis ball.
_RCS_REF_M2 = 0.001


@dataclass(frozen=True)
class RadarModelParams:
    """The radar model's constants, with the values used by tests and the sample."""

    fov_azimuth_rad: float = math.radians(80.0)
    fov_elevation_rad: float = math.radians(20.0)
    max_range_m: float = 15.0
    range_std_m: float = 0.23 / math.sqrt(12.0)
    angle_std_rad: float = 0.04
    velocity_std_mps: float = 0.295 / math.sqrt(12.0)
    snr_ref_db: float = 43.0           # sigma_ref at 1 m
    cfar_threshold_db: float = 15.0
    points_per_db: float = 0.15        # Poisson mean per dB above threshold
    max_points_per_object: int = 10
    clutter_scatterers: int = 40
    clutter_detect_prob: float = 0.6
    ghost_points_per_frame: float = 0.1
    noise_floor_db: float = 8.0
    frame_loss_probability: float = 0.0   # a frame that never reaches the UART
    # the letter's measured radar (module docstring; None: the radar equation above)
    range_bins_m: tuple[float, ...] = (1.0, 2.0, 3.0, 5.0)   # upper edges of the bins
    #: per ball size class (radius <= 0.05, <= 0.1, <= 0.15 m), per range bin: the
    #: probability a frame detects the ball
    detection_probability: tuple[tuple[float, ...], ...] | None = None
    #: per range bin: the std of a frame's shared error of a ball's points along the
    #: radar frame's x (across), y (boresight) and z (up) [m]
    cluster_error_std_m: tuple[tuple[float, float, float], ...] | None = None
    points_when_detected: tuple[int, int] = (2, 4)


#: the radar model of the project's first simulations: every frame sees a ball in range
CLEAN_RADAR = RadarModelParams()
#: the letter's measured radar (module docstring): calibrated by ``python -m
#: benchmarks.radar_profile`` so that ``evaluate`` on a simulated copy of the letter's
#: stationary experiment gives its Tables II and III (light) within 30 % and 10 points
LETTER_RADAR = RadarModelParams(
    range_std_m=0.23 / math.sqrt(12.0), angle_std_rad=0.02,
    clutter_scatterers=60, ghost_points_per_frame=0.2, frame_loss_probability=0.01,
    detection_probability=((0.036, 0.048, 0.056, 0.080),
                           (0.043, 0.075, 0.115, 0.080),
                           (0.037, 0.052, 0.097, 0.080)),
    cluster_error_std_m=((0.56, 0.24, 0.38), (0.21, 0.20, 0.53), (0.23, 0.19, 0.65),
                         (0.42, 0.07, 0.69)))
#: the profiles by the names ``doa-daemon sim --radar`` takes
RADAR_PROFILES: dict[str, RadarModelParams] = {"letter": LETTER_RADAR, "clean": CLEAN_RADAR}
#: the upper radius of the letter's ball size classes (<= 0.1, <= 0.2, <= 0.3 m across)
_SIZE_CLASS_RADII_M = (0.05, 0.10, 0.15)


@dataclass
class SimObject:
    """A sphere in local NED."""

    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    radius_m: float
    rcs_m2: float


class RadarModel:
    """Points of a scene as one radar frame, in the radar's own frame."""

    def __init__(self, mounting: MountingConfig, params: RadarModelParams | None = None,
                 seed: int = 0) -> None:
        self.params = params or RadarModelParams()
        self.rng = np.random.default_rng(seed)
        self._r_br, self._t_b = mounting_arrays(mounting)
        self._rot = np.zeros((3, 3))
        self._origin = np.zeros(3)
        self.clutter_ned_m = np.zeros((0, 3))
        self.last_object_points: list[int] = []

    def place_clutter(self, ego_pos_ned_m, q_ned_from_body, floor_down_m: float = 0.0,
                      ranges_m: tuple[float, float] = (3.0, 12.0)) -> None:
        """Scatter static points in the field of view of the current pose: half on the
        floor (NED z = floor_down_m), half on walls (random heights)."""
        p = self.params
        n = p.clutter_scatterers
        self._pose(ego_pos_ned_m, q_ned_from_body)
        r = self.rng.uniform(*ranges_m, n)
        az = self.rng.uniform(-p.fov_azimuth_rad, p.fov_azimuth_rad, n) * 0.8
        el = self.rng.uniform(-p.fov_elevation_rad, p.fov_elevation_rad, n) * 0.8
        radar = np.stack([r * np.cos(el) * np.sin(az), r * np.cos(el) * np.cos(az),
                          r * np.sin(el)], axis=1)
        ned = radar @ self._rot.T + self._origin
        ned[: n // 2, 2] = floor_down_m
        self.clutter_ned_m = ned

    def _pose(self, ego_pos, q) -> None:
        ok = radar_pose_ned(self._r_br, self._t_b, np.asarray(q, float),
                            np.asarray(ego_pos, float), self._rot, self._origin)
        if not ok:
            raise ValueError("non-finite ego pose")

    def observe(self, objects: list[SimObject], ego_pos_ned_m, ego_vel_ned_mps,
                q_ned_from_body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One frame: (points (n, 4) float32 x, y, z, v_r; snr_db (n,); noise_db (n,)).

        ``last_object_points`` then holds how many of the points each object gave (the
        objects' points come first, in order; clutter and ghosts follow).
        """
        p, rng = self.params, self.rng
        self._pose(ego_pos_ned_m, q_ned_from_body)
        v_radar = np.asarray(ego_vel_ned_mps, float)
        parts = []
        self.last_object_points = []
        for obj in objects:
            rows = self._object_points(obj, v_radar)
            self.last_object_points.append(len(rows))
            parts.append(rows)
        parts.append(self._clutter_points(v_radar))
        n_ghosts = rng.poisson(p.ghost_points_per_frame)
        if n_ghosts:
            g = np.empty((n_ghosts, 5))
            g[:, 0] = rng.uniform(1.0, p.max_range_m, n_ghosts)
            g[:, 1] = rng.uniform(-p.fov_azimuth_rad, p.fov_azimuth_rad, n_ghosts)
            g[:, 2] = rng.uniform(-p.fov_elevation_rad, p.fov_elevation_rad, n_ghosts)
            g[:, 3] = rng.uniform(-8.0, 8.0, n_ghosts)
            g[:, 4] = p.cfar_threshold_db + 1.0
            parts.append(g)
        rows = np.concatenate(parts) if parts else np.zeros((0, 5))
        r, az, el = rows[:, 0], rows[:, 1], rows[:, 2]
        points = np.empty((len(rows), 4), dtype=np.float32)
        points[:, 0] = r * np.cos(el) * np.sin(az)
        points[:, 1] = r * np.cos(el) * np.cos(az)
        points[:, 2] = r * np.sin(el)
        points[:, 3] = rows[:, 3]
        snr = rows[:, 4].astype(np.float32)
        noise = np.full(len(rows), p.noise_floor_db, dtype=np.float32)
        return points, snr, noise

    def frame_lost(self) -> bool:
        """Whether the frame just observed is lost (``frame_loss_probability``)."""
        p = self.params.frame_loss_probability
        return p > 0.0 and bool(self.rng.random() < p)

    def _spherical(self, ned_points: np.ndarray) -> np.ndarray:
        radar = np.zeros_like(ned_points)
        inverse_transform_points(self._rot, self._origin, ned_points, len(ned_points), radar)
        return radar

    def _visible(self, r, az, el):
        p = self.params
        return ((0.0 < r) & (r <= p.max_range_m) & (np.abs(az) <= p.fov_azimuth_rad)
                & (np.abs(el) <= p.fov_elevation_rad))

    def _range_bin(self, r: float) -> int:
        for k, edge in enumerate(self.params.range_bins_m):
            if r < edge:
                return k
        return len(self.params.range_bins_m) - 1

    def _object_points(self, obj: SimObject, v_radar: np.ndarray) -> np.ndarray:
        """The object's points as rows (r, az, el, v_r, snr_db); none when not seen."""
        p, rng = self.params, self.rng
        centre = self._spherical(np.asarray(obj.pos_ned_m, float).reshape(1, 3))[0]
        rc = float(np.linalg.norm(centre))
        if rc <= obj.radius_m:
            return _NO_ROWS
        r_surface = rc - obj.radius_m
        az = math.atan2(centre[0], centre[1])
        el = math.asin(centre[2] / rc)
        if not self._visible(r_surface, az, el):
            return _NO_ROWS
        snr_db = (p.snr_ref_db + 10.0 * math.log10(obj.rcs_m2 / _RCS_REF_M2)
                  - 40.0 * math.log10(max(r_surface, 0.1)))
        shared = np.zeros(3)
        if p.detection_probability is None:
            margin = snr_db - p.cfar_threshold_db
            if margin <= 0.0:
                return _NO_ROWS
            n = min(1 + rng.poisson(p.points_per_db * margin), p.max_points_per_object)
        else:
            k = self._range_bin(r_surface)
            size = min(int(np.searchsorted(_SIZE_CLASS_RADII_M, obj.radius_m - 1e-9)),
                       len(p.detection_probability) - 1)
            if not rng.random() < p.detection_probability[size][k]:
                return _NO_ROWS
            n = int(rng.integers(p.points_when_detected[0], p.points_when_detected[1] + 1))
            if p.cluster_error_std_m is not None:
                shared = rng.normal(0.0, 1.0, 3) * np.asarray(p.cluster_error_std_m[k])
            snr_db = max(snr_db, p.cfar_threshold_db + 1.0)
        u_ned = (np.asarray(obj.pos_ned_m, float) - self._origin) / rc
        vr_true = float(u_ned @ (np.asarray(obj.vel_ned_mps, float) - v_radar))
        half_angle = math.asin(min(1.0, obj.radius_m / rc))
        # points of the visible cap (within the ball's angular radius), on its surface
        d = rng.uniform(-half_angle, half_angle, (n, 2)) * 0.7
        r = r_surface + rng.uniform(0.0, 0.3, n) * obj.radius_m
        rows = np.empty((n, 5))
        rows[:, 0] = r + rng.normal(0.0, p.range_std_m, n)
        rows[:, 1] = az + d[:, 0] + rng.normal(0.0, p.angle_std_rad, n)
        rows[:, 2] = el + d[:, 1] + rng.normal(0.0, p.angle_std_rad, n)
        rows[:, 3] = vr_true + rng.normal(0.0, p.velocity_std_mps, n)
        rows[:, 4] = snr_db + rng.normal(0.0, 1.0, n)
        if shared.any():
            rows[:, :3] = _shifted(rows[:, :3], shared)
        return rows

    def _clutter_points(self, v_radar: np.ndarray) -> np.ndarray:
        p, rng = self.params, self.rng
        n = len(self.clutter_ned_m)
        if not n:
            return _NO_ROWS
        radar = self._spherical(self.clutter_ned_m)
        seen = rng.random(n) <= p.clutter_detect_prob
        r = np.linalg.norm(radar, axis=1)
        az = np.arctan2(radar[:, 0], radar[:, 1])
        el = np.arcsin(radar[:, 2] / np.maximum(r, 1e-12))
        keep = seen & self._visible(r, az, el)
        m = int(keep.sum())
        u_ned = (self.clutter_ned_m[keep] - self._origin) / r[keep, None]
        rows = np.empty((m, 5))
        rows[:, 0] = r[keep] + rng.normal(0.0, p.range_std_m, m)
        rows[:, 1] = az[keep] + rng.normal(0.0, p.angle_std_rad, m)
        rows[:, 2] = el[keep] + rng.normal(0.0, p.angle_std_rad, m)
        rows[:, 3] = -(u_ned @ v_radar) + rng.normal(0.0, p.velocity_std_mps, m)
        rows[:, 4] = p.cfar_threshold_db + rng.uniform(1.0, 15.0, m)
        return rows


_NO_ROWS = np.zeros((0, 5))


def _shifted(spherical: np.ndarray, shift_radar_m: np.ndarray) -> np.ndarray:
    """(r, az, el) rows moved by ``shift_radar_m`` in the radar frame (x, y, z)."""
    r, az, el = spherical[:, 0], spherical[:, 1], spherical[:, 2]
    xyz = np.stack([r * np.cos(el) * np.sin(az), r * np.cos(el) * np.cos(az),
                    r * np.sin(el)], axis=1) + shift_radar_m
    rr = np.linalg.norm(xyz, axis=1)
    return np.stack([rr, np.arctan2(xyz[:, 0], xyz[:, 1]),
                     np.arcsin(xyz[:, 2] / np.maximum(rr, 1e-12))], axis=1)
