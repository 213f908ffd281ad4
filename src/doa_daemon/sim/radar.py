"""A radar point-cloud model: what a TI FMCW radar reports of balls and a static room.

Not a waveform simulator: it produces the *detected points* the radar's on-chip
CFAR and angle estimation would send, with the errors that matter downstream.

Per object (a sphere of radius r_o and radar cross-section sigma) at range r:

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

Clutter: fixed static scatterers (walls and floor) observed with the radar's own
motion, v_r = -u . v_radar, and rare ghost points (multipath) with random
velocities. Coordinates follow ``pipeline.frames`` (radar frame: x right, y
boresight, z up; v_r positive away).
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

__all__ = ["RadarModel", "RadarModelParams", "SimObject"]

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
        rows: list[tuple[float, float, float, float, float]] = []
        self.last_object_points = []
        for obj in objects:
            obj_rows = self._object_points(obj, v_radar)
            self.last_object_points.append(len(obj_rows))
            rows += obj_rows
        rows += self._clutter_points(v_radar)
        for _ in range(rng.poisson(p.ghost_points_per_frame)):
            r = rng.uniform(1.0, p.max_range_m)
            az = rng.uniform(-p.fov_azimuth_rad, p.fov_azimuth_rad)
            el = rng.uniform(-p.fov_elevation_rad, p.fov_elevation_rad)
            rows.append((r, az, el, rng.uniform(-8.0, 8.0), p.cfar_threshold_db + 1.0))
        points = np.zeros((len(rows), 4), dtype=np.float32)
        snr = np.zeros(len(rows), dtype=np.float32)
        for i, (r, az, el, vr, s) in enumerate(rows):
            points[i] = (r * math.cos(el) * math.sin(az), r * math.cos(el) * math.cos(az),
                         r * math.sin(el), vr)
            snr[i] = s
        noise = np.full(len(rows), p.noise_floor_db, dtype=np.float32)
        return points, snr, noise

    def _spherical(self, ned_points: np.ndarray) -> np.ndarray:
        radar = np.zeros_like(ned_points)
        inverse_transform_points(self._rot, self._origin, ned_points, len(ned_points), radar)
        return radar

    def _visible(self, r: float, az: float, el: float) -> bool:
        p = self.params
        return (0.0 < r <= p.max_range_m and abs(az) <= p.fov_azimuth_rad
                and abs(el) <= p.fov_elevation_rad)

    def _object_points(self, obj: SimObject, v_radar: np.ndarray) -> list[tuple]:
        p, rng = self.params, self.rng
        centre = self._spherical(np.asarray(obj.pos_ned_m, float).reshape(1, 3))[0]
        rc = float(np.linalg.norm(centre))
        if rc <= obj.radius_m:
            return []
        r_surface = rc - obj.radius_m
        az = math.atan2(centre[0], centre[1])
        el = math.asin(centre[2] / rc)
        if not self._visible(r_surface, az, el):
            return []
        snr_db = (p.snr_ref_db + 10.0 * math.log10(obj.rcs_m2 / _RCS_REF_M2)
                  - 40.0 * math.log10(max(r_surface, 0.1)))
        margin = snr_db - p.cfar_threshold_db
        if margin <= 0.0:
            return []
        n = min(1 + rng.poisson(p.points_per_db * margin), p.max_points_per_object)
        u_ned = (np.asarray(obj.pos_ned_m, float) - self._origin) / rc
        vr_true = float(u_ned @ (np.asarray(obj.vel_ned_mps, float) - v_radar))
        half_angle = math.asin(min(1.0, obj.radius_m / rc))
        rows = []
        for _ in range(n):
            # A point of the visible cap (within the ball's angular radius), on its surface.
            d_az, d_el = rng.uniform(-half_angle, half_angle, 2) * 0.7
            r = r_surface + rng.uniform(0.0, 0.3) * obj.radius_m
            rows.append((r + rng.normal(0.0, p.range_std_m),
                         az + d_az + rng.normal(0.0, p.angle_std_rad),
                         el + d_el + rng.normal(0.0, p.angle_std_rad),
                         vr_true + rng.normal(0.0, p.velocity_std_mps),
                         snr_db + rng.normal(0.0, 1.0)))
        return rows

    def _clutter_points(self, v_radar: np.ndarray) -> list[tuple]:
        p, rng = self.params, self.rng
        if not len(self.clutter_ned_m):
            return []
        radar = self._spherical(self.clutter_ned_m)
        rows = []
        for i in range(len(radar)):
            if rng.random() > p.clutter_detect_prob:
                continue
            x, y, z = radar[i]
            r = math.sqrt(x * x + y * y + z * z)
            az, el = math.atan2(x, y), math.asin(z / r)
            if not self._visible(r, az, el):
                continue
            u_ned = (self.clutter_ned_m[i] - self._origin) / r
            rows.append((r + rng.normal(0.0, p.range_std_m), az + rng.normal(0.0, p.angle_std_rad),
                         el + rng.normal(0.0, p.angle_std_rad),
                         float(-u_ned @ v_radar) + rng.normal(0.0, p.velocity_std_mps),
                         p.cfar_threshold_db + rng.uniform(1.0, 15.0)))
        return rows
